"""Fluid-structure interaction: an elastic ellipse relaxing to a circle in a closed box of fluid."""

from __future__ import annotations

import numpy as np
import pytest

import afsi
from afsi.errors import SimulationError
from afsi.scene import SceneError


def boundary_radii(sim):
    m = sim.solid.mesh
    nodes = np.unique(m.mesh.facets[:, m.boundaries["boundary"]])  # vertices: their own node numbers
    X = sim.fsi.X[nodes]
    return np.linalg.norm(X - X.mean(axis=0), axis=1)


@pytest.mark.parametrize("integrator, dt", [("euler", 1e-3), ("midpoint", 1e-3), ("semi_implicit", 1e-2)])
def test_ellipse_relaxes_to_the_circle_of_equal_area(integrator, dt):
    # semi_implicit at 10x the scene's step (its other cost: the Lagrangian solve of a bulky disc)
    sim = afsi.Simulation.from_scene("ellipse_relaxation", overrides={"coupling.integrator": integrator, "time.dt": dt})
    r0 = boundary_radii(sim)
    assert r0.min() < 0.161 and r0.max() > 0.249  # started as the 0.25 x 0.16 ellipse
    area0 = sim.solid.volume()
    sim.run()  # to t = 1
    r = boundary_radii(sim)
    # Measured (euler): radius 0.1983 to 0.2014 at t = 1.
    assert np.abs(r - 0.2).max() < 0.02 * 0.2, (r.min(), r.max())
    assert abs(sim.solid.volume() / area0 - 1) < 0.01
    # The centre stays put (the net force on the fluid is zero).
    np.testing.assert_allclose(sim.position_at(np.array([[0.5, 0.5]]))[0], [0.5, 0.5], atol=1e-3)


def test_fsi_scene_errors():
    with pytest.raises(SceneError, match="coupling: fsi: unknown integrator 'rk4'; valid: euler, midpoint, semi_implicit"):
        afsi.Simulation.from_scene("ellipse_relaxation", overrides={"coupling.integrator": "rk4", "time.end": 0.01})
    with pytest.raises(SceneError, match="solid.initial: center and stretch need 2 numbers"):
        afsi.Simulation.from_scene("ellipse_relaxation", overrides={"solid.initial.stretch": [1.0, 1.0, 1.0]})


def test_disc_in_cavity_is_carried_round_keeping_its_area():
    sim = afsi.Simulation.from_scene("disc_in_cavity", {"time.end": 4.0})
    a0 = sim.solid.volume()
    start = sim.position_at(np.array([[0.6, 0.5]]))[0]
    path = []
    sim.run(progress=lambda s: path.append(s.position_at(np.array([[0.6, 0.5]]))[0]) if s.step_count % 50 == 0 else None)
    path = np.array(path)
    assert abs(sim.solid.volume() / a0 - 1) < 0.01
    # The lid-driven vortex turns clockwise about a centre above the disc: the disc goes left
    # first, then down, and it stays inside the box.
    assert path[:, 0].min() < start[0] - 0.1
    assert (sim.solid.positions() > 0).all() and (sim.solid.positions() < 1).all()
    J = np.linalg.det(sim.solid.deformation_gradient())
    assert J.min() > 0.5


def test_pressure_given_in_t_ramps_with_time_in_fsi():
    sim = afsi.Simulation.from_scene("ventricle3d", {"fluid.cells": [6, 6, 6], "solid.mesh.h": 0.6})
    X = sim.fsi.X
    at = lambda t: sim.solid.force(X, load=sim.fsi.load_of_time(t))  # noqa: E731
    np.testing.assert_allclose(at(0.0), 0.0, atol=1e-6)  # reference state, no pressure yet
    half, full, later = at(0.05), at(0.1), at(0.2)
    np.testing.assert_allclose(half, 0.5 * full, rtol=1e-12, atol=1e-9 * abs(full).max())
    np.testing.assert_allclose(later, full)  # the ramp holds at 1e5
    total = full.sum(axis=0)  # the net force of the endocardial pressure: downward (the base is open)
    assert total[2] < 0 and abs(total[:2]).max() < 1e-6 * abs(total[2])


def test_a_new_integrator_is_one_class_and_one_registration(monkeypatch):
    """An integrator registered under a new name runs from a scene like the built-in ones: here
    forward Euler that counts its steps, which must give forward Euler's states."""
    from afsi import integrators

    class Recorded(integrators.ForwardEuler):
        name, description = "recorded", "forward Euler, counting its steps"
        steps = 0

        def step(self, fsi, external, where):
            Recorded.steps += 1
            super().step(fsi, external, where)

    monkeypatch.setitem(integrators.INTEGRATORS, "recorded", Recorded)
    short = {"time.end": 0.01}
    sim = afsi.Simulation.from_scene("ellipse_relaxation", {**short, "coupling.integrator": "recorded"})
    assert "forward Euler, counting its steps" in sim.built["coupling"]
    sim.run()
    ref = afsi.Simulation.from_scene("ellipse_relaxation", short)
    ref.run()
    assert Recorded.steps == ref.step_count > 0
    np.testing.assert_array_equal(sim.fsi.X, ref.fsi.X)


def test_the_semi_implicit_lagrangian_solve_is_matrix_free_and_exact():
    """The Lagrangian system ``(I + c (R (x) I_d) K) x = b`` solved by matrix-free GMRES (``R``
    applied as two sparse products, the product ``R K`` never formed) gives the dense solution on
    a valve's tangent and response, at a thousandth of the step's ``c`` and at the step's own
    (the thin, tethered leaflets, where the earlier diagonally preconditioned GMRES gave up); the
    second solve starts from the first's solution. Capped at too few iterations, the solve is a
    SimulationError that says how far it got."""
    import scipy.sparse as sp

    from afsi import integrators

    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [128, 32], "time.dt": 1e-3, "coupling.integrator": "semi_implicit"})
    fsi = sim.fsi
    K = sim.solid.tangent()
    R, op = fsi.ib.response(fsi.X), fsi.ib.response_operator(fsi.X)
    b = np.random.default_rng(3).standard_normal(K.shape[0])
    c_scene = 1e-3**2 / sim.fluid.rho  # dt^2 / rho at dt 1e-3
    stepper = integrators.SemiImplicit()
    for c in (1e-3 * c_scene, c_scene):
        A = np.eye(K.shape[0]) + c * (sp.kron(R, sp.identity(2)) @ K).toarray()
        want = np.linalg.solve(A, b)
        before = stepper.iterations
        x = stepper._solve(op, K, c, b, 2)
        assert np.abs(x - want).max() <= 1e-6 * np.abs(want).max()
        print(f"c = {c:g}: {stepper.iterations - before} GMRES iterations")
    capped = integrators.SemiImplicit()
    capped.max_iterations, capped.restart = 5, 5
    with pytest.raises(SimulationError, match=r"Lagrangian solve did not converge at t = 1: relative residual .* after 5 GMRES iterations"):
        capped._solve(op, K, c_scene, b, 2, "at t = 1")
    # in 2D, past formed_after iterations, the formed product's LU, kept for the run where its
    # factor is small (the thin leaflets)
    assert abs(integrators._vector_operator(R, 2) - sp.kron(R, sp.identity(2))).max() == 0
    formed = integrators.SemiImplicit()
    assert np.abs(formed._solve(op, K, c_scene, b, 2, "", lambda: R) - want).max() <= 1e-9 * np.abs(want).max()
    assert formed.direct is True and formed.iterations == formed.formed_after
    assert np.abs(formed._solve(op, K, c_scene, 2 * b, 2, "", lambda: R) - 2 * want).max() <= 2e-9 * np.abs(want).max()
    assert formed.iterations == formed.formed_after  # no GMRES once formed


def test_a_bulky_stiff_disc_goes_on_matrix_free_and_the_valve_formed():
    """The 2D choice between the two ways, made on the matrices alone: the stiff disc (1000x its
    stiffness) at 12x its explicit step needs more than ``formed_after`` GMRES iterations, but
    its formed product fills in, so it goes on by GMRES; the valve's leaflets at dt 1e-3 take the
    formed product. Both steps stay finite."""
    disc = afsi.Simulation.from_scene(
        "ellipse_relaxation", {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0, "time.dt": 6e-3, "coupling.integrator": "semi_implicit"}
    )
    valve = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [128, 32], "time.dt": 1e-3, "coupling.integrator": "semi_implicit"})
    for sim, formed in ((disc, False), (valve, True)):
        for _ in range(3):
            sim.fsi.step()
        assert sim.fsi.stepper.direct is formed and np.all(np.isfinite(sim.fsi.X))
    assert disc.fsi.stepper.iterations > 3 * disc.fsi.stepper.formed_after


def test_the_mass_adjoint_pair_makes_the_ventricle_flow_smoother_than_the_adjoint_load():
    """ventricle3d (16^3 cells, forward Euler at 5e-5) to t = 0.005: the adjoint load's flow is
    lattice noise (roughness 0.60; white noise 0.61), the mass-adjoint pair's is not (0.40;
    docs/coupling.md: its wall also holds more of the fluid, and both fall with the lattice)."""
    rough = {}
    for load in ("adjoint", "mass_adjoint"):
        sim = afsi.Simulation.from_scene("ventricle3d", {"coupling.load": load, "time.end": 0.005})
        summary = sim.run()
        assert np.isfinite(summary["max_velocity"])
        rough[load] = summary["roughness"]
    assert rough["adjoint"] > 0.55 and rough["mass_adjoint"] < 0.45
