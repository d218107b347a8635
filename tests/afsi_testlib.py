"""Shared helpers of the Python test suite: independent kernel formulas, brute-force references,
point generators, error-message parsing, a resumed run beside the whole one and a shared scene.
Nothing here calls the library's spreading or interpolation; the brute-force references use only
``core.delta`` and ``Grid.node_coordinates``."""

from __future__ import annotations

import math
import re

import numpy as np

import afsi
from afsi import core

KERNELS = ("linear", "ib3", "ib4", "ib6", "bspline3", "bspline4")
WIDTH = {"linear": 2, "ib3": 3, "ib4": 4, "ib6": 6, "bspline3": 3, "bspline4": 4}

# IB_6's parameter (Bao, Kaiser & Peskin 2016): K = 59/60 (1 - sqrt(1 - 3220/3481)) = 59/60 - sqrt(29)/20.
IB6_K = 59.0 / 60.0 - math.sqrt(29.0) / 20.0


# ---------------------------------------------------------------------------------------------
# Closed-form 1D kernels, written from the published formulas (independent of the library).
# ---------------------------------------------------------------------------------------------


def _piecewise(r, inner_edge, outer_edge, inner, outer):
    """phi(|r|) = inner(a) for a <= inner_edge, outer(a) for inner_edge < a < outer_edge, else 0."""
    a = np.abs(np.asarray(r, dtype=np.float64))
    out = np.zeros_like(a)
    m1 = a <= inner_edge
    m2 = (a > inner_edge) & (a < outer_edge)
    out[m1] = inner(a[m1])
    out[m2] = outer(a[m2])
    return out


def phi_linear(r):
    a = np.abs(np.asarray(r, dtype=np.float64))
    return np.where(a < 1.0, 1.0 - a, 0.0)


def phi_ib3(r):
    """Roma, Peskin & Berger (1999)."""
    return _piecewise(
        r,
        0.5,
        1.5,
        lambda a: (1.0 + np.sqrt(1.0 - 3.0 * a * a)) / 3.0,
        lambda a: (5.0 - 3.0 * a - np.sqrt(1.0 - 3.0 * (1.0 - a) ** 2)) / 6.0,
    )


def phi_ib4(r):
    """Peskin (2002), eq. 6.27."""
    return _piecewise(
        r,
        1.0,
        2.0,
        lambda a: (3.0 - 2.0 * a + np.sqrt(1.0 + 4.0 * a - 4.0 * a * a)) / 8.0,
        lambda a: (5.0 - 2.0 * a - np.sqrt(-7.0 + 12.0 * a - 4.0 * a * a)) / 8.0,
    )


def phi_bspline3(r):
    return _piecewise(r, 0.5, 1.5, lambda a: 0.75 - a * a, lambda a: 0.5 * (1.5 - a) ** 2)


def phi_bspline4(r):
    return _piecewise(r, 1.0, 2.0, lambda a: 2.0 / 3.0 - a * a + 0.5 * a**3, lambda a: (2.0 - a) ** 3 / 6.0)


CLOSED_FORM = {
    "linear": phi_linear,
    "ib3": phi_ib3,
    "ib4": phi_ib4,
    "bspline3": phi_bspline3,
    "bspline4": phi_bspline4,
}


# ---------------------------------------------------------------------------------------------
# Grids and points
# ---------------------------------------------------------------------------------------------


def grid_2d(order=2):
    """A small 2D grid on an off-origin, anisotropic box."""
    return core.Grid(lower=(0.1, -0.5), upper=(1.3, 0.7), cells=(10, 12), order=order)


def grid_3d(order=2):
    """A small 3D grid on an off-origin, anisotropic box."""
    return core.Grid(lower=(-0.25, 0.0, 1.0), upper=(0.75, 1.5, 1.8), cells=(7, 8, 7), order=order)


def clip_to_box(g, X):
    """Clip (rounding may leave lower + t (upper - lower) one ulp outside the closed box)."""
    return np.minimum(np.maximum(X, np.asarray(g.lower)), np.asarray(g.upper))


def interior_points(g, m, margin, rng):
    """m points at least ``margin`` lattice spacings from every wall."""
    lo = np.asarray(g.lower) + margin * np.asarray(g.spacing)
    hi = np.asarray(g.upper) - margin * np.asarray(g.spacing)
    assert np.all(hi > lo), "grid too small for the margin"
    return clip_to_box(g, lo + (hi - lo) * rng.random((m, g.dim)))


def points_near_and_on_walls(g, m, rng):
    """m points anywhere in the closed box, biased towards the walls: a third uniform, a third
    within 3.5 lattice spacings of a wall, a third with coordinates exactly on walls; plus all
    corners of the box."""
    lo, hi, h = np.asarray(g.lower), np.asarray(g.upper), np.asarray(g.spacing)
    d = g.dim
    X = lo + (hi - lo) * rng.random((m, d))
    k = m // 3
    # Near walls: choose an axis and a side per point, put it within 3.5 spacings of that wall.
    for i in range(k, 2 * k):
        a = rng.integers(d)
        off = 3.5 * h[a] * rng.random()
        X[i, a] = lo[a] + off if rng.random() < 0.5 else hi[a] - off
    # Exactly on walls (one or more coordinates).
    for i in range(2 * k, m):
        for a in range(d):
            if rng.random() < 0.6:
                X[i, a] = lo[a] if rng.random() < 0.5 else hi[a]
    corners = np.array(np.meshgrid(*[[lo[a], hi[a]] for a in range(d)], indexing="ij")).reshape(d, -1).T
    return clip_to_box(g, np.vstack([X, corners]))


# ---------------------------------------------------------------------------------------------
# Brute-force references (O(m * num_nodes)), built from core.delta only
# ---------------------------------------------------------------------------------------------


def brute_weights(g, kernel, X):
    """(m, num_nodes) matrix W[A, i] = prod_a phi((x_i - X_A)_a / h_a): every lattice node, no
    stencil logic, so nodes outside the lattice simply do not exist (truncation)."""
    x = g.node_coordinates()
    X = np.asarray(X, dtype=np.float64)
    W = np.ones((X.shape[0], x.shape[0]))
    for a in range(g.dim):
        W *= np.asarray(core.delta(kernel, (x[None, :, a] - X[:, None, a]) / g.spacing[a]))
    return W


def brute_interpolate(g, kernel, u, X):
    return brute_weights(g, kernel, X) @ u


def brute_spread(g, kernel, F, X):
    return brute_weights(g, kernel, X).T @ F / float(np.prod(g.spacing))


def truncated_mass(g, kernel, p):
    """prod_a sum_{j = 0}^{shape_a - 1} phi(s_a - j): the interpolated constant 1 at point p."""
    total = 1.0
    for a in range(g.dim):
        s = (p[a] - g.lower[a]) / g.spacing[a]
        total *= float(np.sum(core.delta(kernel, s - np.arange(g.shape[a], dtype=np.float64))))
    return total


def adjoint_gap(g, kernel, F, u, X, threads=None):
    """(|<spread F, u> |h| - <F, interp u>|, magnitude scale of the terms)."""
    s = core.spread(g, kernel, F, X, threads=threads)
    i = core.interpolate(g, kernel, u, X, threads=threads)
    lhs = float(np.sum(s * u)) * float(np.prod(g.spacing))
    rhs = float(np.sum(F * i))
    scale = float(np.sum(np.abs(F) * core.interpolate(g, kernel, np.abs(u), X)))
    return abs(lhs - rhs), scale


# ---------------------------------------------------------------------------------------------
# Error messages
# ---------------------------------------------------------------------------------------------

_NUM = r"[-+]?(?:nan|NaN|inf|Inf|infinity|[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)"


def coords_in_message(msg):
    """Every parenthesized tuple of numbers in the message, as tuples of floats."""
    found = []
    for grp in re.findall(r"\(([^()]*)\)", msg):
        parts = [p.strip() for p in grp.split(",")]
        if parts and all(re.fullmatch(_NUM, p) for p in parts):
            found.append(tuple(float(p) for p in parts))
    return found


def message_names_point(msg, coords):
    """Whether the message contains the point's coordinates exactly (any float formatting)."""
    want = np.asarray(coords, dtype=np.float64)
    for t in coords_in_message(msg):
        got = np.asarray(t)
        if got.shape == want.shape and np.array_equal(got, want, equal_nan=True):
            return True
    return False


def names_index(msg, i, before="("):
    """Whether the integer i appears as a whole number in the message before the first ``before``
    (i.e. in the part that names entities, not inside the coordinates)."""
    head = msg.split(before, 1)[0]
    return re.search(rf"(?<![\d.]){i}(?![\d.])", head) is not None


def whole_and_resumed(tmp_path, text: str, end: str, half: str):
    """A scene's run to its ``end`` (the text's ``end = END``) and the same run resumed from a
    checkpoint written at ``half``: the two finished :class:`afsi.Simulation` objects."""

    def scene(t: str) -> str:
        p = tmp_path / "scene.toml"
        p.write_text(t)
        return str(p)

    whole = afsi.Simulation.from_scene(scene(text))
    whole.run()
    first = afsi.Simulation.from_scene(scene(text.replace(f"end = {end}", f"end = {half}")))
    first.run()
    path = str(tmp_path / "c.npz")
    first.save(path)
    resumed = afsi.Simulation.from_scene(scene(text))
    resumed.restore(dict(np.load(path)))
    resumed.run()
    return whole, resumed


_CUBE_IN_CHANNEL = """
effects = ["fluid", "viscosity", "convection", "solid", "held"]
[fluid]
lower = [0.0, 0.0, 0.0]
upper = [2.0, 1.0, 1.0]
cells = [8, 4, 4]
density = 1.0
viscosity = 0.1
boundary = {"x-" = {velocity = ["4 * y * (1 - y)", "0", "0"]}, "x+" = "traction", "y-" = "noslip", "y+" = "noslip", "z-" = "noslip", "z+" = "noslip"}
[solid]
mesh = {kind = "box", lower = [0.4, 0.35, 0.35], upper = [0.7, 0.65, 0.65], cells = [2, 2, 2], element = "P1"}
"""


def cube_in_channel(description: str, rest: str) -> str:
    """A scene's text: a 0.3 cube (P1 tetrahedra) in a 2 x 1 x 1 channel of 8 x 4 x 4 cells with a
    parabolic inflow, followed by ``rest`` (the solid's hold and forces, the coupling, the time)."""
    return f'\ndescription = "{description}"' + _CUBE_IN_CHANNEL + rest.strip() + "\n"
