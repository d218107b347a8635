"""Fluid-structure interaction: an elastic ellipse relaxing to a circle in a closed box of fluid."""

from __future__ import annotations

import numpy as np
import pytest

import afsi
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


def test_the_semi_implicit_lagrangian_solve_both_ways():
    """The Lagrangian system ``(I + c (G (x) I_d) K) x = b`` solved by preconditioned GMRES and by
    the direct factorization gives the dense solution, on a valve's tangent and overlap: at a
    thousandth of the step's ``c`` GMRES converges; at the step's own it gives up (the diagonal
    preconditioner misses the overlap along the thin leaflet) and the direct solve takes over."""
    import scipy.sparse as sp

    from afsi import integrators

    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-3, "coupling.integrator": "semi_implicit"})
    fsi = sim.fsi
    G, K = fsi.ib.overlap(fsi.X), sim.solid.tangent()
    assert abs(integrators._vector_operator(G, 2) - sp.kron(G, sp.identity(2))).max() == 0
    b = np.random.default_rng(3).standard_normal(K.shape[0])
    c_scene = 1e-3**2 / (sim.fluid.rho * fsi.ib.grid.lattice_cell_volume)  # dt^2 / (rho |cell|) at dt 1e-3
    for c in (1e-3 * c_scene, c_scene):
        A = np.eye(K.shape[0]) + c * (sp.kron(G, sp.identity(2)) @ K).toarray()
        want = np.linalg.solve(A, b)
        stepper = integrators.SemiImplicit()
        x = stepper._solve(G, K, c, b, 2)
        assert np.abs(x - want).max() <= 1e-7 * np.abs(want).max()
        direct = integrators.SemiImplicit()
        direct.direct = True
        assert np.abs(direct._solve(G, K, c, b, 2) - want).max() <= 1e-9 * np.abs(want).max()
        print(f"c = {c:g}: GMRES {'gave up' if stepper.direct else f'in {stepper.iterations} iterations'}")
        assert stepper.direct == (c == c_scene)  # the leaflets at the scene's step: the direct solve
