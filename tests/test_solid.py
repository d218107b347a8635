"""The Lagrangian solid: forces and tangents against finite differences, balance laws, the Land
et al. beam (problem 1) on the default mesh, and the errors a user meets."""

from __future__ import annotations

import numpy as np
import pytest

import afsi
from afsi import materials, meshes
from afsi.scene import SceneError
from afsi.solid import InvertedElementError, Solid, SolidError

FRAME = {"f": [1.0, 0.0, 0.0]}


def fd_tangent(s, u, cols, load=1.0, eps=1e-6):
    return np.stack([-(s.residual(u + eps * e, load) - s.residual(u - eps * e, load)) / (2 * eps) for e in np.eye(s.basis.N)[cols]], axis=1)


@pytest.mark.parametrize("volumetric", [None] + [{"kappa": 50.0, "penalty": p} for p in materials.PENALTIES])
def test_3d_tangent_is_the_derivative_of_the_force(volumetric):
    mat = materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=0.0 if volumetric else 10.0)
    s = Solid(
        meshes.box((0, 0, 0), (2, 1, 1), (2, 1, 1)), mat, fibres=FRAME, pressures={"z-": 0.7, "x+": 0.3}, tethers={"x-": 5.0}, volumetric=volumetric
    )
    u = 0.05 * np.random.default_rng(1).standard_normal(s.basis.N)
    cols = np.arange(0, s.basis.N, 4)
    K = s.tangent(u, 0.8).toarray()[:, cols]
    want = fd_tangent(s, u, cols, 0.8)
    assert np.abs(K - want).max() < 1e-6 * np.abs(want).max()
    # The follower load makes the tangent unsymmetric; its part is what differs from K^T.
    no_load = Solid(s.mesh, mat, fibres=FRAME, volumetric=volumetric).tangent(u).toarray()
    assert np.abs(no_load - no_load.T).max() < 1e-9 * np.abs(no_load).max()


def test_2d_neo_hookean_tangent_and_force_at_rest():
    mat = materials.make("neo_hookean", 2, E=10.0, nu=0.3)
    s = Solid(meshes.rectangle((0, 0), (1, 0.5), (3, 2)), mat, pressures={"y+": 0.2})
    assert np.abs(s.residual(np.zeros(s.basis.N), 0.0)).max() < 1e-13  # stress free, no load
    u = 0.01 * np.random.default_rng(2).standard_normal(s.basis.N)
    cols = np.arange(s.basis.N)
    want = fd_tangent(s, u, cols)
    assert np.abs(s.tangent(u).toarray() - want).max() < 1e-6 * np.abs(want).max()


def test_forces_balance_for_any_deformation():
    # Internal forces sum to zero (translation invariance), and a uniform pressure on a closed
    # surface has zero resultant on the deformed configuration.
    mat = materials.make("neo_hookean", 3, mu=1.0, lmbda=5.0)
    box = meshes.box((0, 0, 0), (1, 1, 1), (2, 2, 2))
    u = 0.02 * np.random.default_rng(3).standard_normal(Solid(box, mat).basis.N)
    internal = Solid(box, mat).force(Solid(box, mat).positions(u))
    assert np.abs(internal.sum(axis=0)).max() < 1e-12 * np.abs(internal).max()
    loaded = Solid(box, mat, pressures={f: 2.0 for f in ("x-", "x+", "y-", "y+", "z-", "z+")})
    pressure = loaded.force(loaded.positions(u)) - internal
    assert np.abs(pressure).max() > 0.01
    assert np.abs(pressure.sum(axis=0)).max() < 1e-12


def test_land_beam_problem_1_on_the_default_mesh():
    # Land et al. 2015 problem 1: deformed z of (10, 0.5, 1) in [4.14, 4.20] across the published codes.
    sim = afsi.Simulation.from_scene("land_beam")
    summary = sim.run()
    assert summary["load_steps"] == 10 and summary["element"] == "ElementTetP2"
    z = sim.position_at(np.array([[10.0, 0.5, 1.0]]))[0, 2]
    assert 4.14 <= z <= 4.20, z
    # The clamped face stays put.
    np.testing.assert_allclose(sim.position_at(np.array([[0.0, 0.3, 0.7]])), [[0.0, 0.3, 0.7]], atol=1e-12)


def test_an_inverted_element_is_named_with_the_step():
    mat = materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0)
    s = Solid(meshes.rectangle((0, 0), (1, 1), (2, 2)), mat)
    u = np.zeros(s.basis.N)
    x = s.positions(u)
    # Fold one node far across its elements.
    node = int(np.argmin(np.linalg.norm(x - [0.5, 0.5], axis=1)))
    u.reshape(-1, 2)[node] = [3.0, 3.0]
    with pytest.raises(InvertedElementError, match=r"inverted element \d+ \(J = .* at load step 3/10"):
        s.residual(u, where="at load step 3/10")


def test_newton_failure_is_a_clear_error():
    mat = materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0)
    s = Solid(meshes.rectangle((0, 0), (1, 1), (2, 2)), mat, pressures={"y+": 1e3}, clamped=["y-"])
    with pytest.raises(SolidError, match="load step 1/1"):
        s.solve_static(load_steps=1, max_iter=2, max_halvings=1)


def test_position_at_and_unknown_parts():
    mat = materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0)
    mesh = meshes.rectangle((0, 0), (1, 1), (2, 2))
    s = Solid(mesh, mat)
    pts = np.array([[0.25, 0.5], [1.0, 1.0]])
    np.testing.assert_allclose(s.position_at(pts), pts)
    with pytest.raises(ValueError, match="reference points must have shape"):
        s.position_at(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="unknown boundary part\\(s\\) top; the mesh has x\\+, x-, y\\+, y-"):
        Solid(mesh, mat, clamped=["top"])
    with pytest.raises(ValueError, match="needs fibre direction\\(s\\) f"):
        Solid(meshes.box((0, 0, 0), (1, 1, 1), (1, 1, 1)), materials.make("guccione", 3, C=1.0, bf=1.0, bt=1.0, bfs=1.0))
    with pytest.raises(ValueError, match="kappa must be a positive number"):
        Solid(mesh, mat, volumetric={"kappa": -1.0})


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"solid.material.name": "gucione"}, "solid.material: .*guccione"),
        ({"solid.material.C": float("nan")}, "solid.material: .*C"),
        ({"solid.mesh.kind": "sphere"}, "solid.mesh.kind: unknown mesh 'sphere'; valid: land_beam, ventricle"),
        ({"solid.pressure.z-": "high"}, "solid.pressure.z-: cannot evaluate expression 'high'"),
        ({"solid.pressure.z-": [1.0, 2.0]}, "solid.pressure.z- must be a finite number or an expression in t"),
        ({"solid.clamped": ["x_minus"]}, "unknown boundary part\\(s\\) x_minus"),
        ({"effects": ["solid", "pressure"]}, "a 'solid' needs 'elasticity'"),
    ],
)
def test_solid_scene_errors_name_the_key(overrides, message):
    with pytest.raises(SceneError, match=message):
        afsi.Simulation.from_scene("land_beam", overrides={"solid.mesh.cells": [2, 1, 1], **overrides})


def test_a_solid_scene_builds_no_fluid():
    sim = afsi.Simulation.from_scene("land_beam", overrides={"solid.mesh.cells": [2, 1, 1]})
    assert sim.fluid is None and sim.solid is not None
    with pytest.raises(afsi.errors.SimulationError, match="no fluid"):
        sim.velocity_at(np.zeros((1, 3)))


def test_fibre_fields_per_node_and_per_cell_equal_the_constant():
    mat = materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=10.0)
    mesh = meshes.box((0, 0, 0), (2, 1, 1), (2, 1, 1))
    f = np.array([1.0, 1.0, 0.0])
    const = Solid(mesh, mat, fibres={"f": f})
    u = 0.02 * np.random.default_rng(4).standard_normal(const.basis.N)
    want = const.residual(u)
    for field in (np.tile(3 * f, (const.n_nodes, 1)), np.tile(f, (mesh.mesh.nelements, 1))):
        np.testing.assert_allclose(Solid(mesh, mat, fibres={"f": field}).residual(u), want, rtol=0, atol=1e-12 * np.abs(want).max())
    with pytest.raises(ValueError, match="expected shape \\(3,\\)"):
        Solid(mesh, mat, fibres={"f": np.ones((5, 3))})


# ------------------------------------------------------------------ quasi-static load stepping


def _fake_newton(limit, iterations, calls):
    """A Newton solve that converges (in ``iterations``) only for load increments up to
    ``limit``, and records every call's increment."""
    state = {"load": 0.0}

    def newton(start, load, where):
        calls.append(load - state["load"])
        if load - state["load"] > limit + 1e-12:
            raise SolidError(f"solid: Newton did not converge {where}")
        state["load"] = load
        return start, iterations, 0.0

    return newton


def test_load_stepping_keeps_a_cut_increment_across_steps():
    # Increments above 0.03 fail. The old stepping retried the full step 0.1 (and its half)
    # at every one of the 10 steps: 20 failures. The increment kept across steps fails twice.
    from afsi.solid import ramp_loads

    calls, stats, reported = [], {}, []
    u = ramp_loads(_fake_newton(0.03, 8, calls), np.zeros(3), 10, 6, lambda step, its, res: reported.append(step), stats=stats)
    assert stats == {"solves": 42, "failures": 2}
    assert reported == list(range(1, 11)) and u.shape == (3,)
    np.testing.assert_allclose(calls[3:], 0.025)


def test_load_stepping_grows_the_increment_after_easy_solves():
    # Easy solves (at most 4 iterations) double the increment back to the step.
    from afsi.solid import ramp_loads

    calls, stats = [], {}
    ramp_loads(_fake_newton(1.0, 2, calls), np.zeros(3), 4, 6, stats=stats)
    assert stats == {"solves": 4, "failures": 0}
    np.testing.assert_allclose(calls, 0.25)
    # one hard stretch: the increment is cut there and grows back after
    state = {"load": 0.0, "fail": 1}

    def newton(start, load, where):
        inc = load - state["load"]
        calls2.append(inc)
        if state["fail"] and inc > 0.1:
            state["fail"] = 0
            raise SolidError("solid: Newton did not converge")
        state["load"] = load
        return start, 2, 0.0

    calls2 = []
    ramp_loads(newton, np.zeros(3), 4, 6)
    np.testing.assert_allclose(calls2, [0.25, 0.125, 0.125, 0.25, 0.25, 0.25])
    with pytest.raises(SolidError, match="still failing with the load increment halved 2 times"):
        ramp_loads(_fake_newton(0.01, 8, []), np.zeros(3), 4, 2)


def test_newton_gives_up_early_when_it_diverges():
    # A load far beyond what one increment can take: Newton is stopped after a few iterations
    # (counted tangent solves) instead of spending max_iter = 12 on it.
    mat = materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0)
    s = Solid(meshes.rectangle((0, 0), (1, 1), (2, 2)), mat, pressures={"y+": 1e3}, clamped=["y-"])
    with pytest.raises(SolidError, match="Newton gave up at load step 1/1 .* after 4 iterations"):
        s.solve_static(load_steps=1, max_iter=12, max_halvings=0)
    assert s.static_stats == {"solves": 1, "failures": 1}
    assert s.assembler.linear_stats["solves"] == 4


def test_a_failed_predicted_solve_cuts_the_increment_without_a_second_try():
    # A Newton solve from the secant predictor that fails (not at an inverted start) is not
    # repeated from the last equilibrium at the same increment: the increment is cut.
    from afsi.solid import ramp_loads

    starts, stats = [], {}
    state = {"load": 0.0}

    def newton(start, load, where):
        starts.append((load - state["load"], float(start[0])))
        if load - state["load"] > 0.3:
            raise SolidError("solid: Newton gave up")
        state["load"] = load
        return np.full(1, load), 8, 0.0

    ramp_loads(newton, np.zeros(1), 2, 4, stats=stats)
    # 0.5 fails (no predictor yet), 0.25 and 0.25 pass (the second predicted), 0.5 at step 2
    # fails once from the predictor, then two increments of 0.25
    assert [round(i, 6) for i, _ in starts] == [0.5, 0.25, 0.25, 0.25, 0.25]
    assert stats == {"solves": 5, "failures": 1}

    last = {"u": 0.0}

    def inverted_start(start, load, where):
        if float(start[0]) != last["u"]:  # every predicted start inverts an element
            raise InvertedElementError("solid: inverted element 0")
        last["u"] = load**2
        return np.full(1, load**2), 8, 0.0

    # an inverted predicted start is retried from the last equilibrium at the same increment
    stats = {}
    ramp_loads(inverted_start, np.zeros(1), 4, 4, stats=stats)
    assert stats == {"solves": 7, "failures": 0}


def test_load_stepping_tries_the_whole_step_before_giving_up():
    # Newton fails in every small increment of step 2 but converges over the whole step from
    # its start (as past a point where the path's tangent is singular): the step is taken.
    from afsi.solid import ramp_loads

    state, stats = {"load": 0.0}, {}

    def newton(start, load, where):
        inc = load - state["load"]
        if (load <= 0.5 and inc > 0.25) or 0.5 < load < 1.0:
            raise SolidError("solid: Newton did not converge")
        state["load"] = load
        return start, 8, 0.0

    ramp_loads(newton, np.zeros(1), 2, 3, stats=stats)
    assert state["load"] == 1.0
    # step 1: 0.5 fails, 0.25 twice; step 2 (increment 0.25 kept): 0.75, 0.625 and 0.5625 fail
    # (the third halving), then the whole step from its start converges
    assert stats == {"solves": 7, "failures": 4}
    with pytest.raises(SolidError, match="still failing with the load increment halved 3 times$"):
        ramp_loads(_fake_newton(0.01, 8, []), np.zeros(1), 2, 3)  # the whole step was the first try


def test_position_at_takes_points_just_outside_the_polygon_of_a_disc():
    m = meshes.disc([0.5, 0.5], 0.2, refinements=1, element="P2")
    s = Solid(m, materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0))
    s.u = np.tile([0.01, -0.02], s.n_nodes)  # a translation: every point moves alike
    th = np.linspace(0.0, 2 * np.pi, 13)[:-1] + 0.1  # on the true circle, between the polygon's vertices
    pts = 0.5 + 0.2 * np.stack([np.cos(th), np.sin(th)], axis=1)
    assert np.allclose(s.position_at(pts), pts + [0.01, -0.02], atol=1e-12)
    with pytest.raises(ValueError, match=r"the point \(0\.5, 0\.8\) is outside the solid's reference mesh"):
        s.position_at([[0.5, 0.8]])
