"""Scenes, the Simulation contract and the afsi command."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import afsi
from afsi.cli import main
from afsi.scene import SceneError, resolve

SMALL = {"fluid.cells": [8, 8], "time.end": 0.2}


def test_contract_from_scene_run_velocity_at():
    sim = afsi.Simulation.from_scene("lid_driven_cavity", overrides={"fluid.cells": [8, 8], "fluid.viscosity": 0.01, "time.end": 0.5})
    assert sim.scene["fluid"]["viscosity"] == 0.01 and sim.scene["time"]["dt"] == 0.01
    summary = sim.run()
    assert summary["steps"] == 50 and abs(summary["time"] - 0.5) < 1e-12
    v = sim.velocity_at(np.array([[0.5, 0.5], [0.5, 1.0]]))
    assert v.shape == (2, 2)
    np.testing.assert_allclose(v[1], [1.0, 0.0], atol=1e-12)  # the lid
    assert v[0, 0] < 0  # the return flow under the vortex


def test_effects_switch_off_what_is_not_asked_for():
    sim = afsi.Simulation.from_scene("lid_driven_cavity", overrides={**SMALL, "effects": ["fluid", "viscosity"]})
    assert not sim.fluid.convection
    with pytest.raises(SceneError, match="unknown effect"):
        afsi.Simulation.from_scene("lid_driven_cavity", overrides={**SMALL, "effects": ["fluid", "viscosityy"]})


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"fluid.viscosty": 0.01}, "unknown scene key 'fluid.viscosty'; did you mean 'fluid.viscosity'"),
        ({"fluid.cells": [8, 0]}, "fluid.cells must be 2 or 3 positive integers"),
        ({"fluid.cells": [8, 8, 8]}, "fluid.lower must be 3 finite numbers"),
        ({"fluid.viscosity": -1.0}, "fluid.viscosity must be a finite number >= 0"),
        ({"fluid.density": "heavy"}, "fluid.density must be a finite number > 0"),
        ({"time.dt": 0.0}, "time.dt must be a finite number > 0"),
        ({"fluid.boundary.y+": {"velocity": ["1", "w"]}}, "fluid.boundary.y\\+.velocity: cannot evaluate velocity expression 'w'"),
        ({"fluid.boundary.y+": "wall"}, "fluid.boundary.y\\+: expected"),
        ({"fluid.scheme": "pisoo"}, "unknown scheme 'pisoo'"),
    ],
)
def test_scene_errors_name_the_key(overrides, message):
    with pytest.raises(SceneError, match=message):
        afsi.Simulation.from_scene("lid_driven_cavity", overrides={**SMALL, **overrides})


def test_unknown_scene_and_toml_files(tmp_path):
    with pytest.raises(SceneError, match="did you mean 'lid_driven_cavity'"):
        resolve("lid_driven_cavty")
    good = tmp_path / "cavity.toml"
    good.write_text(
        'effects = ["fluid", "viscosity"]\n[fluid]\nlower = [0.0, 0.0]\nupper = [1.0, 1.0]\ncells = [4, 4]\ndensity = 1.0\nviscosity = 1.0\n'
        '[fluid.boundary]\n"x-" = "noslip"\n"x+" = "noslip"\n"y-" = "noslip"\n"y+" = {velocity = ["x * (1 - x)", "0"]}\n'
        "[time]\ndt = 0.01\nend = 0.05\n"
    )
    sim = afsi.Simulation.from_scene(str(good))
    assert sim.run()["steps"] == 5
    bad = tmp_path / "bad.toml"
    bad.write_text("[fluid]\ncells = = 4\n")
    with pytest.raises(SceneError, match=r"bad.toml: .*line 2"):
        resolve(str(bad))


def test_the_wall_time_is_the_stepping_without_the_progress_callback():
    # A run's outputs are written from the progress callback and timed as "output": the wall time
    # (ms_per_step) leaves them out, so that the phases and "other" add up to it, output besides.
    import time

    sim = afsi.Simulation.from_scene("lid_driven_cavity", overrides={"fluid.cells": [4, 4], "time.end": 0.05, "time.dt": 0.01})

    def slow(s):
        t0 = time.perf_counter()
        time.sleep(0.05)
        s.timers["output"] += time.perf_counter() - t0

    summary = sim.run(progress=slow)
    assert summary["steps"] == 5
    assert summary["wall_time_s"] < 0.2 < sim.timers["output"]
    cost = summary["cost"]
    stepping = sum(v["s"] for k, v in cost.items() if k != "output")
    assert stepping == pytest.approx(summary["wall_time_s"], rel=1e-9)
    assert sum(v["share"] for v in cost.values()) == pytest.approx(1.0)


def test_cli_run_writes_outputs_and_refuses_to_overwrite(tmp_path, capsys):
    import meshio

    out = tmp_path / "run"
    args = ["run", "lid_driven_cavity", "--set", "fluid.viscosity=0.01", "--set", "fluid.cells=[8,8]", "--set", "time.end=0.1", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"]["fluid"]["viscosity"] == 0.01 and summary["summary"]["steps"] == 10
    assert set(summary["summary"]["cost"]) >= {"fluid solve", "output"}
    assert "fluid solve" in capsys.readouterr().err  # the cost table
    with meshio.xdmf.TimeSeriesReader(str(out / "fluid.xdmf")) as r:
        points, _ = r.read_points_cells()
        assert points.shape[0] == 17 * 17 and r.num_steps >= 2
        t, pd, _ = r.read_data(r.num_steps - 1)
        assert t == pytest.approx(0.1) and pd["velocity"].shape == (17 * 17, 3)
    assert resolve(str(out / "scene.toml")) == summary["scene"]
    assert main(args) == 2
    assert "exists and is not empty; use --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


def test_cli_plan_prints_the_operators_and_runs_nothing(tmp_path, capsys):
    assert main(["run", "valve2d", "--plan", "--set", 'effects=["fluid","viscosity"]', "--out", str(tmp_path / "p")]) == 0
    text = capsys.readouterr().out
    assert "fluid: Q2/Q1 on 256 x 64 cells" in text and "convection" not in text.split("not built")[0]
    assert "not built (effect not listed): solid.tethers, convection, probes.tip" in text
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("name", sorted(afsi.scene.BUILTIN))
def test_scenes_show_prints_a_complete_toml_file(tmp_path, capsys, name):
    assert main(["scenes", "--show", name]) == 0
    path = tmp_path / f"{name}.toml"
    path.write_text(capsys.readouterr().out)
    assert resolve(str(path)) == resolve(name)


@pytest.mark.parametrize("scheme, form", [("euler", "convective"), ("ab3", "skew")])
def test_resume_continues_exactly_where_the_run_stopped(tmp_path, scheme, form):
    # ab3: the two previous velocities are in the checkpoint, the convection terms made again
    base = ["--set", "fluid.cells=[16,16]", "--set", "solid.mesh.refinements=2", "--set", "output.checkpoint_every=5"]
    base += ["--set", f'fluid.convection_scheme="{scheme}"', "--set", f'fluid.convection_form="{form}"']
    assert main(["run", "ellipse_relaxation", *base, "--set", "time.end=0.01", "--out", str(tmp_path / "a")]) == 0
    assert main(["run", "--resume", str(tmp_path / "a"), "--set", "time.end=0.02"]) == 0
    assert main(["run", "ellipse_relaxation", *base, "--set", "time.end=0.02", "--out", str(tmp_path / "b")]) == 0
    a, b = np.load(tmp_path / "a" / "checkpoint.npz"), np.load(tmp_path / "b" / "checkpoint.npz")
    assert int(a["step"]) == int(b["step"]) == 20
    np.testing.assert_array_equal(a["u"], b["u"])
    np.testing.assert_array_equal(a["X"], b["X"])
    assert main(["run", "--resume", str(tmp_path / "nowhere")]) == 2


def test_a_run_that_cannot_go_on_stops_with_its_last_good_state(tmp_path, capsys):
    # dt 1e-4 on 256 x 64 cells is past the explicit coupling's stability limit (docs/numerics.md, "Fluid-structure interaction"):
    # the leaflets invert within a few steps.
    # The guard refuses this dt (test_guards.py); "warn" runs it anyway, to show the in-run guard.
    out = tmp_path / "v"
    assert (
        main(["run", "valve2d", "--set", "time.dt=1e-4", "--set", "time.end=0.003", "--set", 'time.stability_check="warn"', "--out", str(out)]) == 2
    )
    err = capsys.readouterr().err
    assert "afsi: warning: time.dt = 0.0001 is 2.4x the estimated elastic stability limit" in err
    assert "inverted element" in err and "The last good state (step" in err and "--resume" in err
    ck = np.load(out / "checkpoint.npz")
    assert np.isfinite(ck["u"]).all() and np.isfinite(ck["X"]).all() and 0 < int(ck["step"]) < 30
    sim = afsi.Simulation.from_scene(str(out / "scene.toml"))
    sim.restore({k: ck[k] for k in ck.files})
    assert sim.solid.volume() > 0  # no inverted element in the saved state
    sim.fsi.step()  # and it can be stepped (with a smaller dt it would go on)


def test_cli_errors_are_one_line_and_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "afsi.cli", "run", "lid_driven_cavity", "--set", "fluid.viscosty=0.01"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["afsi: error: unknown scene key 'fluid.viscosty'; did you mean 'fluid.viscosity'?"]


def test_cli_lists_scenes(capsys):
    assert main(["scenes"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(":")[0] for ln in lines] == sorted(afsi.scene.BUILTIN)
    assert any(ln.startswith("lid_driven_cavity: unit square") for ln in lines)


def test_console_script_is_installed():
    exe = os.path.join(os.path.dirname(sys.executable), "afsi")
    assert os.path.exists(exe)


def test_scene_file_errors_name_the_key_and_its_line(tmp_path):
    from afsi.scene import scene_toml

    path = tmp_path / "cavity.toml"
    text = scene_toml(afsi.scene.BUILTIN["lid_driven_cavity"]).replace("density = 1.0", 'density = "heavy"')
    path.write_text(text)
    line = text.splitlines().index('density = "heavy"') + 1
    with pytest.raises(SceneError, match=rf"cavity.toml, line {line}: fluid.density must be a finite number > 0"):
        resolve(str(path))
    path.write_text(text.replace('density = "heavy"', "densty = 1.0"))
    with pytest.raises(SceneError, match=rf"line {line}: unknown scene key 'fluid.densty'; did you mean 'fluid.density'"):
        resolve(str(path))


def test_backend_key_and_flag_are_checked(monkeypatch, capsys):
    with pytest.raises(SceneError, match="backend: unknown back end 'fenics'; valid: skfem, dolfinx"):
        afsi.Simulation.from_scene("lid_driven_cavity", {"backend": "fenics"})
    # Started among MPI processes, the serial back end refuses instead of running the same
    # simulation twice.
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "2")
    with pytest.raises(SceneError, match="one of 2 MPI processes.*--backend dolfinx"):
        afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [4, 4]})
    monkeypatch.delenv("OMPI_COMM_WORLD_SIZE")
    assert main(["run", "lid_driven_cavity", "--backend", "skfem", "--set", "fluid.cells=[4,4]", "--plan"]) == 0
    assert "(scikit-fem)" in capsys.readouterr().out


def test_a_skfem_checkpoint_is_in_lattice_order(tmp_path):
    out = tmp_path / "c"
    assert main(["run", "lid_driven_cavity", "--set", "fluid.cells=[4,4]", "--set", "time.end=0.02", "--out", str(out)]) == 0
    ck = np.load(out / "checkpoint.npz")
    assert bool(ck["lattice"]) and ck["u"].shape == (2, 81) and ck["p"].shape == (25,)


def _have_dolfinx() -> bool:
    try:
        import dolfinx.fem  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(_have_dolfinx(), reason="dolfinx is importable here (tests/on_dolfinx cover it)")
def test_dolfinx_backend_without_dolfinx_says_where_to_run_it():
    with pytest.raises(SceneError, match=r"dolfinx is not importable here.*\.venv-dolfinx/bin/afsi"):
        afsi.Simulation.from_scene("lid_driven_cavity", {"backend": "dolfinx"})


def test_a_library_user_gets_a_runs_files_without_the_command_line(tmp_path):
    from afsi.run import Run

    out = tmp_path / "run"
    summary = Run.start("valve2d", {"fluid.cells": [16, 4], "time.dt": 1e-4, "time.end": 0.002}, out=str(out), stream=None).execute()
    assert summary["steps"] == 20
    for name in ("scene.toml", "summary.json", "checkpoint.npz", "fluid.xdmf", "solid.xdmf", "probes.csv", "probes.png"):
        assert (out / name).is_file(), name
    resumed = Run.resume(str(out), {"time.end": 0.003}, stream=None).execute()
    assert resumed["steps"] == 30
    with pytest.raises(SceneError, match="exists and is not empty"):
        Run.start("valve2d", out=str(out))


def test_a_quasi_static_runs_frames_and_checkpoint_hold_each_load_steps_equilibrium(tmp_path):
    import meshio

    from afsi.run import Run

    out = tmp_path / "run"
    summary = Run.start("land_beam", {"solid.mesh.cells": [4, 1, 1], "time.dt": 0.5}, out=str(out), stream=None).execute()
    assert summary["load_steps"] == 2 and summary["max_displacement"] > 1.0
    u = np.load(out / "checkpoint.npz")["solid_u"]
    assert np.abs(u).max() == pytest.approx(summary["max_displacement"], rel=1e-12)
    with meshio.xdmf.TimeSeriesReader(str(out / "solid.xdmf")) as reader:
        reader.read_points_cells()
        frames = [reader.read_data(k) for k in range(reader.num_steps)]
    largest = [max(np.abs(v).max() for v in data.values() if np.ndim(v) == 2) for _, data, _ in frames]
    # the initial state, then one frame per load step: the half load's equilibrium and the full one's
    assert [t for t, _, _ in frames] == [0.0, 0.5, 1.0]
    assert 0.0 < largest[1] < largest[2] == pytest.approx(summary["max_displacement"], rel=1e-12)
