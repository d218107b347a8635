"""The slab-split lattice on 1, 2 and 3 MPI ranks (this file run by ``mpirun`` as a script, see
the bottom): operators, solves and 20 fluid steps equal to the bit whatever the number of ranks,
and the bytes each rank sends per step equal to the communication model's."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

BOXES = {2: ((0.0, 0.0), (2.0, 1.0), (12, 4)), 3: ((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (8, 3, 3))}
ENV = dict(
    os.environ,
    OMPI_ALLOW_RUN_AS_ROOT="1",
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
    OMP_NUM_THREADS="1",
    RAYON_NUM_THREADS="1",
    OMPI_MCA_rmaps_base_oversubscribe="1",
)


def _worker(out: str) -> None:
    from mpi4py import MPI

    from afsi.backends.lattice import SlabFluidSpaces
    from afsi.fluid import ProjectionFluid

    comm = MPI.COMM_WORLD
    res = {}
    for dim, (lo, hi, cells) in BOXES.items():
        s = SlabFluidSpaces(lo, hi, cells, 2, comm=comm)
        rng = np.random.default_rng(0)
        U = rng.standard_normal((dim, s.velocity_grid.num_nodes))
        P = rng.standard_normal(s.pressure_grid.num_nodes)
        u, p = s.from_lattice(U), s.from_lattice(P, "pressure")
        L = s.to_lattice
        res[f"{dim}_mass"] = L(s.mass(u))
        res[f"{dim}_stiffness"] = L(s.stiffness(u))
        res[f"{dim}_divergence"] = L(s.divergence(u), "pressure")
        res[f"{dim}_gradient"] = L(s.gradient(p))
        res[f"{dim}_convection"] = L(s.convection(u[::-1].copy(), u))
        res[f"{dim}_skew"] = L(s.skew_convection(u, u))
        res[f"{dim}_evaluate"] = s.evaluate(u, np.asarray(lo) + (np.asarray(hi) - np.asarray(lo)) * rng.random((25, dim)))
        faces = ["x-", "y-", "y+"]
        cases = (
            ("velocity", 3.0, 0.7, faces, False),
            ("pressure", 0.0, 1.0, [], True),
            ("pressure", 0.0, 1.0, ["x+"], False),
            ("velocity", 2.0, 0.0, faces, False),
        )
        for i, (space, a, b, fs, pin) in enumerate(cases):
            X = U if space == "velocity" else P[None]
            g = rng.standard_normal(X.shape)
            h = s.helmholtz(space, a, b, fs, "fastdiag", lift=True, pin=pin)
            res[f"{dim}_solve{i}"] = L(h.solve(s.from_lattice(X, space), s.from_lattice(g, space)), space)
        bcs = {f: ("noslip",) for f in s.faces}
        bcs["x-"] = ("velocity", lambda x, t: np.stack([np.sin(np.pi * x[1])] + [0 * x[1]] * (x.shape[0] - 1)))
        bcs["x+"] = ("traction",)
        f = ProjectionFluid(s, 1.0, 0.01, 0.01, bcs, convection_form="skew", convection_scheme="ab3")
        for _ in range(20):
            f.step()
        res[f"{dim}_u"], res[f"{dim}_p"] = L(f.u), L(f.p, "pressure")
        # one step of the walled box (the model's set-up), its bytes counted
        w = ProjectionFluid(s, 1.0, 0.04, 5e-5, {face: ("noslip",) for face in s.faces}, convection_form="skew", convection_scheme="ab3")
        w.u = f.u.copy()
        for face in s.faces:
            w.u[:, s.face_dofs(face)] = 0.0
        w.step()
        before = dict(s.bytes_sent)
        w.step()
        res[f"{dim}_sent"] = np.array(comm.allgather(sum(s.bytes_sent[k] - before[k] for k in before)), dtype=float)
    if comm.rank == 0:
        np.savez(out, **res)
        print(f"ranks={comm.size} ok", flush=True)


def _mpirun(n, out):
    mpirun = shutil.which("mpirun")
    assert mpirun is not None, "mpirun is missing: install mpi-default-bin (make develop-dolfinx does)"
    proc = subprocess.run([mpirun, "-n", str(n), sys.executable, __file__, str(out)], env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"mpirun -n {n} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    assert f"ranks={n}" in proc.stdout
    return dict(np.load(out))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slabs")
    return {n: _mpirun(n, tmp / f"n{n}.npz") for n in (1, 2, 3)}


@pytest.mark.parametrize("ranks", [2, 3])
def test_any_number_of_ranks_computes_the_one_rank_result_to_the_bit(results, ranks):
    one, many = results[1], results[ranks]
    for key, want in one.items():
        if key.endswith("_sent"):
            continue
        assert np.abs(want).max() > 0, key
        assert np.array_equal(many[key], want), f"{key}: {np.abs(many[key] - want).max():.2e}"


@pytest.mark.parametrize("ranks", [2, 3])
def test_the_bytes_sent_are_the_models(results, ranks):
    from afsi.backends.lattice import communication_bytes

    for dim, (_, _, cells) in BOXES.items():
        sent = results[ranks][f"{dim}_sent"]
        model = communication_bytes(cells, 2, ranks)
        print(f"{dim}D, {ranks} ranks: sent {sent.tolist()}, model {model['per_rank']}")
        assert sent.tolist() == model["per_rank"]
    assert results[1]["2_sent"].tolist() == [0.0]


if __name__ == "__main__":
    _worker(sys.argv[1])
