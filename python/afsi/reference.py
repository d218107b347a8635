"""Moved to :mod:`afsi.references` (the one place of the reference data and its loader).

A transitional alias, kept only while ``afsi.cli`` and ``afsi.accuracy`` still import it; delete
it once they call :func:`afsi.references.path` / :func:`afsi.references.load`.
"""

from afsi.references import DATA, VALVE2D_SOURCES, valve2d_curve, valve2d_curves

__all__ = ["DATA", "VALVE2D_SOURCES", "valve2d_curve", "valve2d_curves"]
