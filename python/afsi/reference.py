"""Published reference data shipped with afsi (used by the scenes' plots and the verification benches).

``data/valve2d``: the top-leaflet tip displacement of the 2D idealized valve, ``time_s,displacement_cm``,
digitized from Kamensky et al. 2015 (CMAME 284, body-fitted ALE) and Black & Park 2025 (CMAME 435,
meshes M2 and M3), as distributed with the public AFSI demo of the case (a few per cent of
digitizing noise).
"""

from __future__ import annotations

import os
from typing import Dict

import numpy as np

__all__ = ["DATA", "VALVE2D_SOURCES", "valve2d_curve", "valve2d_curves"]

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
VALVE2D_SOURCES = ("kamensky2015_ale", "black2025_m3", "black2025_m2")


def valve2d_curve(component: str, source: str = "kamensky2015_ale") -> np.ndarray:
    """``(n, 2)`` rows ``(t, displacement)`` of the tip's ``component`` ("x" or "y") from ``source``."""
    if component not in ("x", "y") or source not in VALVE2D_SOURCES:
        raise ValueError(f"valve2d_curve: component x or y and source one of {', '.join(VALVE2D_SOURCES)}, got {component!r}, {source!r}")
    return np.loadtxt(os.path.join(DATA, "valve2d", f"tip_{component}_{source}.csv"), delimiter=",", skiprows=1, ndmin=2)


def valve2d_curves() -> Dict[str, np.ndarray]:
    """All reference curves, keyed ``"tip_x_kamensky2015_ale"`` etc."""
    return {f"tip_{c}_{s}": valve2d_curve(c, s) for c in ("x", "y") for s in VALVE2D_SOURCES}
