"""Every exception a user of afsi can meet, in one place.

Scene and input problems are :class:`SceneError` (a ``ValueError``: one line, naming the key);
a run that cannot go on is :class:`SimulationError`; the solid's failures are
:class:`SolidError` and its kinds. The coupling core's errors reach Python as distinct classes
(:class:`CoreError` and its subclasses), so that Python code catches the kind it can handle
instead of re-checking what the core has already checked.
"""

from __future__ import annotations

from afsi import _core

__all__ = [
    "CoreError",
    "DofMapError",
    "GridError",
    "InvertedElementError",
    "KernelError",
    "OutsideBoxError",
    "PointOutsideError",
    "SceneError",
    "ShapeError",
    "SimulationError",
    "SolidError",
    "SolverError",
]


class SceneError(ValueError):
    """A scene that cannot be built: the message names the key (and, in a file, its line)."""


class SimulationError(RuntimeError):
    """A run that cannot go on (non-finite state, an inverted element, a refused time step);
    the message names the time and step."""


class SolidError(RuntimeError):
    """A solid computation that cannot go on; the message says where and why."""


class InvertedElementError(SolidError):
    """``det F <= 0`` somewhere: names the element, the quadrature point and the step."""


class PointOutsideError(SolidError):
    """A solid node left the fluid box during a run: names the node, its position and the time."""


# The coupling core's errors: the classes the native extension raises (defined there, in
# crates/afsi-py, one per kind of core error), so that ``isinstance`` holds both ways.
# CoreError is a ValueError; the others are CoreErrors. OutsideBoxError has ``index`` (the first
# point outside) and ``count`` (how many are).
CoreError = _core.CoreError
GridError = _core.GridError
DofMapError = _core.DofMapError
OutsideBoxError = _core.OutsideBoxError
KernelError = _core.KernelError
ShapeError = _core.ShapeError
SolverError = _core.SolverError
