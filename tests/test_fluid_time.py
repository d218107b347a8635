"""Time accuracy of the projection schemes and the discrete divergence after projection, on the
Taylor-Green vortex (an exact Navier-Stokes solution) with its velocity given on every face."""

from __future__ import annotations

import numpy as np
import pytest

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid

NU, T, CELLS = 0.05, 0.4, 16
DTS = (0.04, 0.02, 0.01, 0.005)


def taylor_green(x, t):
    F = np.exp(-2 * np.pi**2 * NU * t)
    return np.array([-np.cos(np.pi * x[0]) * np.sin(np.pi * x[1]) * F, np.sin(np.pi * x[0]) * np.cos(np.pi * x[1]) * F])


def solve(scheme, dt):
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (CELLS, CELLS), 2)
    f = ProjectionFluid(s, 1.0, NU, dt, {face: ("velocity", taylor_green) for face in s.faces}, scheme=scheme)
    f.set_velocity(lambda x: taylor_green(x, 0.0))
    for _ in range(int(round(T / dt))):
        f.step()
    return f, f.divergence()


def fitted_order(dts, errors):
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


@pytest.fixture(scope="module")
def runs():
    out = {}
    for scheme in ("chorin", "ipcs"):
        # Reference: the same mesh with a 16x smaller step than the finest, so that the error is
        # the time-discretization error alone (the spatial error is common to all).
        ref, _ = solve(scheme, DTS[-1] / 16)
        res = [solve(scheme, dt) for dt in DTS]
        out[scheme] = dict(
            errors=[float(np.sqrt(np.mean((f.u - ref.u) ** 2))) for f, _ in res],
            divergence=[d for _, d in res],
            exact_error=float(np.sqrt(np.mean((ref.u - taylor_green(ref.spaces.velocity_points, ref.t)) ** 2))),
        )
    return out


def test_chorin_is_first_order_in_time(runs):
    order = fitted_order(DTS, runs["chorin"]["errors"])
    # Backward Euler with explicit convection and a first-order splitting: order 1.
    assert 0.85 <= order <= 1.2, (runs["chorin"]["errors"], order)


def test_ipcs_is_at_least_first_order_and_more_accurate_than_chorin(runs):
    e_i, e_c = runs["ipcs"]["errors"], runs["chorin"]["errors"]
    order = fitted_order(DTS, e_i)
    # The incremental splitting error is O(dt^2); backward Euler's O(dt) takes over as dt -> 0.
    assert order >= 0.95, (e_i, order)
    assert all(a < 0.5 * b for a, b in zip(e_i, e_c)), (e_i, e_c)


def test_reference_solutions_are_close_to_the_exact_flow(runs):
    # The error that the temporal study leaves out (space, and the reference's own time error) is small.
    for scheme in ("chorin", "ipcs"):
        assert runs[scheme]["exact_error"] < 2e-4, runs[scheme]["exact_error"]


def test_discrete_divergence_after_projection_vanishes_with_dt(runs):
    # Q2/Q1 with a Q1 Laplacian in the pressure step: (div u, q) is not zero after projection,
    # but at t = T it vanishes with dt (measured: order 0.91 for Chorin, 2.1 for IPCS) and is small.
    div_c, div_i = runs["chorin"]["divergence"], runs["ipcs"]["divergence"]
    assert fitted_order(DTS, div_c) >= 0.8, div_c
    assert fitted_order(DTS, div_i) >= 1.8, div_i
    assert max(div_c) < 1e-4 and max(div_i) < 2e-5, (div_c, div_i)


@pytest.mark.parametrize("scheme", ["chorin", "ipcs"])
def test_projection_removes_the_divergence_of_a_bad_start(scheme):
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (CELLS, CELLS), 2)
    f = ProjectionFluid(s, 1.0, NU, 0.01, {face: ("velocity", taylor_green) for face in s.faces}, scheme=scheme)
    # A start field far from divergence free (its divergence is O(1)).
    f.set_velocity(lambda x: taylor_green(x, 0.0) + np.array([np.sin(np.pi * x[0]) * np.sin(np.pi * x[1]), 0 * x[0]]))
    before = f.divergence()
    f.step()
    # Measured: 17x smaller after one step (the Q1 pressure Laplacian is not B M^-1 B^T, so one
    # projection is not exact), 100x (Chorin) to 300x (IPCS) after five.
    assert f.divergence() < 0.1 * before, (before, f.divergence())
    for _ in range(4):
        f.step()
    assert f.divergence() < 0.02 * before, (before, f.divergence())


def _closed_box_vortex(convection_scheme, dt, form="convective", nu=1e-4, end=2.0):
    """The Taylor-Green field in a closed no-slip unit box (16 x 16 cells) at viscosity ``nu``:
    the kinetic energy after each step over that after the first (which puts the walls in)."""
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (16, 16), 2)
    walls = {face: ("noslip",) for face in s.faces}
    f = ProjectionFluid(s, 1.0, nu, dt, walls, convection_scheme=convection_scheme, convection_form=form)
    f.set_velocity(lambda x: taylor_green(x, 0.0))
    f.step()
    start, energy = f.kinetic_energy(), []
    for _ in range(int(round(end / dt)) - 1):
        f.step()
        energy.append(f.kinetic_energy() / start)
    return np.array(energy)


def test_ab3_convection_is_stable_where_forward_euler_is_not():
    """Lattice spacing 1/32, speed 1, viscosity 1e-4, dt 0.01: CFL 0.32 but ``dt U^2 / (2 nu)``
    = 50. Forward Euler convection makes energy in a closed, unforced box (measured: 1.26x its
    start at t = 2, rising; in the skew form, which has no energy of its own, it overflows); the
    Adams-Bashforth extrapolation only loses energy in either form, and at t = 2 has that of half
    the step to 1% (measured 0.607 and 0.607 convective, 0.546 and 0.541 skew)."""
    euler = _closed_box_vortex("euler", 0.01)
    assert euler.max() > 1.1
    with np.errstate(all="ignore"):
        skew_euler = _closed_box_vortex("euler", 0.01, "skew")
    assert not np.all(np.isfinite(skew_euler)) or skew_euler.max() > 1.1
    for form in ("convective", "skew"):
        ab3, ab3_half = _closed_box_vortex("ab3", 0.01, form), _closed_box_vortex("ab3", 0.005, form)
        assert ab3.max() <= 1.0 and np.all(np.diff(ab3) <= 1e-12), form
        assert ab3[-1] == pytest.approx(ab3_half[-1], rel=0.015), form
    with pytest.raises(ValueError, match="unknown convection scheme 'ab2'; valid: euler, ab3"):
        _closed_box_vortex("ab2", 0.01)
    with pytest.raises(ValueError, match="unknown convection form 'rotational'; valid: convective, skew"):
        _closed_box_vortex("ab3", 0.01, "rotational")
