"""The two back ends on the same scenes: the Lagrangian positions after 200 coupled steps agree
to 1e-6 of the distance the solid moved (the same time step; the dolfinx linear solvers are
converged to round-off, scikit-fem's fast diagonalization is exact)."""

from __future__ import annotations

import numpy as np
import pytest

from afsi import Simulation
from afsi.integrators import ImplicitNodes

STEPS = 200
CASES = {
    # the built-in scene as it is (32 x 32 cells, dt 1e-3): 0.2 s of the relaxation
    "ellipse_relaxation": {"time.end": STEPS * 1e-3},
    # the valve on 64 x 16 cells with the demo's dt: the first 0.02 s of the inflow
    "valve2d": {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": STEPS * 1e-4},
    # the semi-implicit coupling (the replicated tangent and overlap, the Lagrangian solve on
    # every rank) at 5x the explicit limit of the mesh: the first 0.2 s
    "valve2d_semi_implicit": {
        "__scene__": "valve2d",
        "fluid.cells": [64, 16],
        "time.dt": 1e-3,
        "time.end": STEPS * 1e-3,
        "coupling.integrator": "semi_implicit",
    },
}
# the same with the adjoint load vector (the transpose of interpolation) and its lumped response
CASES["valve2d_semi_implicit_adjoint"] = {**CASES["valve2d_semi_implicit"], "coupling.load": "adjoint"}


def _run(scene, overrides, backend):
    overrides = dict(overrides)
    scene = overrides.pop("__scene__", scene)
    sim = Simulation.from_scene(scene, {**overrides, "backend": backend})
    X0 = sim.fsi.X.copy()
    sim.run()
    assert sim.step_count == STEPS
    return X0, sim.fsi.X.copy(), sim.fluid.spaces.to_lattice(sim.fluid.u)


@pytest.mark.parametrize("scene", sorted(CASES))
def test_backends_agree_on_the_lagrangian_positions_after_200_steps(scene):
    X0, Xs, us = _run(scene, CASES[scene], "skfem")
    _, Xd, ud = _run(scene, CASES[scene], "dolfinx")
    moved = np.abs(Xs - X0).max()
    assert moved > 1e-4  # the solid did move: the comparison is not of two resting solids
    rel = np.abs(Xd - Xs).max() / moved
    print(f"{scene}: max |X_dolfinx - X_skfem| / max |X - X0| = {rel:.3e} (moved {moved:.3e})")
    assert rel <= 1e-6
    assert np.abs(ud - us).max() <= 1e-6 * np.abs(us).max()


def test_a_run_resumes_on_the_other_back_end(tmp_path):
    # Checkpoints are in lattice order: 10 steps on scikit-fem, resumed on dolfinx to step 20,
    # equal 20 steps on scikit-fem.
    from afsi.cli import main

    base = ["--set", "fluid.cells=[16,16]", "--set", "solid.mesh.refinements=2", "--set", "output.frames=0"]
    assert main(["run", "ellipse_relaxation", *base, "--set", "time.end=0.01", "--out", str(tmp_path / "a")]) == 0
    assert main(["run", "--resume", str(tmp_path / "a"), "--backend", "dolfinx", "--set", "time.end=0.02"]) == 0
    assert main(["run", "ellipse_relaxation", *base, "--set", "time.end=0.02", "--out", str(tmp_path / "b")]) == 0
    a, b = np.load(tmp_path / "a" / "checkpoint.npz"), np.load(tmp_path / "b" / "checkpoint.npz")
    assert int(a["step"]) == int(b["step"]) == 20
    assert np.abs(a["u"] - b["u"]).max() <= 1e-10 * np.abs(b["u"]).max()
    assert np.abs(a["X"] - b["X"]).max() <= 1e-12


def _held_cylinder_on_both_backends():
    over = {"fluid.cells": [55, 10], "solid.mesh.refinements": 3, "time.end": STEPS * 0.004}
    runs = {}
    for backend in ("skfem", "dolfinx"):
        sim = Simulation.from_scene("cylinder_2d1", {**over, "backend": backend})
        summary = sim.run()
        assert sim.step_count == STEPS
        runs[backend] = (summary["forces"]["solid"], sim.fsi.X.copy(), sim.fluid.spaces.to_lattice(sim.fluid.u))
    return runs["skfem"], runs["dolfinx"]


def test_backends_agree_on_the_exact_hold_of_a_cylinder(monkeypatch):
    # the constraint's iterations run on each back end's fluid responses: from the same first
    # guesses (the last step's forces), the same forces, the same markers' positions and the same
    # flow after 200 steps, to round-off
    monkeypatch.setattr(ImplicitNodes, "extrapolate", False)
    (fs, Xs, us), (fd, Xd, ud) = _held_cylinder_on_both_backends()
    assert fd["drag_coefficient"]["last"] == pytest.approx(fs["drag_coefficient"]["last"], rel=1e-8)
    assert fd["lift_coefficient"]["last"] == pytest.approx(fs["lift_coefficient"]["last"], rel=1e-6, abs=1e-10)
    assert np.abs(Xd - Xs).max() <= 1e-9
    assert np.abs(ud - us).max() <= 1e-8 * np.abs(us).max()


def test_backends_agree_on_the_exact_hold_to_its_tolerance_with_the_guess_extrapolated():
    # each step's choice of first guess (extrapolated or not) compares two norms that round-off
    # can tip differently on the two back ends; the forces then differ by no more than the
    # solve's tolerance (the markers' force to 1e-4 of its norm, which the drag dominates):
    # measured (markers over the disc, the scene's) drag 1.0e-4, lift 6.9e-4 of its 0.909 (1.2e-4
    # of the drag), flow 7.3e-6; with the surface's markers alone 3.6e-5, 8e-5, 1.2e-5
    (fs, Xs, us), (fd, Xd, ud) = _held_cylinder_on_both_backends()
    drag = fs["drag_coefficient"]["last"]
    assert fd["drag_coefficient"]["last"] == pytest.approx(drag, rel=2e-4)
    assert abs(fd["lift_coefficient"]["last"] - fs["lift_coefficient"]["last"]) <= 2e-4 * drag
    assert np.abs(Xd - Xs).max() <= 1e-3 * 2.2 / 110  # the tolerance: 1e-3 lattice spacings
    assert np.abs(ud - us).max() <= 1e-4 * np.abs(us).max()
