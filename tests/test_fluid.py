"""The projection fluid: Poiseuille flow, divergence, switches and boundary-condition errors."""

from __future__ import annotations

import numpy as np
import pytest

import afsi
from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid

L, H = 4.0, 1.0
G = 2.0  # pressure drop per length
MU, RHO = 0.5, 1.0


def poiseuille(x):
    return np.array([G / (2 * MU) * x[1] * (H - x[1]), 0 * x[1]])


def channel(scheme, solver="auto", cells=(16, 4)):
    s = BoxFluidSpaces((0.0, 0.0), (L, H), cells, 2)
    bcs = {"x-": ("velocity", lambda x, t: poiseuille(x)), "x+": ("traction",), "y-": ("noslip",), "y+": ("noslip",)}
    f = ProjectionFluid(s, rho=RHO, mu=MU, dt=0.01, bcs=bcs, scheme=scheme, solver=solver)
    return s, f


@pytest.mark.parametrize("solver", ["fastdiag", "direct"])
def test_ipcs_keeps_poiseuille_flow_to_round_off(solver):
    s, f = channel("ipcs", solver)
    f.set_velocity(poiseuille)
    f.p = G * (L - s.pressure_points[0])  # exact pressure, 0 at the outlet
    for _ in range(20):
        f.step()
    exact = poiseuille(s.velocity_points)
    err = max(np.abs(f.u[c] - exact[c]).max() for c in range(2))
    assert err < 1e-11, err
    assert np.abs(f.p - G * (L - s.pressure_points[0])).max() < 1e-10
    assert f.divergence() < 1e-12


def test_chorin_converges_to_poiseuille_from_rest():
    s, f = channel("chorin")
    for _ in range(400):
        f.step()
    exact = poiseuille(s.velocity_points)
    err = np.abs(f.u[0] - exact[0]).max() / exact[0].max()
    # Chorin's splitting leaves an O(dt) boundary-layer error in the steady state.
    assert err < 0.05, err
    pts = np.array([[2.0, 0.25], [3.0, 0.5]])
    np.testing.assert_allclose(f.velocity_at(pts)[:, 0], poiseuille(pts.T)[0], rtol=0.05)


def test_solvers_agree():
    _, a = channel("chorin", "fastdiag")
    _, b = channel("chorin", "direct")
    for f in (a, b):
        f.set_velocity(lambda x: np.array([np.sin(np.pi * x[1]), 0.1 * np.sin(x[0]) * x[1] * (1 - x[1])]))
        for _ in range(5):
            f.step()
    for c in range(2):
        assert np.abs(a.u[c] - b.u[c]).max() < 1e-10 * np.abs(b.u[c]).max()


def test_stokes_never_evaluates_convection(monkeypatch):
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    calls = []
    monkeypatch.setattr(s, "convection", lambda w, u: calls.append(1) or np.zeros_like(u))
    lid = {
        "x-": ("noslip",),
        "x+": ("noslip",),
        "y-": ("noslip",),
        "y+": ("velocity", lambda x, t: np.array([np.ones(x.shape[1]), np.zeros(x.shape[1])])),
    }
    stokes = ProjectionFluid(s, 1.0, 0.01, 0.01, lid, convection=False)
    stokes.step()
    assert calls == []
    ns = ProjectionFluid(s, 1.0, 0.01, 0.01, lid)
    ns.step()
    assert calls == [1]


def test_switched_off_effects_are_never_built():
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    noslip = {f: ("noslip",) for f in s.faces}
    ProjectionFluid(s, 1.0, 0.01, 0.01, noslip, convection=False, viscosity=False).step()
    built = ("_stiffness_v", "vbasis", "pbasis", "mesh")
    assert not any(b in vars(s) for b in built)
    ProjectionFluid(s, 1.0, 0.01, 0.01, noslip).step()
    assert not any(b in vars(s) for b in built)  # fast diagonalization needs no stiffness product


def test_boundary_condition_errors_say_what_is_wrong():
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    ok = {"x-": ("noslip",), "x+": ("noslip",), "y-": ("noslip",), "y+": ("noslip",)}
    with pytest.raises(ValueError, match="no condition for face\\(s\\) y\\+"):
        ProjectionFluid(s, 1, 1, 0.1, {k: v for k, v in ok.items() if k != "y+"})
    with pytest.raises(ValueError, match="unknown face\\(s\\) z-"):
        ProjectionFluid(s, 1, 1, 0.1, {**ok, "z-": ("noslip",)})
    with pytest.raises(ValueError, match="unknown kind 'wall'"):
        ProjectionFluid(s, 1, 1, 0.1, {**ok, "x-": ("wall",)})
    with pytest.raises(ValueError, match="needs a function"):
        ProjectionFluid(s, 1, 1, 0.1, {**ok, "x-": ("velocity",)})
    with pytest.raises(ValueError, match="takes no value"):
        ProjectionFluid(s, 1, 1, 0.1, {**ok, "x-": ("noslip", 1.0)})
    with pytest.raises(ValueError, match="density must be a positive"):
        ProjectionFluid(s, 0, 1, 0.1, ok)
    with pytest.raises(ValueError, match="unknown scheme"):
        ProjectionFluid(s, 1, 1, 0.1, ok, scheme="pisoo")


def plates(x):
    """Poiseuille flow between the plates y = 0 and y = H, in 3D (independent of z)."""
    return np.array([G / (2 * MU) * x[1] * (H - x[1]), 0 * x[1], 0 * x[1]])


@pytest.mark.parametrize("solver", ["fastdiag", "direct", "amg"])
def test_3d_ipcs_keeps_plane_poiseuille_flow(solver):
    s = BoxFluidSpaces((0.0, 0.0, 0.0), (L, H, 1.0), (6, 3, 2), 2)
    exact = lambda x, t: plates(x)  # noqa: E731
    bcs = {"x-": ("velocity", exact), "x+": ("traction",), "y-": ("noslip",), "y+": ("noslip",), "z-": ("velocity", exact), "z+": ("velocity", exact)}
    f = ProjectionFluid(s, rho=RHO, mu=MU, dt=0.01, bcs=bcs, scheme="ipcs", solver=solver)
    f.set_velocity(plates)
    f.p = G * (L - s.pressure_points[0])
    for _ in range(5):
        f.step()
    tol = 1e-11 if solver != "amg" else 1e-8  # CG to a relative residual of 1e-10
    assert np.abs(f.u - plates(s.velocity_points)).max() < tol
    assert np.abs(f.p - G * (L - s.pressure_points[0])).max() < 1e3 * tol


def test_3d_solvers_agree_on_a_driven_cavity_with_a_floating_pressure():
    s = BoxFluidSpaces((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (3, 3, 3), 2)
    lid = lambda x, t: np.array([np.ones(x.shape[1]), 0 * x[0], 0 * x[0]])  # noqa: E731
    bcs = {**{f: ("noslip",) for f in s.faces}, "y+": ("velocity", lid)}
    runs = {}
    for solver in ("fastdiag", "direct", "amg"):
        f = ProjectionFluid(s, 1.0, 0.1, 0.05, bcs, solver=solver)
        assert f.pressure_pinned
        for _ in range(4):
            f.step()
        runs[solver] = f
    ref = runs["fastdiag"]
    assert np.abs(ref.u).max() > 0.5 and np.isfinite(ref.u).all()
    w = s.pressure_mass(np.ones(s.n_pressure))
    for solver in ("direct", "amg"):
        f = runs[solver]
        assert np.abs(f.u - ref.u).max() < 1e-8, solver
        # Pressure up to a constant, chosen as zero mean by every strategy.
        assert abs(f.p @ w) < 1e-9 and np.abs(f.p - ref.p).max() < 1e-7 * np.abs(ref.p).max(), solver


@pytest.mark.parametrize(("scheme", "form", "convection_scheme", "dim"), [("chorin", "skew", "ab3", 3), ("ipcs", "convective", "euler", 2)])
def test_the_steps_fused_array_arithmetic_gives_the_numpy_statements_bits(monkeypatch, scheme, form, convection_scheme, dim):
    # core.combine does the right-hand side (rho/dt M u - rho sum_i w_i N_i + f) and the correction
    # in one pass; with it refused, the same step runs as separate NumPy statements.
    from afsi import core

    spaces = BoxFluidSpaces((0.0,) * dim, (1.0,) * dim, (4,) * dim, 2)
    lid = lambda x, t: np.array([x[0] * (1 - x[0])] + [0 * x[0]] * (dim - 1))  # noqa: E731
    faces = ("x-", "x+", "y-", "y+", "z-", "z+")[: 2 * dim]
    bcs = {f: ("noslip",) for f in faces} | {faces[-1]: ("velocity", lid)}
    rng = np.random.default_rng(5)
    u0 = rng.standard_normal((dim, spaces.n_velocity)) * 0.1
    force = rng.standard_normal((dim, spaces.n_velocity))
    runs = []
    for fused in (True, False):
        if not fused:
            monkeypatch.setattr(core, "combine", lambda *a, **k: False)
        f = ProjectionFluid(spaces, scheme=scheme, rho=2.0, mu=0.1, dt=0.01, bcs=bcs, convection_form=form, convection_scheme=convection_scheme)
        f.u = u0.copy()
        for _ in range(4):
            f.step(force)
        runs.append((f.u.copy(), f.p.copy()))
    assert np.abs(runs[0][0]).max() > 0.0
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_combine_refuses_what_it_cannot_do_in_place():
    from afsi import core

    out, x = np.ones(5), np.arange(5.0)
    assert core.combine(out, 2.0, 3.0, [(0.5, x)], x)
    np.testing.assert_array_equal(out, 2.0 - (0.5 * x) * 3.0 + x)
    assert not core.combine(out, 1.0, 1.0, [(1.0, out)])  # aliasing
    assert not core.combine(out, 1.0, 1.0, [(1.0, np.arange(4.0))])  # shapes
    assert not core.combine(np.ones((2, 4))[:, ::2], 1.0, 1.0)  # not contiguous
    assert not core.combine(out.astype(np.float32), 1.0, 1.0)


def test_the_lattice_roughness_of_known_fields():
    """0 for a linear field; the odd-even checkerboard 1, white noise sqrt(6)/4 and a sine of
    wavelength L on lattice spacing s along one of the three axes (2 sin(pi s / L))^2 / (4 sqrt(3)),
    each times about sqrt(15/17) on 17 nodes an axis (15 second differences a line); after the Taylor-Green vortex has run, its flow is
    resolved (below 0.01)."""
    from afsi import core
    from afsi.fluid import lattice_roughness

    grid = core.Grid([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [8, 8, 8], 2)
    idx = np.indices((17, 17, 17)).reshape(3, -1)
    x = idx / 16.0
    ends = np.sqrt(15 / 17)
    assert lattice_roughness(np.stack([1 + x[0], 2 * x[1] - x[2], x[0] + x[1]]), grid) == pytest.approx(0.0, abs=1e-12)
    assert lattice_roughness(((-1.0) ** idx.sum(axis=0))[None], grid) == pytest.approx(ends, rel=1e-12)
    noise = np.random.default_rng(1).normal(size=(3, idx.shape[1]))
    assert lattice_roughness(noise, grid) == pytest.approx(ends * np.sqrt(6) / 4, rel=0.02)
    sine = np.cos(2 * np.pi * x[0] / 0.5)[None]  # eight lattice spacings a wavelength
    assert lattice_roughness(sine, grid) == pytest.approx(ends * (2 * np.sin(np.pi / 8)) ** 2 / (4 * np.sqrt(3)), rel=0.08)
    sim = afsi.Simulation.from_scene("taylor_green", {"fluid.cells": [16, 16], "time.end": 0.1})
    summary = sim.run()
    assert 0 < summary["roughness"] < 0.01
