"""Bodies denser or lighter than the fluid: their excess mass's inertia and weight, solved with the
fluid's response after each step (:class:`afsi.integrators.ImplicitNodes`).

The known answer: a disc released at rest in fluid at rest starts with the acceleration
``a0 = (rho_s - rho_f) g / (rho_s + C rho_f)`` (Newton's law with the fluid's added mass
``C rho_f A``; potential flow: ``C = 1`` in an unbounded fluid, about 1.08 in this box), whatever
the density. The diffuse interface inflates the added mass (the lattice carries more fluid with the
body than its area), so ``C`` is measured from one density, and the law must then predict the
others: that is the inertia's implementation tested, apart from the interface."""

from __future__ import annotations

import numpy as np
import pytest
from afsi_testlib import whole_and_resumed

import afsi
from afsi.bodies import lumped_measure
from afsi.errors import SceneError, SimulationError
from afsi.fsi import PenaltyInertia
from afsi.run.guards import estimated_limits

SETTLE = """
description = "a disc released at rest in a closed box of fluid under gravity"
effects = ["fluid", "viscosity", "convection", "solid", "elasticity", "inertia", "gravity"]
[fluid]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
cells = [32, 32]
density = 1.0
viscosity = 0.001
boundary = {"x-" = "noslip", "x+" = "noslip", "y-" = "noslip", "y+" = "noslip"}
gravity = [0.0, -1.0]
[solid]
mesh = {kind = "disc", center = [0.5, 0.5], radius = 0.1, refinements = 3, element = "P2"}
material = {name = "neo_hookean", mu = 1000.0, lmbda = 0.0}
density = 2.0
[coupling]
kernel = "ib3"
load = "adjoint"
[time]
dt = 2.5e-4
end = 0.02
[output]
frames = 0
"""


def _scene(tmp_path, text: str) -> str:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return str(p)


def _start(tmp_path, density: float, integrator: str = "euler", cells: int = 32, dt: str = "2.5e-4") -> float:
    """The disc's mean acceleration over its first 0.02 s (its centre of mass's velocity over t)."""
    text = SETTLE.replace("density = 2.0", f"density = {density}").replace("cells = [32, 32]", f"cells = [{cells}, {cells}]")
    text = text.replace("dt = 2.5e-4", f"dt = {dt}")
    text = text.replace('load = "adjoint"', f'load = "adjoint"\nintegrator = "{integrator}"')
    if cells != 32:
        text = text.replace("refinements = 3", "refinements = 4")
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    sim.run()
    w = lumped_measure(sim.solid.mesh)[1]
    v = (w[:, None] * sim.fsi.velocity).sum(axis=0) / w.sum()
    assert abs(v[0]) < 1e-3 * abs(v[1])  # straight down (or up)
    return float(v[1] / sim.fluid.t)


def test_the_start_of_a_released_disc_follows_newton_s_law_with_the_added_mass_for_every_density(tmp_path):
    a2 = _start(tmp_path, 2.0)
    assert a2 < 0  # it sinks
    C = (2.0 - 1.0) / -a2 - 2.0  # the added mass coefficient (the lattice's), from the density 2
    assert 1.0 < C < 2.5
    # heavier ones sink faster, a lighter one rises; measured 0.4%, 0.3% and 1.2% off (the law
    # leaves out the viscous drag, which differs with the speed each reaches in the window)
    for rho in (5.0, 10.0, 0.5):
        predicted = -(rho - 1.0) / (rho + C)
        assert _start(tmp_path, rho) == pytest.approx(predicted, rel=0.02), rho


def test_the_added_mass_falls_toward_potential_flow_s_as_the_lattice_is_refined(tmp_path):
    C = [(2.0 - 1.0) / -_start(tmp_path, 2.0, cells=n) - 2.0 for n in (32, 64)]
    # potential flow: 1 in an unbounded fluid, 1.08 inside a circle of the box's half-width
    assert C[1] < C[0]
    assert abs(C[1] - 1.08) < 0.75 * abs(C[0] - 1.08)


def test_the_midpoint_integrator_takes_the_inertia_the_same_way(tmp_path):
    assert _start(tmp_path, 2.0, "midpoint") == pytest.approx(_start(tmp_path, 2.0, "euler"), rel=0.01)


def test_the_semi_implicit_step_takes_the_inertia_the_same_way_for_every_density(tmp_path):
    # its prediction carries the inertia (the local mobility has no added mass), and the
    # correction after the fluid step makes the inertia and the elastic force those of the motion
    # made; measured 0.4%, 0.05% and 0.07% from forward Euler's start
    for rho in (2.0, 10.0, 0.5):
        assert _start(tmp_path, rho, "semi_implicit") == pytest.approx(_start(tmp_path, rho, "euler"), rel=0.01), rho


def test_the_semi_implicit_step_carries_a_dense_body_at_steps_where_forward_euler_inverts_it(tmp_path):
    a = _start(tmp_path, 2.0, "semi_implicit")
    for dt in ("1.0e-3", "2.0e-3"):  # 4 and 8 times the scene's step; measured -0.2440 and -0.2438 against -0.2442
        assert _start(tmp_path, 2.0, "semi_implicit", dt=dt) == pytest.approx(a, rel=0.005), dt
    with pytest.raises(SimulationError, match="inverted element"):
        _start(tmp_path, 2.0, "euler", dt="1.0e-3")


def test_a_neutrally_buoyant_body_builds_no_inertia_and_gravity_needs_it(tmp_path):
    sim = afsi.Simulation.from_scene(_scene(tmp_path, SETTLE.replace("density = 2.0", "density = 1.0")))
    assert sim.fsi.implicit is None  # nothing to solve
    with pytest.raises(SceneError, match="'gravity' acts on the bodies' excess mass"):
        afsi.Simulation.from_scene(_scene(tmp_path, SETTLE.replace('"inertia", ', "")))
    with pytest.raises(SceneError, match=r"solid\.density must be a finite number > 0"):
        afsi.Simulation.from_scene(_scene(tmp_path, SETTLE.replace("density = 2.0", "density = -2.0")))


def test_a_resumed_run_of_a_sinking_disc_follows_the_uninterrupted_one(tmp_path):
    whole, resumed = whole_and_resumed(tmp_path, SETTLE.replace("end = 0.02", "end = 0.005"), "0.005", "0.0025")
    # below the inertia's tolerance: the resumed run makes its preconditioner at the
    # resumed positions, the whole one kept the one it had (made again only when the nodes moved
    # a quarter of a lattice spacing), so their iterations differ below the tolerance
    moved = np.abs(whole.fsi.X - whole.solid.X).max()
    print(f"resumed against whole: {np.abs(resumed.fsi.X - whole.fsi.X).max() / moved:.2e} of the motion")
    assert moved > 1e-7 and np.abs(resumed.fsi.X - whole.fsi.X).max() <= 1e-6 * moved  # measured 3.4e-10


def test_a_resumed_semi_implicit_run_of_a_sinking_disc_follows_the_uninterrupted_one(tmp_path):
    # its prediction takes the nodes' velocity over the last step from the state
    text = SETTLE.replace('load = "adjoint"', 'load = "adjoint"\nintegrator = "semi_implicit"').replace("dt = 2.5e-4", "dt = 1.0e-3")
    whole, resumed = whole_and_resumed(tmp_path, text, "0.02", "0.01")
    moved = np.abs(whole.fsi.X - whole.solid.X).max()
    print(f"resumed against whole: {np.abs(resumed.fsi.X - whole.fsi.X).max() / moved:.2e} of the motion")
    # (not to the bit: the Lagrangian solve's first guess, its last solution, is not kept; measured 2.3e-11)
    assert moved > 1e-7 and np.abs(resumed.fsi.X - whole.fsi.X).max() <= 1e-9 * moved


def test_a_density_without_the_inertia_effect_is_not_built_and_the_plan_says_so(tmp_path):
    text = SETTLE.replace('"elasticity", "inertia", "gravity"]', '"elasticity"]')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    assert sim.fsi.implicit is None and not np.any(sim.fsi.inertia)
    assert any(line.startswith("not built (effect not listed):") and "solid.density" in line for line in sim.plan())


# -- the penalty inertia: the excess mass on sprung copies of the nodes --------------------------


def _fall(tmp_path, density: float, inertia: str) -> float:
    """The disc's mean acceleration over its first 0.05 s, from its centre of mass's fall
    ``y = a t^2 / 2`` (the penalty's springs ring at about a step's period: a snapshot of the
    velocity would carry it)."""
    text = SETTLE.replace("density = 2.0", f"density = {density}").replace("end = 0.02", "end = 0.05")
    text = text.replace('load = "adjoint"', f'load = "adjoint"\ninertia = "{inertia}"')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    sim.run()
    w = lumped_measure(sim.solid.mesh)[1]
    y = float((w * (sim.fsi.X - sim.solid.X)[:, 1]).sum() / w.sum())
    return 2.0 * y / sim.fluid.t**2


def test_the_penalty_inertia_sinks_a_disc_as_the_implicit_one(tmp_path, monkeypatch):
    # the springs' compliance is the error: measured 5e-5 and 1.3e-4 at densities 2 and 10, and
    # 2e-4 and 5e-4 with springs a quarter as stiff
    for rho in (2.0, 10.0):
        implicit, penalty = _fall(tmp_path, rho, "implicit"), _fall(tmp_path, rho, "penalty")
        assert implicit < 0 and penalty == pytest.approx(implicit, rel=5e-4), rho
        monkeypatch.setattr(PenaltyInertia, "BETA", PenaltyInertia.BETA / 2)
        softer = _fall(tmp_path, rho, "penalty")
        monkeypatch.undo()
        assert abs(softer / implicit - 1) > 2.5 * abs(penalty / implicit - 1), rho


def test_the_penalty_inertia_solves_no_fluid_response_and_refuses_what_it_cannot_carry(tmp_path):
    text = SETTLE.replace("density = 2.0", "density = 10.0").replace('load = "adjoint"', 'load = "adjoint"\ninertia = "penalty"')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    assert sim.fsi.implicit is None and sim.fsi.penalty is not None  # nothing solved with the fluid's response
    assert any("stiff springs" in line for line in sim.plan())
    implicit = afsi.Simulation.from_scene(_scene(tmp_path, text.replace('inertia = "penalty"', 'inertia = "implicit"')))
    (_, with_springs, why), (_, without, _) = estimated_limits(sim)[0], estimated_limits(implicit)[0]
    assert with_springs == pytest.approx(0.866 * without, rel=1e-3) and "springs" in why  # they share the explicit budget
    with pytest.raises(SceneError, match="denser than the fluid only"):
        afsi.Simulation.from_scene(_scene(tmp_path, text.replace("density = 10.0", "density = 0.5")))
    with pytest.raises(SceneError, match="forward Euler"):
        afsi.Simulation.from_scene(_scene(tmp_path, text.replace('inertia = "penalty"', 'inertia = "penalty"\nintegrator = "midpoint"')))
    with pytest.raises(SceneError, match="coupling.inertia must be"):
        afsi.Simulation.from_scene(_scene(tmp_path, text.replace('inertia = "penalty"', 'inertia = "explicit"')))


def test_a_resumed_run_of_a_disc_with_the_penalty_inertia_follows_the_uninterrupted_one(tmp_path):
    text = SETTLE.replace('load = "adjoint"', 'load = "adjoint"\ninertia = "penalty"')
    whole, resumed = whole_and_resumed(tmp_path, text, "0.02", "0.01")
    moved = np.abs(whole.fsi.X - whole.solid.X).max()
    assert moved > 1e-7
    assert np.abs(resumed.fsi.X - whole.fsi.X).max() <= 1e-12 * moved
    assert np.abs(resumed.fsi.penalty.Y - whole.fsi.penalty.Y).max() <= 1e-12 * moved
