"""Structured solid meshes: axis-aligned rectangles and boxes, the beam of Land et al. (2015)
problem 1, and a disc."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import skfem

from .mesh import _MESH_CLASSES, FloatArray, IntArray, SolidMesh, _parse_element

__all__ = ["LAND_BEAM_PROBE", "box", "disc", "land_beam", "rectangle"]

LAND_BEAM_PROBE: tuple[float, float, float] = (10.0, 0.5, 1.0)
"""The point of Land et al. (2015) problem 1 whose deformed z is reported (4.17 mm)."""


def _check_box(lower, upper, cells, dim: int, what: str) -> tuple[FloatArray, FloatArray, list[int]]:
    lo = np.asarray(lower, dtype=np.float64).ravel()
    hi = np.asarray(upper, dtype=np.float64).ravel()
    cs = np.asarray(cells).ravel()
    if lo.shape != (dim,) or hi.shape != (dim,) or cs.shape != (dim,):
        raise ValueError(f"{what} needs lower, upper and cells of length {dim}, got {lo.size}, {hi.size}, {cs.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"degenerate input: {what} needs finite lower < upper on every axis, got {lo} and {hi}")
    if not (np.issubdtype(cs.dtype, np.integer) or np.all(np.mod(cs, 1) == 0)) or np.any(cs < 1):
        raise ValueError(f"{what} needs a positive whole number of cells per axis, got {cs.tolist()}")
    return lo, hi, [int(c) for c in cs]


def _face_boundaries(mesh: skfem.Mesh, lo: FloatArray, hi: FloatArray) -> dict[str, IntArray]:
    """The boundary facets on each face of the box [lo, hi], named "x-", "x+", ..."""
    mid = mesh.p[:, mesh.facets].mean(axis=1)
    bf = mesh.boundary_facets()
    tol = 1e-9 * float(np.max(hi - lo))
    out = {}
    for axis in range(len(lo)):
        letter = "xyz"[axis]
        out[letter + "-"] = bf[np.abs(mid[axis, bf] - lo[axis]) <= tol]
        out[letter + "+"] = bf[np.abs(mid[axis, bf] - hi[axis]) <= tol]
    return out


def _structured(lower, upper, cells, element: str, dim: int, what: str) -> tuple[skfem.Mesh, str, int, FloatArray, FloatArray]:
    lo, hi, cs = _check_box(lower, upper, cells, dim, what)
    family, order = _parse_element(element)
    kind = {("P", 2): "tri", ("P", 3): "tet", ("Q", 2): "quad", ("Q", 3): "hex"}[(family, dim)]
    axes = [np.linspace(a, b, n + 1) for a, b, n in zip(lo, hi, cs)]
    mesh = _MESH_CLASSES[kind].init_tensor(*axes)
    return mesh, kind, order, lo, hi


def rectangle(lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], element: str = "P2") -> SolidMesh:
    """The structured mesh of a rectangle with ``cells = (nx, ny)``: 2 nx ny triangles (each
    square cut along the same diagonal) for P1/P2, nx ny quadrilaterals for Q1/Q2.
    Boundaries ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``."""
    mesh, kind, order, lo, hi = _structured(lower, upper, cells, element, 2, "rectangle")
    return SolidMesh(mesh, order, _face_boundaries(mesh, lo, hi))


def box(lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], element: str = "P2") -> SolidMesh:
    """The structured mesh of a box with ``cells = (nx, ny, nz)``: 6 nx ny nz tetrahedra (Kuhn split
    of each cube, conforming) for P1/P2, nx ny nz hexahedra for Q1/Q2.
    Boundaries ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z-"``, ``"z+"``."""
    mesh, kind, order, lo, hi = _structured(lower, upper, cells, element, 3, "box")
    return SolidMesh(mesh, order, _face_boundaries(mesh, lo, hi))


def land_beam(cells: Sequence[int] = (10, 2, 2), element: str = "P2") -> SolidMesh:
    """Land et al. (2015) problem 1: the beam [0, 10] x [0, 1] x [0, 1] (mm), structured.

    Boundaries: ``"x-"`` (the clamped face x = 0), ``"z-"`` (the pressure face z = 0) and the
    other four faces ``"x+"``, ``"y-"``, ``"y+"``, ``"z+"``. The default ``(10, 2, 2)`` cells
    (240 tetrahedra, 525 P2 nodes) make :data:`LAND_BEAM_PROBE` (10, 0.5, 1) a mesh vertex for
    every element; with an odd cell count across y it is a P2/Q2 edge node but no P1/Q1 node.
    """
    return box((0.0, 0.0, 0.0), (10.0, 1.0, 1.0), cells, element)


def disc(center: Sequence[float] = (0.0, 0.0), radius: float = 1.0, refinements: int = 4, element: str = "P2") -> SolidMesh:
    """A disc of triangles (scikit-fem's ``MeshTri.init_circle``: 4**refinements * 4 triangles,
    boundary vertices on the circle), boundary ``"boundary"``."""
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"disc: radius must be a positive number, got {radius!r}")
    if int(refinements) != refinements or not 0 <= refinements <= 7:
        raise ValueError(f"disc: refinements must be an integer from 0 to 7, got {refinements!r}")
    c = np.asarray(center, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"disc: center must be 2 finite numbers (a disc is 2D), got {center!r}")
    c = c.reshape(2, 1)
    m = skfem.MeshTri.init_circle(int(refinements))
    m = skfem.MeshTri(c + radius * m.p, m.t)
    return SolidMesh(m, element, {"boundary": m.boundary_facets()})
