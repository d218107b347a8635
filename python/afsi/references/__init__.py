"""Published reference data that scenes, benches and tests compare against, with one loader.

- :mod:`afsi.references.ghia1982`: the lid-driven cavity centreline velocities of Ghia, Ghia &
  Shin (1982), as arrays in the module.
- :mod:`afsi.references.cylinder`: computed, not published: the steady flow past Schafer and
  Turek's cylinder, body fitted (its drag and lift at any Reynolds number of the steady branch).
- ``data/valve2d/*.csv`` (:data:`DATA`): the top-leaflet tip displacement of the 2D idealized
  valve, columns ``time_s,displacement_cm``, digitized from Kamensky et al. 2015 (CMAME 284,
  body-fitted ALE) and Black & Park 2025 (CMAME 435, meshes M2 and M3), as distributed with the
  public AFSI demo of the case (a few per cent of digitizing noise). Files
  ``tip_{x,y}_{source}.csv`` for the sources :data:`VALVE2D_SOURCES`.

A reference curve is named either by its packaged name, the path under :data:`DATA` without
``.csv`` (``"valve2d/tip_x_kamensky2015_ale"``, as the scenes' ``reference`` and
``accuracy.curves`` tables give them), or by the path of a user's CSV file (one header line,
comma-separated columns). :func:`path` resolves a name, :func:`load` reads the curve.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["DATA", "VALVE2D_SOURCES", "load", "names", "path", "valve2d_curve", "valve2d_curves"]

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
"""The folder of the packaged reference CSVs (``afsi/references/data``)."""

VALVE2D_SOURCES = ("kamensky2015_ale", "black2025_m3", "black2025_m2")
"""The published sources of the 2D valve's tip curves, ``data/valve2d/tip_{x,y}_{source}.csv``."""


def path(name: str | os.PathLike) -> str:
    """The file of a reference curve: ``name`` itself when that file exists (a user's CSV),
    otherwise the packaged ``DATA/<name>.csv``. The packaged path is returned whether or not it
    exists, so callers that skip missing references test it with ``os.path.exists``."""
    src = os.fspath(name)
    return src if os.path.exists(src) else os.path.join(DATA, src + ".csv")


def load(name: str | os.PathLike) -> np.ndarray:
    """The ``(n, 2)`` rows of the reference curve ``name`` (see :func:`path`): the CSV without its
    header line, as floats (``(n, k)`` for a CSV of ``k`` columns). ``FileNotFoundError`` when
    it is neither an existing file nor a packaged name (the message lists the packaged names)."""
    file = path(name)
    if not os.path.isfile(file):
        raise FileNotFoundError(f"no reference curve {os.fspath(name)!r}: neither a CSV file nor a packaged name; packaged: {', '.join(names())}")
    return np.loadtxt(file, delimiter=",", skiprows=1, ndmin=2)


def names() -> list[str]:
    """The packaged reference names (paths under :data:`DATA` without ``.csv``), sorted."""
    out = []
    for root, _, files in os.walk(DATA):
        for f in files:
            if f.endswith(".csv"):
                out.append(os.path.relpath(os.path.join(root, f[:-4]), DATA).replace(os.sep, "/"))
    return sorted(out)


def valve2d_curve(component: str, source: str = "kamensky2015_ale") -> np.ndarray:
    """``(n, 2)`` rows ``(t, displacement)`` (s, cm) of the 2D valve's top-leaflet tip
    ``component`` ("x" or "y") from ``source`` (one of :data:`VALVE2D_SOURCES`)."""
    if component not in ("x", "y") or source not in VALVE2D_SOURCES:
        raise ValueError(f"valve2d_curve: component x or y and source one of {', '.join(VALVE2D_SOURCES)}, got {component!r}, {source!r}")
    return load(f"valve2d/tip_{component}_{source}")


def valve2d_curves() -> dict[str, np.ndarray]:
    """All the 2D valve's reference curves, keyed ``"tip_x_kamensky2015_ale"`` etc."""
    return {f"tip_{c}_{s}": valve2d_curve(c, s) for c in ("x", "y") for s in VALVE2D_SOURCES}
