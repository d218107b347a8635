"""Property tests (hypothesis) of spreading and interpolation on random grids, kernels and points.

Grids: random box corners, 2..12 cells per axis, order 1 or 2, in 2D and 3D. Points: random in the
closed box, with coordinates exactly on the walls (and corners) drawn often.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from afsi_testlib import (
    KERNELS,
    WIDTH,
    adjoint_gap,
    brute_interpolate,
    brute_spread,
    clip_to_box,
    message_names_point,
    names_index,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from afsi import core

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def grids(draw, dim=None, order=None, min_intervals=0, max_cells=12):
    """A random grid; every axis has at least ``min_intervals`` lattice intervals."""
    dim = draw(st.sampled_from([2, 3])) if dim is None else dim
    order = draw(st.sampled_from([1, 2])) if order is None else order
    lower = [draw(st.floats(-5.0, 5.0, **finite)) for _ in range(dim)]
    length = [draw(st.floats(0.05, 10.0, **finite)) for _ in range(dim)]
    upper = [lo + ln for lo, ln in zip(lower, length, strict=True)]
    cmin = max(2, math.ceil(min_intervals / order))
    cells = [draw(st.integers(cmin, max(cmin, max_cells))) for _ in range(dim)]
    return core.Grid(lower=lower, upper=upper, cells=cells, order=order)


@st.composite
def box_points(draw, g, max_m=30):
    """Points in the closed box: uniform fractions, with each coordinate on a wall 40% of the time."""
    d = g.dim
    m = draw(st.integers(1, max_m))
    t = draw(arrays(np.float64, (m, d), elements=st.floats(0.0, 1.0, **finite)))
    wall = draw(arrays(np.int8, (m, d), elements=st.sampled_from([0, 0, 0, 1, 2])))
    lo, hi = np.array(g.lower), np.array(g.upper)
    X = lo + t * (hi - lo)
    X = np.where(wall == 1, lo, np.where(wall == 2, hi, X))
    return clip_to_box(g, X)


@st.composite
def interior_points(draw, g, margin, max_m=30):
    """Points at least ``margin`` lattice spacings from every wall (the margin itself included)."""
    d = g.dim
    m = draw(st.integers(1, max_m))
    t = draw(arrays(np.float64, (m, d), elements=st.floats(0.0, 1.0, **finite)))
    lo = np.array(g.lower) + margin * np.array(g.spacing)
    hi = np.array(g.upper) - margin * np.array(g.spacing)
    # With exactly 2 * margin intervals lo and hi coincide up to round-off.
    assert np.all(hi >= lo - 1e-12 * (np.abs(lo) + np.array(g.spacing)))
    hi = np.maximum(hi, lo)
    return np.minimum(np.maximum(lo + t * (hi - lo), lo), hi)


def values(seed, rows, nc):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (rows, nc))


seeds = st.integers(0, 2**32 - 1)


@SETTINGS
@given(data=st.data(), kernel=st.sampled_from(KERNELS), nc=st.sampled_from([1, 2, 3, 5]), seed=seeds)
def test_adjointness(data, kernel, nc, seed):
    g = data.draw(grids())
    X = data.draw(box_points(g))
    F = values(seed, X.shape[0], nc)
    u = values(seed + 1, g.num_nodes, nc)
    gap, scale = adjoint_gap(g, kernel, F, u, X)
    assert gap <= 1e-12 * scale, f"gap {gap:.3e}, scale {scale:.3e}"


@SETTINGS
@given(data=st.data(), kernel=st.sampled_from(KERNELS), seed=seeds)
def test_interior_partition_of_unity_and_linear_fields(data, kernel, seed):
    w = WIDTH[kernel]
    g = data.draw(grids(min_intervals=w))
    X = data.draw(interior_points(g, w / 2))
    one = core.interpolate(g, kernel, np.ones(g.num_nodes), X)
    assert np.abs(one - 1.0).max() <= 1e-13
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-2, 2), rng.uniform(-2, 2, g.dim)
    x = g.node_coordinates()
    got = core.interpolate(g, kernel, a + x @ b, X)
    scale = abs(a) + np.abs(b) @ np.maximum(np.abs(g.lower), np.abs(g.upper))
    assert np.abs(got - (a + X @ b)).max() <= 1e-12 * scale
    # And the spread total is conserved for interior points.
    F = values(seed, X.shape[0], 1)
    total = core.spread(g, kernel, F, X).sum() * g.lattice_cell_volume
    assert abs(total - F.sum()) <= 1e-12 * np.abs(F).sum()


@SETTINGS
@given(data=st.data(), kernel=st.sampled_from(KERNELS), seed=seeds)
def test_matches_brute_force_on_small_grids(data, kernel, seed):
    dim = data.draw(st.sampled_from([2, 3]))
    g = data.draw(grids(dim=dim, max_cells=12 if dim == 2 else 6))
    X = data.draw(box_points(g, max_m=20))
    F = values(seed, X.shape[0], 2)
    u = values(seed + 1, g.num_nodes, 2)
    vol = g.lattice_cell_volume
    np.testing.assert_allclose(core.interpolate(g, kernel, u, X), brute_interpolate(g, kernel, u, X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(core.spread(g, kernel, F, X), brute_spread(g, kernel, F, X), rtol=0, atol=1e-12 / vol)


@SETTINGS
@given(
    data=st.data(),
    kernel=st.sampled_from(KERNELS),
    side=st.sampled_from(["lower", "upper"]),
    how=st.sampled_from(["ulp", "offset", "nan", "inf"]),
    offset=st.floats(1e-12, 10.0, **finite),
    call=st.sampled_from(["spread", "interpolate", "plan", "set_points"]),
)
def test_points_outside_the_box_raise_naming_the_point(data, kernel, side, how, offset, call):
    g = data.draw(grids())
    X = data.draw(box_points(g, max_m=25))
    m = X.shape[0]
    i = data.draw(st.integers(0, m - 1))
    a = data.draw(st.integers(0, g.dim - 1))
    lo, hi = g.lower[a], g.upper[a]
    if how == "ulp":
        bad = np.nextafter(hi, np.inf) if side == "upper" else np.nextafter(lo, -np.inf)
    elif how == "offset":
        bad = max(np.nextafter(hi, np.inf), hi + offset) if side == "upper" else min(np.nextafter(lo, -np.inf), lo - offset)
    elif how == "nan":
        bad = np.nan
    else:
        bad = np.inf if side == "upper" else -np.inf
    X = X.copy()
    X[i, a] = bad
    with pytest.raises(ValueError) as e:
        if call == "spread":
            core.spread(g, kernel, np.ones(m), X)
        elif call == "interpolate":
            core.interpolate(g, kernel, np.ones(g.num_nodes), X)
        elif call == "plan":
            core.Plan(g, kernel, X)
        else:
            core.Plan(g, kernel, X[:0]).set_points(X)
    msg = str(e.value)
    assert names_index(msg, i), msg
    assert message_names_point(msg, X[i]), msg
    assert ("not finite" if how in ("nan", "inf") else "outside") in msg, msg


@SETTINGS
@given(data=st.data(), kernel=st.sampled_from(KERNELS), seed=seeds, threads=st.sampled_from([2, 3]))
def test_thread_count_does_not_change_the_bits(data, kernel, seed, threads):
    g = data.draw(grids())
    X = data.draw(box_points(g, max_m=200))
    F = values(seed, X.shape[0], 2)
    u = values(seed + 1, g.num_nodes, 2)
    assert core.spread(g, kernel, F, X, threads=1).tobytes() == core.spread(g, kernel, F, X, threads=threads).tobytes()
    assert core.interpolate(g, kernel, u, X, threads=1).tobytes() == core.interpolate(g, kernel, u, X, threads=threads).tobytes()


@SETTINGS
@given(data=st.data(), kernel=st.sampled_from(KERNELS), seed=seeds)
def test_set_points_equals_a_fresh_plan(data, kernel, seed):
    g = data.draw(grids())
    X = data.draw(box_points(g))
    Y = data.draw(box_points(g))
    p = core.Plan(g, kernel, X)
    p.set_points(Y)
    q = core.Plan(g, kernel, Y)
    F = values(seed, Y.shape[0], 1)
    u = values(seed + 1, g.num_nodes, 1)
    assert p.num_points == Y.shape[0]
    assert np.array_equal(p.order(), q.order())
    assert p.spread(F).tobytes() == q.spread(F).tobytes()
    assert p.interpolate(u).tobytes() == q.interpolate(u).tobytes()
