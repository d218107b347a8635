"""The two leaflets of the 2D idealized heart valve (units cm) as one :class:`SolidMesh`."""

from __future__ import annotations

import math

import numpy as np

from .mesh import SolidMesh, _parse_element
from .structured import _structured

__all__ = ["VALVE_TIP_PROBE", "valve_leaflets", "valve_tip_probe"]

VALVE_TIP_PROBE: tuple[float, float] = (2.0 - 0.0106, 0.91)
"""The tip of the top leaflet of the 2D valve (mid-thickness, lower edge), in cm."""


def valve_tip_probe(thickness: float = 0.0212, length: float = 0.7, x_right: float = 2.0, channel_height: float = 1.61) -> tuple[float, float]:
    """The probe point of the top-leaflet tip: (x_right - thickness / 2, channel_height - length)."""
    return (x_right - 0.5 * thickness, channel_height - length)


def valve_leaflets(
    thickness: float = 0.0212,
    length: float = 0.7,
    x_right: float = 2.0,
    channel_height: float = 1.61,
    cells_through: int = 2,
    cells_along: int = 40,
    element: str = "P2",
) -> SolidMesh:
    """The two leaflets of the 2D idealized heart valve (units cm) as one mesh.

    Lower leaflet [x_right - thickness, x_right] x [0, length], upper leaflet the same x range
    times [channel_height - length, channel_height]; each a structured ``cells_through`` x
    ``cells_along`` grid (triangles for P1/P2, quads for Q1/Q2). The defaults (2 x 40 cells, P2)
    give about two elements across the thickness as in the AFSI paper and cells 0.0106 x 0.0175,
    P2 node spacing 0.0053 x 0.00875, finer than half the Q2 velocity lattice spacing of the
    paper's 256 x 64 fluid mesh (0.0156 x 0.0126).

    Subdomains ``"lower"``, ``"upper"`` (and ``"all"``). Boundaries ``"lower_tether"`` (the wall
    edge y = 0 of the lower leaflet), ``"upper_tether"`` (y = channel_height), ``"lower_tip"``
    (y = length), ``"upper_tip"`` (y = channel_height - length), and the long sides
    ``"lower_x-"``, ``"lower_x+"``, ``"upper_x-"``, ``"upper_x+"`` (upstream / downstream faces).
    With an even ``cells_through`` the probe point :func:`valve_tip_probe` is a mesh vertex.
    """
    for key, val in (("thickness", thickness), ("length", length), ("channel_height", channel_height)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"degenerate input: valve_leaflets needs {key} > 0, got {val}")
    if not 2 * length < channel_height:
        raise ValueError(f"degenerate input: the leaflets overlap (2 * length = {2 * length} >= channel_height = {channel_height})")
    xl = x_right - thickness
    lower = _structured((xl, 0.0), (x_right, length), (cells_through, cells_along), element, 2, "valve_leaflets")[0]
    upper = _structured((xl, channel_height - length), (x_right, channel_height), (cells_through, cells_along), element, 2, "valve_leaflets")[0]
    family, order = _parse_element(element)
    p = np.hstack([lower.p, upper.p])
    t = np.hstack([lower.t, upper.t + lower.p.shape[1]])
    mesh = type(lower)(p, t)
    ne = lower.t.shape[1]
    in_lower = np.zeros(mesh.t.shape[1], dtype=bool)
    in_lower[:ne] = True
    bf = mesh.boundary_facets()
    mid = mesh.p[:, mesh.facets[:, bf]].mean(axis=1)
    side = in_lower[mesh.f2t[0, bf]]
    tol = 1e-9 * channel_height
    ys = {"lower_tether": 0.0, "lower_tip": length, "upper_tip": channel_height - length, "upper_tether": channel_height}
    bnd = {}
    for name, y in ys.items():
        mine = side if name.startswith("lower") else ~side
        bnd[name] = bf[mine & (np.abs(mid[1] - y) <= tol)]
    for leaf, mine in (("lower", side), ("upper", ~side)):
        bnd[leaf + "_x-"] = bf[mine & (np.abs(mid[0] - xl) <= tol)]
        bnd[leaf + "_x+"] = bf[mine & (np.abs(mid[0] - x_right) <= tol)]
    sub = {"lower": np.arange(ne), "upper": np.arange(ne, mesh.t.shape[1])}
    return SolidMesh(mesh, order, bnd, sub)
