"""Tests of the Python face of the coupling core (afsi.core over afsi._core).

Conventions under test are the docstrings of python/afsi/core.py and python/afsi/_core.pyi and the
definitions in crates/afsi-core/src/{grid,kernel,coupling,dofmap}.rs. References are computed
here independently: closed-form kernels in numpy, brute-force O(m * num_nodes) spreading and
interpolation from ``core.delta``.
"""

from __future__ import annotations

import ast
import inspect
import math
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from afsi_testlib import (
    CLOSED_FORM,
    IB6_K,
    KERNELS,
    WIDTH,
    adjoint_gap,
    brute_interpolate,
    brute_spread,
    grid_2d,
    grid_3d,
    interior_points,
    message_names_point,
    names_index,
    points_near_and_on_walls,
    truncated_mass,
)

import afsi
import afsi._core as native
from afsi import core
from afsi.errors import CoreError, DofMapError, GridError, KernelError, OutsideBoxError, ShapeError, SolverError

ROOT = pathlib.Path(__file__).resolve().parents[1]
DIMS = [2, 3]


def small_grid(dim, order=2):
    return grid_2d(order) if dim == 2 else grid_3d(order)


def vol(g):
    return float(np.prod(g.spacing))


# =============================================================================================
# 1. Contract: Grid shape, spacing, node coordinates, locate
# =============================================================================================

GRID_CASES = [
    ((0.0, 0.0), (1.0, 1.0), (16, 16)),
    ((-1.0, 0.5), (3.0, 2.25), (13, 7)),
    ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (4, 5, 6)),
    ((0.0, -0.5, 1.0), (2.0, 0.5, 1.5), (7, 3, 4)),
]


def test_contract_example_exactly():
    g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(16, 16), order=2)
    assert g.shape == (33, 33) and type(g.shape) is tuple
    assert g.spacing == (1 / 32, 1 / 32) and type(g.spacing) is tuple
    g1 = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(16, 16), order=1)
    assert g1.shape == (17, 17) and g1.spacing == (1 / 16, 1 / 16)
    g3 = core.Grid(lower=(0.0, 0.0, 0.0), upper=(1.0, 2.0, 4.0), cells=(8, 8, 8), order=2)
    assert g3.shape == (17, 17, 17) and g3.spacing == (1 / 16, 2 / 16, 4 / 16)
    # order defaults to 2
    assert core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(16, 16)).shape == (33, 33)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("lower,upper,cells", GRID_CASES)
def test_grid_properties(lower, upper, cells, order):
    g = core.Grid(lower=lower, upper=upper, cells=cells, order=order)
    d = len(cells)
    assert g.dim == d and g.order == order
    assert g.lower == tuple(lower) and g.upper == tuple(upper) and g.cells == tuple(cells)
    assert type(g.shape) is tuple and g.shape == tuple(order * c + 1 for c in cells)
    assert type(g.spacing) is tuple and len(g.spacing) == d
    for a in range(d):
        assert g.spacing[a] == pytest.approx((upper[a] - lower[a]) / (order * cells[a]), rel=1e-15, abs=0)
    assert g.num_nodes == math.prod(g.shape)
    assert g.lattice_cell_volume == pytest.approx(math.prod(g.spacing), rel=1e-15, abs=0)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("lower,upper,cells", GRID_CASES)
def test_node_coordinates_are_the_lattice_in_c_order(lower, upper, cells, order):
    g = core.Grid(lower=lower, upper=upper, cells=cells, order=order)
    x = g.node_coordinates()
    assert x.dtype == np.float64 and x.shape == (g.num_nodes, g.dim)
    axes = [np.linspace(lower[a], upper[a], g.shape[a]) for a in range(g.dim)]
    want = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, g.dim)  # C order
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-14 * max(map(abs, lower + upper)))
    assert np.array_equal(x[0], lower) and np.array_equal(x[-1], upper)
    # Last axis fastest: rows 0 and 1 differ in the last coordinate only.
    assert np.array_equal(x[0, :-1], x[1, :-1]) and x[1, -1] > x[0, -1]


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("lower,upper,cells", GRID_CASES)
def test_locate_node_coordinates(lower, upper, cells, order, rng):
    g = core.Grid(lower=lower, upper=upper, cells=cells, order=order)
    x = g.node_coordinates()
    idx = g.locate(x)
    assert idx.dtype == np.int64 and idx.shape == (g.num_nodes,)
    assert np.array_equal(idx, np.arange(g.num_nodes))
    perm = rng.permutation(g.num_nodes)
    assert np.array_equal(g.locate(x[perm]), perm)
    # Perturbed by 1e-9 (far below the default tolerance of 1e-6 lattice spacings), also across the walls.
    xp = x[perm] + 1e-9 * rng.choice([-1.0, 1.0], size=x.shape)
    assert np.array_equal(g.locate(xp), perm)
    # Non-contiguous and float32-free views work too.
    assert np.array_equal(g.locate(np.asfortranarray(x[perm])), perm)
    assert np.array_equal(g.locate(x[::3]), np.arange(g.num_nodes)[::3])


def test_locate_tolerance_and_box_edges():
    g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 2.0), cells=(4, 4), order=2)
    h = g.spacing
    # Within tol outside the box: maps to the wall node.
    p = np.array([[1.0 + 1e-3 * h[0] * 1e-4, -1e-10]])
    assert g.locate(p)[0] == (g.shape[0] - 1) * g.shape[1] + 0
    # A larger explicit tolerance accepts a point 0.1 spacings off the lattice; the default does not.
    q = np.array([[0.1 * h[0], 0.0]])
    assert g.locate(q, tol=0.2)[0] == 0
    with pytest.raises(ValueError):
        g.locate(q)
    for bad_tol in (-0.1, 0.5, 0.7, float("nan")):
        with pytest.raises(ValueError):
            g.locate(q, tol=bad_tol)


def test_locate_errors():
    g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(16, 16), order=2)
    x = g.node_coordinates()[:10].copy()
    # Off the lattice: the message names the DoF (row) and its coordinate.
    bad = x.copy()
    bad[7] = [0.5 + 0.3 / 32, 0.25]
    with pytest.raises(ValueError) as e:
        g.locate(bad)
    msg = str(e.value)
    assert names_index(msg, 7), msg
    assert message_names_point(msg, bad[7]), msg
    assert "lattice" in msg, msg
    # Outside the box.
    out = x.copy()
    out[4] = [0.5, 1.25]
    with pytest.raises(ValueError) as e:
        g.locate(out)
    msg = str(e.value)
    assert "outside" in msg and names_index(msg, 4) and message_names_point(msg, out[4]), msg
    out[4] = [-0.01, 0.5]
    with pytest.raises(ValueError, match="outside"):
        g.locate(out)
    # Not finite.
    out[4] = [np.nan, 0.5]
    with pytest.raises(ValueError):
        g.locate(out)
    # Wrong column count / rank.
    with pytest.raises(ValueError):
        g.locate(np.zeros((3, 3)))
    with pytest.raises(ValueError):
        g.locate(np.zeros((3, 1)))
    with pytest.raises(ValueError):
        g.locate(np.zeros(4))
    g3 = core.Grid(lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), cells=(2, 2, 2), order=1)
    with pytest.raises(ValueError):
        g3.locate(np.zeros((3, 2)))


# =============================================================================================
# 2. Kernels
# =============================================================================================


def test_kernel_names_and_widths():
    assert core.KERNELS == KERNELS
    assert tuple(native.KERNELS) == KERNELS
    for k in KERNELS:
        assert core.kernel_width(k) == WIDTH[k]


def _r_samples(k, rng):
    w = WIDTH[k]
    breaks = np.arange(-w - 2, w + 2.5, 0.5)  # every half-integer: all piece boundaries
    return np.concatenate(
        [
            np.linspace(-w / 2 - 1, w / 2 + 1, 4001),
            breaks,
            np.nextafter(breaks, np.inf),
            np.nextafter(breaks, -np.inf),
            rng.uniform(-w / 2 - 0.5, w / 2 + 0.5, 2000),
        ]
    )


@pytest.mark.parametrize("k", sorted(CLOSED_FORM))
def test_delta_matches_closed_form(k, rng):
    r = _r_samples(k, rng)
    got = core.delta(k, r)
    want = CLOSED_FORM[k](r)
    err = np.abs(got - want)
    assert err.max() <= 1e-14, f"{k}: max error {err.max():.3e} at r = {r[np.argmax(err)]!r}"


@pytest.mark.parametrize("k", KERNELS)
def test_delta_vanishes_outside_support_and_is_even(k, rng):
    w = WIDTH[k]
    outside = np.array([w / 2, np.nextafter(w / 2, np.inf), w / 2 + 1e-9, w / 2 + 0.3, w, 10.0, 1e6, np.inf])
    outside = np.concatenate([outside, -outside, rng.uniform(w / 2, 3 * w, 200) * rng.choice([-1, 1], 200)])
    assert np.array_equal(core.delta(k, outside), np.zeros_like(outside))
    r = _r_samples(k, rng)
    np.testing.assert_allclose(core.delta(k, -r), core.delta(k, r), rtol=0, atol=1e-15)
    assert np.all(core.delta(k, r) >= 0.0), f"{k} is negative somewhere"


@pytest.mark.parametrize("k", KERNELS)
def test_delta_is_continuous_at_piece_boundaries(k):
    b = np.arange(-WIDTH[k] / 2, WIDTH[k] / 2 + 0.25, 0.5)
    eps = 1e-9
    jump = np.abs(core.delta(k, b + eps) - core.delta(k, b - eps))
    assert jump.max() < 1e-8, f"{k}: jump {jump.max():.3e} at r = {b[np.argmax(jump)]}"


def _stencil_sums(k, n=1000):
    """r in [0, 1) and the values phi(r - j) over every j that can matter."""
    r = np.arange(n) / n
    j = np.arange(-WIDTH[k] - 1, WIDTH[k] + 2)
    d = r[:, None] - j[None, :]
    return d, np.asarray(core.delta(k, d))


@pytest.mark.parametrize("k", KERNELS)
def test_partition_of_unity_and_first_moment(k):
    d, p = _stencil_sums(k)
    assert np.abs(p.sum(axis=1) - 1.0).max() <= 1e-14
    assert np.abs((d * p).sum(axis=1)).max() <= 1e-14


def test_sum_of_squares_ib4_and_ib3():
    _, p = _stencil_sums("ib4")
    assert np.abs((p**2).sum(axis=1) - 3.0 / 8.0).max() <= 1e-14
    _, p = _stencil_sums("ib3")
    assert np.abs((p**2).sum(axis=1) - 1.0 / 2.0).max() <= 1e-14


def test_ib6_moment_conditions():
    """Bao, Kaiser & Peskin (2016): the six conditions that define the six-point kernel."""
    assert IB6_K == pytest.approx(59 / 60 * (1 - math.sqrt(1 - 3220 / 3481)), rel=1e-15)
    d, p = _stencil_sums("ib6", 4000)
    j = np.arange(-7, 8)
    assert p.shape[1] == j.size
    assert np.abs(p.sum(axis=1) - 1.0).max() <= 1e-14, "partition of unity"
    even = p[:, (j % 2) == 0].sum(axis=1)
    assert np.abs(even - 0.5).max() <= 1e-14, "even-odd condition"
    assert np.abs((d * p).sum(axis=1)).max() <= 1e-14, "first moment"
    assert np.abs((d**2 * p).sum(axis=1) - IB6_K).max() <= 1e-14, "second moment K"
    assert np.abs((d**3 * p).sum(axis=1)).max() <= 1e-14, "third moment"
    # Constant sum of squares. At r = 0 (phi(+-3) = 0) the conditions above give phi(0) = 5/8 - K/4,
    # phi(+-1) = 1/4, phi(+-2) = (K - 1/2)/8, hence the constant:
    c = (5 / 8 - IB6_K / 4) ** 2 + 2 * (1 / 4) ** 2 + 2 * ((IB6_K - 0.5) / 8) ** 2
    assert np.abs((p**2).sum(axis=1) - c).max() <= 1e-14, "sum of squares"
    assert p.min() >= 0.0, "non-negativity"
    assert core.delta("ib6", 3.0) == 0.0 and core.delta("ib6", 2.999) > 0.0


def _d3_one_sided(k, b, h, side):
    x = b + side * h * np.arange(4)
    v = np.asarray(core.delta(k, x))
    return side * (v[3] - 3 * v[2] + 3 * v[1] - v[0]) / h**3


def test_ib6_three_continuous_derivatives():
    h = 1e-3
    # Centered third differences near and across every piece boundary stay bounded (|phi'''| ~ 1).
    x = np.concatenate([b + np.linspace(-0.02, 0.02, 401) for b in range(-3, 4)])
    f = lambda t: np.asarray(core.delta("ib6", t))  # noqa: E731
    d3 = (f(x + 2 * h) - 2 * f(x + h) + 2 * f(x - h) - f(x - 2 * h)) / (2 * h**3)
    assert np.abs(d3).max() < 2.0
    # One-sided third derivatives agree across the boundaries (jump -> 0 with h: C^3) ...
    for b in range(-3, 4):
        jump = _d3_one_sided("ib6", b, h, +1) - _d3_one_sided("ib6", b, h, -1)
        assert abs(jump) < 0.05, f"phi''' jumps by {jump} at r = {b}"
    # ... while the same detector sees the cubic B-spline's (only C^2) jump of 4 at r = 1.
    assert abs(_d3_one_sided("bspline4", 1.0, h, +1) - _d3_one_sided("bspline4", 1.0, h, -1)) > 1.0


def test_delta_input_forms():
    assert type(core.delta("ib4", 0.3)) is float
    assert type(core.delta("ib4", np.float64(0.3))) is float
    assert type(core.delta("ib4", np.array(0.3))) is float
    assert core.delta("ib4", 0.3) == pytest.approx(float(CLOSED_FORM["ib4"](0.3)), abs=1e-15)
    assert type(core.delta("linear", 1)) is float and core.delta("linear", 1) == 0.0
    r = np.linspace(-2.5, 2.5, 24).reshape(2, 3, 4)
    out = core.delta("ib4", r)
    assert isinstance(out, np.ndarray) and out.shape == (2, 3, 4) and out.dtype == np.float64
    assert np.array_equal(out.ravel(), core.delta("ib4", r.ravel()))
    assert core.delta("ib4", np.zeros((0, 3))).shape == (0, 3)
    # Non-contiguous, Fortran order, float32, lists.
    assert np.array_equal(core.delta("ib6", r[:, ::2, 1:]), core.delta("ib6", np.ascontiguousarray(r[:, ::2, 1:])))
    assert np.array_equal(core.delta("ib6", np.asfortranarray(r)), core.delta("ib6", r))
    r32 = r.astype(np.float32)
    assert np.array_equal(core.delta("bspline3", r32), core.delta("bspline3", r32.astype(np.float64)))
    assert np.array_equal(core.delta("ib3", [0.0, 0.5, 1.0]), core.delta("ib3", np.array([0.0, 0.5, 1.0])))
    assert math.isnan(core.delta("ib4", float("nan")))


# =============================================================================================
# 3. Interpolation and spreading
# =============================================================================================


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_partition_of_unity_interior(k, dim, rng):
    for order in (1, 2):
        g = small_grid(dim, order)
        X = interior_points(g, 300, WIDTH[k] / 2, rng)
        one = core.interpolate(g, k, np.ones(g.num_nodes), X)
        assert one.shape == (X.shape[0],)
        assert np.abs(one - 1.0).max() <= 1e-13
        three = core.interpolate(g, k, np.ones((g.num_nodes, 3)), X)
        assert np.abs(three - 1.0).max() <= 1e-13


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_linear_fields_interpolated_exactly(k, dim, rng):
    g = small_grid(dim)
    X = interior_points(g, 300, WIDTH[k] / 2, rng)
    x = g.node_coordinates()
    a, b = 0.7, np.array([1.3, -2.1, 0.4][:dim])
    got = core.interpolate(g, k, a + x @ b, X)
    want = a + X @ b
    scale = abs(a) + np.abs(b) @ np.maximum(np.abs(g.lower), np.abs(g.upper))
    assert np.abs(got - want).max() <= 1e-12 * scale
    # Vector version: each component its own linear field.
    B = rng.standard_normal((dim, 3))
    got = core.interpolate(g, k, x @ B, X)
    scale = np.abs(B).T @ np.maximum(np.abs(g.lower), np.abs(g.upper))
    assert np.all(np.abs(got - X @ B).max(axis=0) <= 1e-12 * scale)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_spread_total_interior(k, dim, rng):
    g = small_grid(dim)
    X = interior_points(g, 300, WIDTH[k] / 2, rng)
    F = rng.uniform(-1, 1, (X.shape[0], 2))
    f = core.spread(g, k, F, X)
    assert f.shape == (g.num_nodes, 2)
    np.testing.assert_allclose(f.sum(axis=0) * vol(g), F.sum(axis=0), rtol=0, atol=1e-12 * np.abs(F).sum())


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_adjointness_including_walls(k, dim, rng):
    for order in (1, 2):
        g = small_grid(dim, order)
        X = np.vstack([points_near_and_on_walls(g, 150, rng), interior_points(g, 50, 0.0, rng)])
        for nc in (1, 3):
            F = rng.uniform(-1, 1, (X.shape[0], nc))
            u = rng.uniform(-1, 1, (g.num_nodes, nc))
            gap, scale = adjoint_gap(g, k, F, u, X)
            assert gap <= 1e-12 * scale, f"order {order}, {nc} components: gap {gap:.3e}, scale {scale:.3e}"


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_brute_force_reference_with_walls(k, dim, rng):
    for order in (1, 2):
        g = small_grid(dim, order)
        X = points_near_and_on_walls(g, 45, rng)
        F = rng.uniform(-1, 1, (X.shape[0], 2))
        u = rng.uniform(-1, 1, (g.num_nodes, 2))
        got_i = core.interpolate(g, k, u, X)
        got_s = core.spread(g, k, F, X)
        np.testing.assert_allclose(got_i, brute_interpolate(g, k, u, X), rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_s, brute_spread(g, k, F, X), rtol=0, atol=1e-12 / vol(g))


@pytest.mark.parametrize("dim", DIMS)
def test_one_dimensional_values(dim, rng):
    g = small_grid(dim)
    X = points_near_and_on_walls(g, 30, rng)
    u = rng.standard_normal(g.num_nodes)
    F = rng.standard_normal(X.shape[0])
    for k in ("ib4", "bspline3"):
        i1 = core.interpolate(g, k, u, X)
        s1 = core.spread(g, k, F, X)
        assert i1.shape == (X.shape[0],) and s1.shape == (g.num_nodes,)
        assert np.array_equal(i1, core.interpolate(g, k, u[:, None], X)[:, 0])
        assert np.array_equal(s1, core.spread(g, k, F[:, None], X)[:, 0])
        p = core.Plan(g, k, X)
        assert np.array_equal(p.interpolate(u), i1) and np.array_equal(p.spread(F), s1)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("nc", [1, 2, 3, 5])
def test_components_are_independent(nc, dim, rng):
    g = small_grid(dim)
    X = points_near_and_on_walls(g, 60, rng)
    for k in ("linear", "ib4", "ib6"):
        u = rng.standard_normal((g.num_nodes, nc))
        F = rng.standard_normal((X.shape[0], nc))
        iv = core.interpolate(g, k, u, X)
        sv = core.spread(g, k, F, X)
        assert iv.shape == (X.shape[0], nc) and sv.shape == (g.num_nodes, nc)
        for c in range(nc):
            ic = core.interpolate(g, k, u[:, c], X)
            sc = core.spread(g, k, F[:, c], X)
            np.testing.assert_allclose(iv[:, c], ic, rtol=0, atol=1e-14 * np.abs(u).max())
            np.testing.assert_allclose(sv[:, c], sc, rtol=0, atol=1e-14 * np.abs(F).max() / vol(g))
        if nc == 5:
            # and equal to the brute-force reference
            np.testing.assert_allclose(iv, brute_interpolate(g, k, u, X), rtol=0, atol=1e-12 * np.abs(u).max())
            np.testing.assert_allclose(sv, brute_spread(g, k, F, X), rtol=0, atol=1e-12 * np.abs(F).max() / vol(g))


@pytest.mark.parametrize("dim", DIMS)
def test_noncontiguous_and_float32_inputs(dim, rng):
    g = small_grid(dim)
    Xbig = points_near_and_on_walls(g, 80, rng)
    Xs = Xbig[::2]  # strided view
    ubig = rng.standard_normal((g.num_nodes, 6))
    us = ubig[:, ::2]  # (N, 3) non-contiguous
    Fbig = rng.standard_normal((Xbig.shape[0], 4))
    Fs = Fbig[::2, 1:]  # (m, 3) non-contiguous
    Xc, uc, Fc = (np.ascontiguousarray(a) for a in (Xs, us, Fs))
    for k in ("ib4", "ib3", "ib6"):
        ref_i = core.interpolate(g, k, uc, Xc)
        ref_s = core.spread(g, k, Fc, Xc)
        for X in (Xs, np.asfortranarray(Xc)):
            for u in (us, np.asfortranarray(uc)):
                assert np.array_equal(core.interpolate(g, k, u, X), ref_i)
            for F in (Fs, np.asfortranarray(Fc)):
                assert np.array_equal(core.spread(g, k, F, X), ref_s)
        p = core.Plan(g, k, Xs)
        assert np.array_equal(p.interpolate(us), ref_i) and np.array_equal(p.spread(Fs), ref_s)
        # float32 inputs equal float64 inputs holding the same (exactly convertible) values.
        X32 = Xc.astype(np.float32)
        inside = np.all((X32 >= np.array(g.lower)) & (X32 <= np.array(g.upper)), axis=1)
        X32 = X32[inside]
        u32, F32 = uc.astype(np.float32), Fc[inside].astype(np.float32)
        assert X32.shape[0] > 20
        X64, u64, F64 = (a.astype(np.float64) for a in (X32, u32, F32))
        assert np.array_equal(core.interpolate(g, k, u32, X32), core.interpolate(g, k, u64, X64))
        assert np.array_equal(core.spread(g, k, F32, X32), core.spread(g, k, F64, X64))
    # Integer point coordinates (nodes of a unit-spaced grid) are accepted.
    gi = core.Grid(lower=(0.0, 0.0), upper=(4.0, 4.0), cells=(4, 4), order=1)
    Xi = np.array([[1, 2], [3, 3]])
    assert np.array_equal(core.interpolate(gi, "ib4", np.ones(25), Xi), core.interpolate(gi, "ib4", np.ones(25), Xi.astype(float)))


@pytest.mark.parametrize("dim", DIMS)
def test_out_arrays(dim, rng):
    g = small_grid(dim)
    X = points_near_and_on_walls(g, 40, rng)
    m, n = X.shape[0], g.num_nodes
    p = core.Plan(g, "ib4", X)
    for nc in (1, 3, 5):
        u1, u2 = rng.standard_normal((2, n, nc))
        F1, F2 = rng.standard_normal((2, m, nc))
        oi = np.full((m, nc), np.nan)
        res = p.interpolate(u1, out=oi)
        assert res is oi and np.array_equal(oi, p.interpolate(u1))
        res = p.interpolate(u2, out=oi)  # overwritten, not accumulated
        assert res is oi and np.array_equal(oi, p.interpolate(u2))
        os_ = np.full((n, nc), 1e300)
        res = p.spread(F1, out=os_)
        assert res is os_ and np.array_equal(os_, p.spread(F1))
        res = p.spread(F2, out=os_)
        assert res is os_ and np.array_equal(os_, p.spread(F2))
    # One component: a 1D out works for 1D values.
    oi = np.full(m, np.nan)
    u = rng.standard_normal(n)
    assert p.interpolate(u, out=oi) is oi and np.array_equal(oi, p.interpolate(u))
    os_ = np.full(n, -7.0)
    F = rng.standard_normal(m)
    assert p.spread(F, out=os_) is os_ and np.array_equal(os_, p.spread(F))
    assert np.array_equal(p.spread(F, out=os_), p.spread(F))
    # Bad out arrays.
    u3, F3 = rng.standard_normal((n, 3)), rng.standard_normal((m, 3))
    bad_outs = [
        np.zeros((m, 2)),
        np.zeros((m + 1, 3)),
        np.zeros((m, 3), dtype=np.float32),
        np.zeros((m, 6))[:, ::2],
        np.asfortranarray(np.zeros((m, 3))),
        [[0.0] * 3] * m,
    ]
    ro = np.zeros((m, 3))
    ro.flags.writeable = False
    bad_outs.append(ro)
    for o in bad_outs:
        with pytest.raises(ValueError):
            p.interpolate(u3, out=o)
    for o in [np.zeros((n, 2)), np.zeros((n - 1, 3)), np.zeros((n, 3), dtype=np.float32), np.zeros((n, 6))[:, ::2]]:
        with pytest.raises(ValueError):
            p.spread(F3, out=o)


@pytest.mark.parametrize("dim", DIMS)
def test_no_points(dim):
    g = small_grid(dim)
    X = np.zeros((0, dim))
    s = core.spread(g, "ib4", np.zeros((0, 2)), X)
    assert s.shape == (g.num_nodes, 2) and not s.any()
    i = core.interpolate(g, "ib4", np.ones((g.num_nodes, 2)), X)
    assert i.shape == (0, 2)
    assert core.Plan(g, "ib6", X).num_points == 0


# =============================================================================================
# 4. Boundary policy
# =============================================================================================


def _wall_points(g, rng):
    lo, hi = np.array(g.lower), np.array(g.upper)
    d = g.dim
    pts = []
    for a in range(d):
        for wall in (lo[a], hi[a]):
            p = lo + (hi - lo) * rng.uniform(0.3, 0.7, d)
            p[a] = wall
            pts.append(p)
    pts += [lo.copy(), hi.copy()]
    mixed = lo.copy()
    mixed[-1] = hi[-1]
    pts.append(mixed)
    # On a wall and between lattice nodes along the wall.
    p = lo + np.array(g.spacing) * 2.37
    p[0] = hi[0]
    pts.append(p)
    return np.array(pts)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_points_on_walls_keep_truncated_weights(k, dim, rng):
    for order in (1, 2):
        g = small_grid(dim, order)
        P = _wall_points(g, rng)
        one = core.interpolate(g, k, np.ones(g.num_nodes), P)
        total = core.spread(g, k, np.ones(P.shape[0]), P).sum() * vol(g)
        want = np.array([truncated_mass(g, k, p) for p in P])
        np.testing.assert_allclose(one, want, rtol=0, atol=1e-14)
        if k != "linear":
            assert np.all(one < 1.0 - 1e-3), one
        # Spreading truncates alike: the force kept on the lattice is the same fraction.
        assert abs(total - want.sum()) <= 1e-13 * P.shape[0]
        # Point by point: spread of each point alone.
        for p, w in zip(P, want, strict=True):
            s = core.spread(g, k, np.array([1.0]), p[None, :])
            assert abs(s.sum() * vol(g) - w) <= 1e-13


@pytest.mark.parametrize("dim", DIMS)
def test_points_outside_the_box_are_named(dim, rng):
    g = small_grid(dim)
    lo, hi = np.array(g.lower), np.array(g.upper)
    m = 12
    for a in range(dim):
        for bad in (lo[a] - 1e-12, hi[a] + 1e-12, np.nextafter(hi[a], np.inf), np.nextafter(lo[a], -np.inf), hi[a] + 5.0):
            i = int(rng.integers(m))
            X = interior_points(g, m, 0.0, rng)
            X[i, a] = bad
            for call in (
                lambda X=X: core.spread(g, "ib4", np.ones(m), X),
                lambda X=X: core.interpolate(g, "ib4", np.ones(g.num_nodes), X),
                lambda X=X: core.Plan(g, "ib6", X),
            ):
                with pytest.raises(ValueError) as e:
                    call()
                msg = str(e.value)
                assert "outside" in msg, msg
                assert names_index(msg, i), msg
                assert message_names_point(msg, X[i]), msg


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_points(bad, rng):
    g = grid_2d()
    X = interior_points(g, 9, 0.0, rng)
    X[5, 1] = bad
    for call in (
        lambda: core.spread(g, "ib4", np.ones(9), X),
        lambda: core.interpolate(g, "ib4", np.ones(g.num_nodes), X),
        lambda: core.Plan(g, "linear", X),
    ):
        with pytest.raises(ValueError) as e:
            call()
        msg = str(e.value)
        assert "not finite" in msg and names_index(msg, 5) and message_names_point(msg, X[5]), msg


def test_first_offending_point_is_named(rng):
    g = grid_3d()
    X = interior_points(g, 5000, 0.0, rng)
    X[3100, 2] = -1.0
    X[3700, 0] = 99.0
    X[4999, 1] = np.nan
    with pytest.raises(ValueError) as e:
        core.spread(g, "ib4", np.ones(5000), X)
    assert names_index(str(e.value), 3100) and not names_index(str(e.value), 3700), str(e.value)


# =============================================================================================
# 5. Errors
# =============================================================================================


def test_unknown_kernel_lists_the_valid_names(rng):
    g = grid_2d()
    X = interior_points(g, 3, 0.0, rng)
    calls = [
        lambda k: core.delta(k, 0.5),
        lambda k: core.delta(k, np.zeros(3)),
        lambda k: core.kernel_width(k),
        lambda k: core.Plan(g, k, X),
        lambda k: core.interpolate(g, k, np.ones(g.num_nodes), X),
        lambda k: core.spread(g, k, np.ones(3), X),
    ]
    for bad in ("ib5", "IB4", "", "gaussian"):
        for call in calls:
            with pytest.raises(ValueError) as e:
                call(bad)
            msg = str(e.value)
            assert all(name in msg for name in KERNELS), msg


def test_wrong_value_and_point_shapes(rng):
    g = grid_2d()
    n = g.num_nodes
    X = interior_points(g, 7, 0.0, rng)
    p = core.Plan(g, "ib4", X)
    bad_u = [np.ones(n - 1), np.ones((n + 1, 2)), np.ones((n, 2, 1)), np.ones((1, n)), np.ones((n, 0)), np.ones(())]
    bad_F = [np.ones(6), np.ones((8, 2)), np.ones((7, 2, 1)), np.ones((1, 7)), np.ones((7, 0)), np.ones(())]
    for u in bad_u:
        with pytest.raises(ValueError):
            core.interpolate(g, "ib4", u, X)
        with pytest.raises(ValueError):
            p.interpolate(u)
    for F in bad_F:
        with pytest.raises(ValueError):
            core.spread(g, "ib4", F, X)
        with pytest.raises(ValueError):
            p.spread(F)
    for Xb in [X[:, :1], np.hstack([X, X[:, :1]]), X.ravel(), X[None], np.ones(())]:
        with pytest.raises(ValueError):
            core.interpolate(g, "ib4", np.ones(n), Xb)
        with pytest.raises(ValueError):
            core.spread(g, "ib4", np.ones(7), Xb)
        with pytest.raises(ValueError):
            core.Plan(g, "ib4", Xb)


@pytest.mark.parametrize(
    "lower,upper,cells,order",
    [
        ((0.0, 0.0), (1.0, 1.0, 1.0), (4, 4), 2),  # mismatched lengths
        ((0.0, 0.0), (1.0, 1.0), (4, 4, 4), 2),
        ((0.0, 0.0, 0.0), (1.0, 1.0), (4, 4, 4), 1),
        ((0.0,), (1.0,), (4,), 2),  # 1D
        ((0.0,) * 4, (1.0,) * 4, (2,) * 4, 2),  # 4D
        ((0.0, 0.0), (1.0, 1.0), (4, 4), 3),  # order 3
        ((0.0, 0.0), (1.0, 1.0), (4, 4), 0),
        ((0.0, 0.0), (1.0, 1.0), (0, 4), 2),  # zero cells
        ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (4, 4, 0), 1),
        ((0.0, 0.0), (1.0, 1.0), (-4, 4), 2),  # negative cells
        ((0.0, 0.0), (1.0, 1.0), (4.5, 4), 2),  # fractional cells
        ((0.0, 0.0), (1.0, 0.0), (4, 4), 2),  # upper == lower
        ((0.0, 1.0), (1.0, 0.5), (4, 4), 2),  # upper < lower
        ((0.0, 0.0), (np.nan, 1.0), (4, 4), 2),
        ((0.0, -np.inf), (1.0, 1.0), (4, 4), 2),
    ],
)
def test_invalid_grids(lower, upper, cells, order):
    with pytest.raises(ValueError):
        core.Grid(lower=lower, upper=upper, cells=cells, order=order)


@pytest.mark.parametrize("cells,order", [((2**63, 2), 2), ((2**64 - 1, 2), 1), ((2**62, 1), 2)], ids=["2^63x2", "2^64-1", "2^62"])
def test_grid_with_overflowing_cell_count_is_rejected(cells, order):
    """order * cells + 1 lattice nodes per axis must not wrap around in the native integer type."""
    try:
        g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=cells, order=order)
    except ValueError:
        return
    pytest.fail(f"cells={cells}, order={order} accepted: shape {g.shape}, spacing {g.spacing}, num_nodes {g.num_nodes}")


def _bad_integer_calls():
    g = grid_2d()
    X = np.full((3, 2), 0.5)
    x = g.node_coordinates()
    return {
        "grid order -1": lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (4, 4), order=-1),
        "grid order 2.5": lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (4, 4), order=2.5),
        "grid cells 2**64": lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (2**64, 4)),
        "threads 0": lambda: core.spread(g, "ib4", np.ones(3), X, threads=0),
        "threads -1 spread": lambda: core.spread(g, "ib4", np.ones(3), X, threads=-1),
        "threads -1 plan": lambda: core.Plan(g, "ib4", X, threads=-1),
        "threads -1 interpolate": lambda: core.Plan(g, "ib4", X).interpolate(np.ones(g.num_nodes), threads=-1),
        "ncomp 0": lambda: core.DofMap.interleaved(g, x, 0),
        "ncomp -1 interleaved": lambda: core.DofMap.interleaved(g, x, -1),
        "ncomp -1 blocked": lambda: core.DofMap.blocked(g, x, -1),
        "ncomp -1 from_dofs": lambda: core.DofMap.from_dofs(g, x, np.zeros(len(x), dtype=int), -1),
        "negative component": lambda: core.DofMap.from_dofs(g, x[:2], [0, -1], 2),
    }


@pytest.mark.parametrize("case", list(_bad_integer_calls()))
def test_bad_integer_arguments_raise_value_error(case):
    """Every error of the core is a ValueError, also for out-of-range integers (no OverflowError,
    TypeError or PanicException leaking from the native conversion)."""
    with pytest.raises(ValueError):
        _bad_integer_calls()[case]()


def test_every_core_error_is_a_value_error(rng):
    """A sweep of bad calls: each must raise a ValueError, and exactly the core error class of
    its kind (subclasses of Exception only: a PanicException, which derives from BaseException,
    fails this test)."""
    g = grid_2d()
    X = interior_points(g, 4, 0.0, rng)
    x = g.node_coordinates()
    dm = core.DofMap.interleaved(g, x, 2)
    bad = [
        (GridError, lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (4, 4), 3)),
        (GridError, lambda: core.Grid((0.0, 0.0), (0.0, 1.0), (4, 4))),
        (GridError, lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (0, 4))),
        (GridError, lambda: core.Grid((0.0, 0.0), (1.0, 1.0), (4, 4), 0)),
        (GridError, lambda: core.Grid((0.0,), (1.0,), (4,))),
        (KernelError, lambda: core.delta("nope", 0.0)),
        (KernelError, lambda: core.Plan(g, "nope", X)),
        (ShapeError, lambda: core.interpolate(g, "ib4", np.ones(3), X)),
        (ShapeError, lambda: core.spread(g, "ib4", np.ones(3), X)),
        (OutsideBoxError, lambda: core.spread(g, "ib4", np.ones(4), X + 10.0)),
        (OutsideBoxError, lambda: core.Plan(g, "ib4", X).set_points(X - 10.0)),
        (DofMapError, lambda: g.locate(x[:3] + 0.3 * g.spacing[0])),
        (DofMapError, lambda: g.locate(x[:3] + 10.0)),
        (ShapeError, lambda: g.locate(x[:3], tol=0.9)),
        (ShapeError, lambda: g.locate(np.zeros((3, 3)))),
        (ShapeError, lambda: dm.to_lattice(np.ones(3))),
        (ShapeError, lambda: dm.to_lattice(np.ones((2 * g.num_nodes, 1)))),
        (ShapeError, lambda: dm.from_lattice(np.ones((g.num_nodes, 3)))),
        (ShapeError, lambda: dm.from_lattice(np.ones((g.num_nodes + 1, 2)))),
        (ShapeError, lambda: core.DofMap.from_dofs(g, x[:3], [0, 1], 2)),
        (ShapeError, lambda: core.DofMap.from_dofs(g, x[:3], [[0, 1, 0]], 2)),
        (DofMapError, lambda: core.DofMap.from_dofs(g, x[:2], [0, 5], 2)),
        (DofMapError, lambda: core.DofMap.from_dofs(g, x[:2], [0, -1], 2)),
        (DofMapError, lambda: core.DofMap.from_dofs(g, x[:2], [0, 0], 0)),
        (DofMapError, lambda: core.DofMap.from_dofs(g, x[:2], [0, 0], 2**62)),
        (DofMapError, lambda: core.DofMap.interleaved(g, x[:2], 2**62)),
        (DofMapError, lambda: core.DofMap.from_dofs(g, np.vstack([x[:1], x[:1]]), [1, 1], 2)),
        (ShapeError, lambda: core.DofMap.interleaved(g, x[:, :1], 2)),
        (SolverError, lambda: core.FastDiagSolver(g, [("dirichlet", "dirichlet")], 1.0, 1.0)),
        (SolverError, lambda: core.FastDiagSolver(g, [("dirichlet", "wall")] * 2, 1.0, 1.0)),
        (SolverError, lambda: core.FastDiagSolver(g, [("dirichlet", "dirichlet")] * 2, 0.0, 0.0)),
        (ShapeError, lambda: core.FastDiagSolver(g, [("dirichlet", "dirichlet")] * 2, 1.0, 1.0).solve(np.ones(3))),
        (ShapeError, lambda: core.KronOperator([np.eye(3)]).apply(np.ones((2, 4)))),
        (ShapeError, lambda: core.clip_to_box(g, np.zeros((2, 3)))),
        (OutsideBoxError, lambda: core.clip_to_box(g, X + 10.0, 0.1)),
        (CoreError, lambda: core.Plan(g, "ib4", X, threads=0)),
    ]
    for i, (kind, call) in enumerate(bad):
        try:
            call()
        except BaseException as e:  # noqa: B036 - the point is to see what is raised
            assert isinstance(e, ValueError), f"bad call {i}: {type(e).__name__}: {e}"
            assert type(e) is kind, f"bad call {i}: {type(e).__name__}, not {kind.__name__}: {e}"
        else:
            pytest.fail(f"bad call {i} raised nothing")


def test_the_core_error_classes_are_the_ones_in_afsi_errors():
    """One class per kind, raised by the native extension and re-exported by afsi.errors, so that
    ``except`` and ``isinstance`` work with either name."""
    from afsi import errors

    for name in ("CoreError", "GridError", "DofMapError", "OutsideBoxError", "KernelError", "ShapeError", "SolverError"):
        assert getattr(errors, name) is getattr(native, name), name
        assert issubclass(getattr(errors, name), errors.CoreError) and issubclass(getattr(errors, name), ValueError), name
    assert errors.CoreError.__mro__[1] is ValueError
    with pytest.raises(errors.GridError):
        native.Grid([0.0, 0.0], [1.0, 1.0], [4, 4], 5)
    # Raised from Python (afsi.coupling, afsi.fsi) and caught by the native name, and back.
    with pytest.raises(native.OutsideBoxError):
        raise errors.OutsideBoxError("x")
    with pytest.raises(errors.OutsideBoxError):
        core.Plan(grid_2d(), "ib4", np.array([[2.0, 0.5]]))


def test_outside_box_error_names_the_first_point_and_counts_them():
    g = core.Grid((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    X = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 0.5], [0.5, -3.0], [np.nan, 0.5]])
    for call in (lambda: core.Plan(g, "ib4", X), lambda: core.clip_to_box(g, X), lambda: core.clip_to_box(g, X, 0.1)):
        with pytest.raises(OutsideBoxError) as e:
            call()
        assert (e.value.index, e.value.count) == (1, 3)
        assert str(e.value) == "Lagrangian point 1 at (1.5, 0.5) is outside the box [0, 1] x [0, 1]"
    with pytest.raises(OutsideBoxError, match="point 0 at \\(NaN, 0.5\\) is not finite"):
        core.clip_to_box(g, X[4:])


def test_clip_to_box_takes_near_wall_points_onto_the_wall():
    g = core.Grid((0.0, 0.0), (1.0, 2.0), (4, 4), 2)  # lattice spacings 1/8 and 1/4
    X = np.array([[0.5, -0.02], [1.01, 2.02], [0.3, 0.4]])
    got = core.clip_to_box(g, X, 0.1)
    np.testing.assert_array_equal(got, [[0.5, 0.0], [1.0, 2.0], [0.3, 0.4]])
    assert X[0, 1] == -0.02  # a new array: the input is left as it is
    # 0.1 spacings along axis 0 is 0.0125: 0.013 outside is too far.
    with pytest.raises(OutsideBoxError) as e:
        core.clip_to_box(g, np.array([[0.5, 0.5], [-0.013, 1.0]]), 0.1)
    assert e.value.index == 1 and "(-0.013, 1)" in str(e.value)
    # Tolerance 0 only checks: the walls themselves are inside.
    np.testing.assert_array_equal(core.clip_to_box(g, np.array([[0.0, 2.0]])), [[0.0, 2.0]])
    with pytest.raises(OutsideBoxError):
        core.clip_to_box(g, np.array([[1.0 + 1e-15, 0.0]]))
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ShapeError):
            core.clip_to_box(g, X, bad)


# =============================================================================================
# 6. Determinism across thread counts
# =============================================================================================


def _determinism_problem(dim, seed=12345):
    rng = np.random.default_rng(seed)
    if dim == 2:
        g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(32, 32), order=2)
    else:
        g = core.Grid(lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), cells=(10, 10, 10), order=2)
    spread_out = points_near_and_on_walls(g, 6000, rng)
    cluster = 0.47 + 0.02 * rng.random((5000, dim))  # many points per lattice node, few slabs
    X = np.vstack([spread_out, cluster])
    X = X[rng.permutation(X.shape[0])]
    F = rng.standard_normal((X.shape[0], 3))
    u = rng.standard_normal((g.num_nodes, 3))
    return g, X, F, u


DET_KERNELS = ("linear", "ib3", "ib4", "ib6")


@pytest.mark.parametrize("dim", DIMS)
def test_bitwise_identical_for_any_thread_count(dim):
    g, X, F, u = _determinism_problem(dim)
    for k in DET_KERNELS:
        ref_s = core.spread(g, k, F, X, threads=1)
        ref_i = core.interpolate(g, k, u, X, threads=1)
        ref_s1 = core.spread(g, k, F[:, 0], X, threads=1)
        for t in (2, 3, None):
            s = core.spread(g, k, F, X, threads=t)
            i = core.interpolate(g, k, u, X, threads=t)
            assert s.tobytes() == ref_s.tobytes(), f"{k}: spread differs with threads={t}"
            assert i.tobytes() == ref_i.tobytes(), f"{k}: interpolate differs with threads={t}"
            assert core.spread(g, k, F[:, 0], X, threads=t).tobytes() == ref_s1.tobytes()
            # A plan built on one pool and executed on another.
            p = core.Plan(g, k, X, threads=t)
            assert p.spread(F, threads=1).tobytes() == ref_s.tobytes()
            assert p.interpolate(u, threads=3).tobytes() == ref_i.tobytes()


_SUBPROCESS_SCRIPT = textwrap.dedent(
    """
    import os, sys
    import numpy as np
    from afsi import core
    src, dst = sys.argv[1], sys.argv[2]
    for dim in (2, 3):
        d = np.load(os.path.join(src, f"in{dim}.npz"))
        g = core.Grid(lower=tuple(d["lower"]), upper=tuple(d["upper"]), cells=tuple(int(c) for c in d["cells"]), order=2)
        for k in %r:
            np.save(os.path.join(dst, f"s{dim}_{k}.npy"), core.spread(g, k, d["F"], d["X"]))
            np.save(os.path.join(dst, f"i{dim}_{k}.npy"), core.interpolate(g, k, d["u"], d["X"]))
            p = core.Plan(g, k, d["X"])
            np.save(os.path.join(dst, f"ps{dim}_{k}.npy"), p.spread(d["F"]))
            np.save(os.path.join(dst, f"pi{dim}_{k}.npy"), p.interpolate(d["u"]))
    """  # noqa: UP031 - the script's own f-strings would need every brace doubled with str.format
    % (DET_KERNELS,)
)


def _run_python(code, args, threads, **kw):
    env = dict(os.environ)
    env["RAYON_NUM_THREADS"] = str(threads)
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120, **kw)


def test_bitwise_identical_across_rayon_num_threads(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    ref = {}
    for dim in DIMS:
        g, X, F, u = _determinism_problem(dim)
        np.savez(src / f"in{dim}.npz", lower=g.lower, upper=g.upper, cells=g.cells, X=X, F=F, u=u)
        for k in DET_KERNELS:
            ref[f"s{dim}_{k}"] = core.spread(g, k, F, X, threads=1)
            ref[f"i{dim}_{k}"] = core.interpolate(g, k, u, X, threads=1)
    outs = {}
    for t in (1, 2):
        dst = tmp_path / f"out{t}"
        dst.mkdir()
        r = _run_python(_SUBPROCESS_SCRIPT, [src, dst], t)
        assert r.returncode == 0, r.stderr
        outs[t] = dst
    for dim in DIMS:
        for k in DET_KERNELS:
            for kind in ("s", "i", "ps", "pi"):
                name = f"{kind}{dim}_{k}.npy"
                a, b = np.load(outs[1] / name), np.load(outs[2] / name)
                assert a.tobytes() == b.tobytes(), f"{name} differs between RAYON_NUM_THREADS=1 and 2"
                assert a.tobytes() == ref[f"{kind[-1]}{dim}_{k}"].tobytes(), f"{name} differs from threads=1 in-process"


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads through Linux /proc")
def test_rayon_num_threads_sets_the_pool_size():
    code = textwrap.dedent(
        """
        import os, sys
        import numpy as np
        from afsi import core
        count = lambda: len(os.listdir("/proc/self/task"))
        g = core.Grid((0.0, 0.0), (1.0, 1.0), (8, 8), 2)
        X = np.random.default_rng(0).random((500, 2))
        n0 = count()
        core.spread(g, "ib4", np.ones(500), X)  # global pool
        n1 = count()
        core.spread(g, "ib4", np.ones(500), X, threads=4)  # a 4-thread pool
        n2 = count()
        core.spread(g, "ib4", np.ones(500), X, threads=4)  # reused, no new threads
        n3 = count()
        print(n1 - n0, n2 - n1, n3 - n2)
        """
    )
    for t in (1, 3):
        r = _run_python(code, [], t)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == [str(t), "4", "0"], r.stdout


# =============================================================================================
# 7. Plan
# =============================================================================================


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", KERNELS)
def test_plan_matches_one_shot_functions(k, dim, rng):
    g = small_grid(dim)
    X = np.vstack([points_near_and_on_walls(g, 300, rng), 0.5 * (np.array(g.lower) + np.array(g.upper)) + np.zeros((50, dim))])
    m = X.shape[0]
    p = core.Plan(g, k, X)
    assert p.num_points == m and p.kernel == k and p.grid is g
    order = p.order()
    assert order.dtype == np.int64 and order.shape == (m,)
    assert np.array_equal(np.sort(order), np.arange(m))
    u = rng.standard_normal((g.num_nodes, 2))
    F = rng.standard_normal((m, 2))
    i1, s1 = p.interpolate(u), p.spread(F)
    assert np.array_equal(i1, core.interpolate(g, k, u, X))
    assert np.array_equal(s1, core.spread(g, k, F, X))
    for _ in range(3):
        assert p.interpolate(u).tobytes() == i1.tobytes()
        assert p.spread(F).tobytes() == s1.tobytes()
    # The plan is unaffected by later changes to the caller's point array.
    X2 = X.copy()
    p2 = core.Plan(g, k, X2)
    X2[:] = np.array(g.lower)
    assert np.array_equal(p2.spread(F), s1)
    # Different value counts on the same plan.
    assert np.array_equal(p.interpolate(u[:, 0]), i1[:, 0])
    u5 = rng.standard_normal((g.num_nodes, 5))
    np.testing.assert_allclose(p.interpolate(u5), core.interpolate(g, k, u5, X), rtol=0, atol=0)


@pytest.mark.parametrize("dim", DIMS)
@pytest.mark.parametrize("k", ["linear", "ib3", "ib6"])
def test_plan_set_points(k, dim, rng):
    g = small_grid(dim)
    u = rng.standard_normal((g.num_nodes, 3))
    X1 = points_near_and_on_walls(g, 200, rng)
    p = core.Plan(g, k, X1)
    for m in (350, 17, 0, 1, 200):
        X = points_near_and_on_walls(g, max(m - 2**dim, 0), rng)[:m] if m >= 2**dim else interior_points(g, m, 0.0, rng)
        m = X.shape[0]
        F = rng.standard_normal((m, 3))
        assert p.set_points(X) is None
        fresh = core.Plan(g, k, X)
        assert p.num_points == m
        assert np.array_equal(np.sort(p.order()), np.arange(m))
        assert np.array_equal(p.order(), fresh.order())
        assert p.interpolate(u).tobytes() == fresh.interpolate(u).tobytes()
        assert p.spread(F).tobytes() == fresh.spread(F).tobytes()
        assert p.interpolate(u).tobytes() == core.interpolate(g, k, u, X).tobytes()
        o = np.empty((m, 3))
        assert p.interpolate(u, out=o) is o and np.array_equal(o, fresh.interpolate(u))
    # With an explicit pool.
    X = points_near_and_on_walls(g, 100, rng)
    p.set_points(X, threads=2)
    assert p.spread(np.ones(X.shape[0])).tobytes() == core.spread(g, k, np.ones(X.shape[0]), X).tobytes()


def test_plan_set_points_failure_keeps_the_previous_points(rng):
    g = grid_2d()
    X = points_near_and_on_walls(g, 60, rng)
    p = core.Plan(g, "ib4", X)
    u = rng.standard_normal(g.num_nodes)
    before = p.interpolate(u)
    order = p.order()
    Y = interior_points(g, 80, 0.0, rng)
    Y[33] = [g.upper[0] + 1e-12, 0.0]
    with pytest.raises(ValueError) as e:
        p.set_points(Y)
    assert names_index(str(e.value), 33) and message_names_point(str(e.value), Y[33]), str(e.value)
    Y[33, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        p.set_points(Y)
    for bad in (Y[:, :1], np.ones((3, 3)), Y.ravel()):
        with pytest.raises(ValueError):
            p.set_points(bad)
    assert p.num_points == X.shape[0]
    assert np.array_equal(p.order(), order)
    assert p.interpolate(u).tobytes() == before.tobytes()


def test_many_points_multi_chunk_sort(rng):
    """More than 2**17 points: the sort runs over several chunks. Interpolation at a point does not
    depend on the other points, so the result must equal (bitwise) interpolation at pieces of the
    point set; spreading is linear, so it must equal the sum over the pieces."""
    g = core.Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(32, 32), order=2)
    m = 300_000
    X = np.vstack([points_near_and_on_walls(g, 100_000, rng), interior_points(g, m - 100_004, 0.0, rng)])
    X = X[rng.permutation(X.shape[0])]
    m = X.shape[0]
    u = rng.standard_normal((g.num_nodes, 2))
    F = rng.standard_normal((m, 2))
    p = core.Plan(g, "ib4", X)
    assert np.array_equal(np.sort(p.order()), np.arange(m))
    whole_i = p.interpolate(u)
    whole_s = p.spread(F)
    pieces = np.array_split(np.arange(m), 3)
    parts_i = np.vstack([core.interpolate(g, "ib4", u, X[ix]) for ix in pieces])
    assert whole_i.tobytes() == parts_i.tobytes()
    parts_s = sum(core.spread(g, "ib4", F[ix], X[ix]) for ix in pieces)
    scale = np.abs(F).sum() / vol(g)
    np.testing.assert_allclose(whole_s, parts_s, rtol=0, atol=1e-14 * scale)
    for t in (1, 2, 3):
        q = core.Plan(g, "ib4", X, threads=t)
        assert np.array_equal(q.order(), p.order())
        assert q.spread(F, threads=t).tobytes() == whole_s.tobytes()
        assert q.interpolate(u, threads=t).tobytes() == whole_i.tobytes()
    # set_points between a small and a large point set.
    q = core.Plan(g, "ib4", X[:10])
    q.set_points(X)
    assert q.spread(F).tobytes() == whole_s.tobytes()
    q.set_points(X[:1000])
    assert q.interpolate(u).tobytes() == whole_i[:1000].tobytes()


# =============================================================================================
# 8. DofMap
# =============================================================================================


def _dofmap_grids():
    return [
        core.Grid(lower=(0.0, 0.0), upper=(2.0, 1.0), cells=(3, 2), order=2),
        core.Grid(lower=(-1.0, 0.0, 0.5), upper=(1.0, 1.0, 1.0), cells=(2, 3, 2), order=1),
        core.Grid(lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), cells=(2, 2, 2), order=2),
    ]


def _check_transpose(dm, rng):
    v = rng.standard_normal(dm.num_dofs)
    L = rng.standard_normal((dm.grid.num_nodes, dm.ncomp))
    lhs = float(np.sum(dm.to_lattice(v) * L))
    rhs = float(v @ dm.from_lattice(L))
    assert abs(lhs - rhs) <= 1e-13 * float(np.abs(v) @ np.abs(dm.from_lattice(L)))


@pytest.mark.parametrize("gi", range(3))
@pytest.mark.parametrize("ncomp", [1, 2, 3])
def test_dofmap_layouts(gi, ncomp, rng):
    g = _dofmap_grids()[gi]
    x = g.node_coordinates()
    n = g.num_nodes
    perm = rng.permutation(n)  # the back end's node numbering
    nodes = x[perm]
    # Interleaved: DoF i * ncomp + c at node perm[i], component c.
    inter = core.DofMap.interleaved(g, nodes, ncomp)
    want = (perm[:, None] * ncomp + np.arange(ncomp)[None, :]).ravel()
    assert inter.num_dofs == n * ncomp and inter.ncomp == ncomp and inter.is_complete
    assert inter.slots().dtype == np.int64 and np.array_equal(inter.slots(), want)
    # Blocked: DoF c * n + i.
    block = core.DofMap.blocked(g, nodes, ncomp)
    want_b = (np.arange(ncomp)[:, None] + perm[None, :] * ncomp).ravel()
    assert block.num_dofs == n * ncomp and block.is_complete and np.array_equal(block.slots(), want_b)
    # Shuffled from_dofs with explicit components.
    pairs = np.array([(node, c) for node in range(n) for c in range(ncomp)])
    pairs = pairs[rng.permutation(len(pairs))]
    shuf = core.DofMap.from_dofs(g, x[pairs[:, 0]], pairs[:, 1], ncomp)
    assert shuf.is_complete and np.array_equal(shuf.slots(), pairs[:, 0] * ncomp + pairs[:, 1])
    # Equivalent constructions.
    assert np.array_equal(core.DofMap.from_dofs(g, np.repeat(nodes, ncomp, axis=0), np.tile(np.arange(ncomp), n), ncomp).slots(), want)
    for dm in (inter, block, shuf):
        v = rng.standard_normal(dm.num_dofs)
        L = dm.to_lattice(v)
        assert L.shape == (n, ncomp) and L.dtype == np.float64
        assert np.array_equal(dm.from_lattice(L), v)
        Lr = rng.standard_normal((n, ncomp))
        assert np.array_equal(dm.to_lattice(dm.from_lattice(Lr)), Lr)
        _check_transpose(dm, rng)
    # Explicit meaning of the lattice array: row = lattice node (C order), column = component.
    v = np.arange(n * ncomp, dtype=float)
    L = inter.to_lattice(v)
    for i in range(n):
        for c in range(ncomp):
            assert L[perm[i], c] == v[i * ncomp + c]
    Lb = block.to_lattice(v)
    for i in range(n):
        for c in range(ncomp):
            assert Lb[perm[i], c] == v[c * n + i]


def test_dofmap_partial(rng):
    g = _dofmap_grids()[0]
    x = g.node_coordinates()
    n, ncomp = g.num_nodes, 2
    pairs = np.array([(node, c) for node in range(n) for c in range(ncomp)])
    pairs = pairs[rng.permutation(len(pairs))][: len(pairs) // 2]
    dm = core.DofMap.from_dofs(g, x[pairs[:, 0]], pairs[:, 1], ncomp)
    assert not dm.is_complete and dm.num_dofs == len(pairs)
    v = rng.uniform(1.0, 2.0, dm.num_dofs)
    L = dm.to_lattice(v)
    covered = np.zeros((n, ncomp), dtype=bool)
    covered[pairs[:, 0], pairs[:, 1]] = True
    assert np.all(L[~covered] == 0.0) and np.all(L[covered] != 0.0)
    assert np.array_equal(dm.from_lattice(L), v)
    Lr = rng.standard_normal((n, ncomp))
    assert np.array_equal(dm.from_lattice(Lr), Lr[pairs[:, 0], pairs[:, 1]])
    _check_transpose(dm, rng)
    # Complete map for comparison; an empty map is not complete either.
    assert core.DofMap.interleaved(g, x, ncomp).is_complete
    assert not core.DofMap.from_dofs(g, np.zeros((0, 2)), np.zeros(0, dtype=int), 1).is_complete


def test_dofmap_errors(rng):
    g = _dofmap_grids()[0]
    x = g.node_coordinates()
    n = g.num_nodes
    # Duplicate DoF (same node, same component): the message names both DoFs.
    coords = np.vstack([x[:6], x[4:5]])  # DoF 6 duplicates DoF 4
    comps = np.array([0, 0, 0, 0, 1, 0, 1])
    with pytest.raises(ValueError) as e:
        core.DofMap.from_dofs(g, coords, comps, 2)
    msg = str(e.value)
    assert names_index(msg, 4) and names_index(msg, 6), msg
    # The same node with another component is fine.
    comps_ok = np.array([0, 0, 0, 0, 1, 0, 0])
    assert core.DofMap.from_dofs(g, coords, comps_ok, 2).num_dofs == 7
    # Duplicates through the layout helpers: the same node listed twice.
    with pytest.raises(ValueError):
        core.DofMap.interleaved(g, np.vstack([x, x[:1]]), 2)
    with pytest.raises(ValueError):
        core.DofMap.blocked(g, np.vstack([x, x[3:4]]), 1)
    # Component out of range.
    with pytest.raises(ValueError) as e:
        core.DofMap.from_dofs(g, x[:5], [0, 1, 2, 3, 1], 3)
    assert names_index(str(e.value), 3), str(e.value)
    # Off-lattice coordinate names the DoF.
    bad = x[:8].copy()
    bad[5, 0] += 0.25 * g.spacing[0]
    with pytest.raises(ValueError) as e:
        core.DofMap.from_dofs(g, bad, np.zeros(8, dtype=int), 1)
    assert names_index(str(e.value), 5) and message_names_point(str(e.value), bad[5]), str(e.value)
    with pytest.raises(ValueError) as e:
        core.DofMap.interleaved(g, bad, 1)
    assert names_index(str(e.value), 5), str(e.value)
    # Outside the box.
    bad = x[:8].copy()
    bad[2, 1] = 5.0
    with pytest.raises(ValueError, match="outside"):
        core.DofMap.from_dofs(g, bad, np.zeros(8, dtype=int), 1)
    # Shape errors.
    dm = core.DofMap.interleaved(g, x, 2)
    for v in (np.ones(2 * n - 1), np.ones(2 * n + 1), np.ones((2 * n, 1)), np.ones((n, 2))):
        with pytest.raises(ValueError):
            dm.to_lattice(v)
    for L in (np.ones((n, 1)), np.ones((n, 3)), np.ones((n - 1, 2)), np.ones(2 * n)):
        with pytest.raises(ValueError):
            dm.from_lattice(L)
    with pytest.raises(ValueError):
        core.DofMap.from_dofs(g, x[:4], [0, 0, 0], 1)
    with pytest.raises(ValueError):
        core.DofMap.from_dofs(g, x[:4, :1], [0, 0, 0, 0], 1)


# =============================================================================================
# 9. Stubs and packaging
# =============================================================================================

PYI = ROOT / "python" / "afsi" / "_core.pyi"


def _stub_tree():
    return ast.parse(PYI.read_text())


def _public(name):
    return not name.startswith("_")


def test_every_stub_name_exists():
    tree = _stub_tree()
    seen = set()
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            seen.add(node.name)
            assert hasattr(native, node.name), f"afsi._core has no class {node.name}"
            cls = getattr(native, node.name)
            assert isinstance(cls, type)
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and (_public(item.name) or item.name == "__init__"):
                    assert hasattr(cls, item.name), f"afsi._core.{node.name} has no {item.name}"
        elif isinstance(node, ast.FunctionDef) and _public(node.name):
            seen.add(node.name)
            assert callable(getattr(native, node.name, None)), f"afsi._core has no function {node.name}"
        elif isinstance(node, ast.AnnAssign) and _public(node.target.id):
            seen.add(node.target.id)
            assert hasattr(native, node.target.id), f"afsi._core has no {node.target.id}"
    assert {"Grid", "Plan", "DofMap", "delta", "kernel_width", "interpolate", "spread", "KERNELS", "DEFAULT_LOCATE_TOL"} <= seen
    # And conversely: every public name of the extension is in the stub.
    missing = {n for n in dir(native) if _public(n) and not (n.startswith("__") or n in seen)}
    assert not missing, f"not in _core.pyi: {missing}"


def test_stub_signatures_match_the_extension():
    """Parameter names and which ones have defaults, for every stubbed function and method."""

    def stub_params(fn):
        a = fn.args
        names = [p.arg for p in a.posonlyargs + a.args]
        ndef = len(a.defaults)
        return [(nm, i >= len(names) - ndef) for i, nm in enumerate(names)]

    def native_params(obj):
        sig = inspect.signature(obj)
        return [(p.name, p.default is not inspect.Parameter.empty) for p in sig.parameters.values()]

    checked = 0
    for node in _stub_tree().body:
        if isinstance(node, ast.FunctionDef) and _public(node.name):
            assert native_params(getattr(native, node.name)) == stub_params(node), node.name
            checked += 1
        elif isinstance(node, ast.ClassDef):
            cls = getattr(native, node.name)
            for item in node.body:
                if not isinstance(item, ast.FunctionDef):
                    continue
                decos = {d.id for d in item.decorator_list if isinstance(d, ast.Name)}
                if "property" in decos or not (_public(item.name) or item.name == "__init__"):
                    continue
                want = stub_params(item)
                if item.name == "__init__":
                    got = native_params(cls)
                    want = want[1:]
                elif "staticmethod" in decos:
                    got = native_params(getattr(cls, item.name))
                else:
                    got = native_params(getattr(cls, item.name))
                    assert got[0][0] == "self" and want[0][0] == "self"
                assert got == want, f"{node.name}.{item.name}: extension {got}, stub {want}"
                checked += 1
    assert checked >= 12


def test_stub_properties_are_properties():
    g = grid_2d()
    objs = {
        "Grid": g._native,
        "Plan": core.Plan(g, "ib4", np.full((2, 2), 0.5))._native,
        "DofMap": core.DofMap.interleaved(g, g.node_coordinates(), 2)._native,
        "FastDiag": core.FastDiagSolver(g, [("dirichlet", "dirichlet")] * 2, 1.0, 1.0)._native,
        "SlabFastDiag": core.SlabFastDiagSolver(g, [("dirichlet", "dirichlet")] * 2, 1.0, 1.0, (0, 3), (0, 1))._native,
        "Kron": core.KronOperator([np.eye(3), np.eye(2)])._native,
        "SolidAssembly": core.SolidAssembly([[0, 1, 2]], np.zeros((1, 1, 3, 2)), np.ones((1, 1)), 3)._native,
        "SymmetricFactor": core.SymmetricFactor([0, 1], [0], 1)._native,
    }
    for node in _stub_tree().body:
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and any(isinstance(d, ast.Name) and d.id == "property" for d in item.decorator_list):
                    assert not callable(getattr(objs[node.name], item.name)), f"{node.name}.{item.name} should be a property"


def test_module_constants():
    assert isinstance(native.KERNELS, list) and tuple(native.KERNELS) == KERNELS
    assert core.DEFAULT_LOCATE_TOL == native.DEFAULT_LOCATE_TOL == 1e-6
    assert set(core.__all__) <= set(dir(core))
    assert afsi.core is core


def test_packaging():
    assert (ROOT / "python" / "afsi" / "py.typed").is_file()
    assert (pathlib.Path(afsi.__file__).parent / "py.typed").is_file()
    assert "abi3" in pathlib.Path(native.__file__).name, native.__file__


def test_max_abs_is_numpys_and_says_nan():
    x = np.random.default_rng(3).standard_normal((3, 50_001))
    x[1, 4321] = -7.25
    assert core.max_abs(x) == np.abs(x).max() == 7.25
    assert core.max_abs(np.zeros(0)) == 0.0
    assert core.max_abs(x[:, ::2]) == np.abs(x[:, ::2]).max()  # a strided view is copied
    x[2, 9] = np.nan
    assert np.isnan(core.max_abs(x))
    x[2, 9] = np.inf
    assert core.max_abs(x) == np.inf


def test_transpose_is_numpys_and_scales():
    x = np.random.default_rng(4).standard_normal((3, 70_001))
    np.testing.assert_array_equal(core.transpose(x), x.T)
    np.testing.assert_array_equal(core.transpose(x.T, 0.25), 0.25 * x)
    out = np.empty((70_001, 3))
    assert core.transpose(x, out=out) is out and np.array_equal(out, x.T)
    with pytest.raises(ShapeError):
        core.transpose(np.zeros(4))
