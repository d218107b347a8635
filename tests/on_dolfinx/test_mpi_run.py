"""``mpirun -n 2 afsi run SCENE --backend dolfinx`` equals the 1-rank run to 1e-10 relative."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

AFSI = os.path.join(os.path.dirname(sys.executable), "afsi")
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMP_NUM_THREADS="1", RAYON_NUM_THREADS="1")
VALVE = ["--set", "fluid.cells=[64,16]", "--set", "time.dt=1e-4", "--set", "time.end=0.005", "--set", "output.frames=5"]


def _mpirun(n, *args, out):
    mpirun = shutil.which("mpirun")
    assert mpirun is not None, "mpirun is missing: install mpi-default-bin (make test-dolfinx does)"
    proc = subprocess.run(
        [mpirun, "-n", str(n), AFSI, "run", *args, "--backend", "dolfinx", "--out", str(out)], env=ENV, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.mark.parametrize(("integrator", "load"), [("euler", None), ("semi_implicit", None), ("semi_implicit", "mass_adjoint")])
def test_two_ranks_equal_one_rank(tmp_path, integrator, load):
    args = [*VALVE, "--set", f'coupling.integrator="{integrator}"'] + (["--set", f'coupling.load="{load}"'] if load else [])
    one = _mpirun(1, "valve2d", *args, out=tmp_path / "n1")
    _mpirun(2, "valve2d", *args, out=tmp_path / "n2")
    assert "dolfinx on 2 MPI processes" not in one.stdout  # (the plan line is not printed in a run)
    a, b = np.load(tmp_path / "n1" / "checkpoint.npz"), np.load(tmp_path / "n2" / "checkpoint.npz")
    assert int(a["step"]) == int(b["step"]) == 50
    for key in ("X", "u", "p"):
        scale = np.abs(a[key]).max()
        assert scale > 0
        rel = np.abs(a[key] - b[key]).max() / scale
        print(f"{key}: 2 ranks vs 1 rank, relative {rel:.2e}")
        assert rel <= 1e-10, key
    # the same outputs, written once (rank 0)
    for name in ("summary.json", "probes.csv", "probes.png", "fluid.xdmf", "fluid.h5", "solid.xdmf", "scene.toml"):
        assert (tmp_path / "n2" / name).exists(), name
    pa = np.loadtxt(tmp_path / "n1" / "probes.csv", delimiter=",", skiprows=1)
    pb = np.loadtxt(tmp_path / "n2" / "probes.csv", delimiter=",", skiprows=1)
    assert pa.shape == pb.shape and np.allclose(pa, pb, rtol=1e-10, atol=1e-14)


def test_two_ranks_plan_names_the_processes(tmp_path):
    mpirun = shutil.which("mpirun")
    proc = subprocess.run(
        [mpirun, "-n", "2", AFSI, "run", "valve2d", "--backend", "dolfinx", "--set", "fluid.cells=[64,16]", "--plan"],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("scene:") == 1  # printed once, by rank 0
    assert "dolfinx on 2 MPI processes" in proc.stdout


def test_the_beating_ventricle_on_two_ranks_equals_one_rank(tmp_path):
    """The active stress along the helix fibres (a quadrature-element field on each rank's cells,
    ghosts included), the semi-implicit step and the cavity and pressure probes: 2 ranks as 1."""
    args = ["--set", "fluid.cells=[8,8,8]", "--set", "solid.mesh.h=0.6", "--set", "time.end=1e-3", "--set", "output.frames=1"]
    _mpirun(1, "ventricle3d_beating", *args, out=tmp_path / "n1")
    _mpirun(2, "ventricle3d_beating", *args, out=tmp_path / "n2")
    a, b = np.load(tmp_path / "n1" / "checkpoint.npz"), np.load(tmp_path / "n2" / "checkpoint.npz")
    assert int(a["step"]) == int(b["step"]) == 5
    for key in ("X", "u", "p"):
        scale = np.abs(a[key]).max()
        assert scale > 0
        assert np.abs(a[key] - b[key]).max() <= 1e-10 * scale, key
    pa = np.loadtxt(tmp_path / "n1" / "probes.csv", delimiter=",", skiprows=1)
    pb = np.loadtxt(tmp_path / "n2" / "probes.csv", delimiter=",", skiprows=1)
    assert pa.shape == pb.shape and np.allclose(pa, pb, rtol=1e-9, atol=1e-12)
    assert (tmp_path / "n2" / "pv_loop.png").exists()


def _compare(a, b, tol, what):
    for key in ("X", "u", "p"):
        scale = np.abs(a[key]).max()
        assert scale > 0
        rel = np.abs(a[key] - b[key]).max() / scale
        print(f"{what} {key}: relative {rel:.2e}")
        assert rel <= tol, (what, key)


LONG = {
    "valve2d": ["--set", "fluid.cells=[64,16]", "--set", "time.dt=1e-4", "--set", "output.frames=1"],
    "ventricle3d": ["--set", "fluid.cells=[12,12,12]", "--set", "solid.mesh.h=0.6", "--set", "output.frames=1"],
}
DT = {"valve2d": 1e-4, "ventricle3d": 5e-5}


@pytest.mark.parametrize("scene", sorted(LONG))
def test_a_hundred_coupled_steps_on_two_ranks_equal_one_rank_and_resume_on_either(tmp_path, scene):
    """100 coupled steps on 1 and on 2 ranks agree to 1e-12; a checkpoint written on 2 ranks at
    step 50 resumes on 1 rank, and one written on 1 rank resumes on 2, each to the 1-rank run."""
    end, half = 100 * DT[scene], 50 * DT[scene]
    args = LONG[scene]
    _mpirun(1, scene, *args, "--set", f"time.end={end!r}", out=tmp_path / "n1")
    _mpirun(2, scene, *args, "--set", f"time.end={end!r}", out=tmp_path / "n2")
    a, b = np.load(tmp_path / "n1" / "checkpoint.npz"), np.load(tmp_path / "n2" / "checkpoint.npz")
    assert int(a["step"]) == int(b["step"]) == 100
    _compare(a, b, 1e-12, f"{scene} 2 ranks vs 1")
    for first, second in ((2, 1), (1, 2)):
        out = tmp_path / f"from{first}to{second}"
        _mpirun(first, scene, *args, "--set", f"time.end={half!r}", out=out)
        assert int(np.load(out / "checkpoint.npz")["step"]) == 50
        mpirun = shutil.which("mpirun")
        proc = subprocess.run(
            [mpirun, "-n", str(second), AFSI, "run", "--resume", str(out), "--set", f"time.end={end!r}"],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        c = np.load(out / "checkpoint.npz")
        assert int(c["step"]) == 100
        _compare(a, c, 1e-12, f"{scene} written on {first}, resumed on {second}")
