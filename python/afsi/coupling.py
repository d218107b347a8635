"""Immersed-boundary coupling between the fluid's velocity lattice and the solid's nodes.

Nodal coupling as in the AFSI paper: the Eulerian interaction points are the velocity DoF points
of the background mesh (the core's lattice), the Lagrangian ones the solid's nodes.

* :meth:`IBInterpolation.fluid_to_solid`: ``U_A = sum_i u_i prod_a phi((x_i - X_A)_a / h_a)``,
  the velocity at the solid's nodes;
* :meth:`IBInterpolation.solid_to_fluid`: the force density ``f_i = sum_A F_A delta_h(x_i - X_A)``
  of the nodal forces ``F_A``, and the fluid's load vector ``(f_h, v) = M f`` (``f_h`` the Q_k field
  with nodal values ``f``, ``M`` the velocity mass matrix), as AFSI assembles it.

The two core operations are exact adjoints (``sum_A F_A . U_A = sum_i f_i . u_i * |cell|``, with
``|cell|`` the lattice cell volume); the load vector uses the consistent mass, so the power balance
``load . u = sum_A F_A . U_A`` holds up to the difference between ``M`` and its lumped form.
The point sort is kept between calls (:class:`afsi.core.Plan`) and redone when the solid moves.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import numpy.typing as npt

from afsi import core

__all__ = ["IBInterpolation"]

FloatArray = npt.NDArray[np.float64]


class IBInterpolation:
    """Coupling of a fluid on :class:`afsi.backends.skfem.BoxFluidSpaces` (lattice-ordered velocity
    fields ``(dim, n)``) with Lagrangian points (solid nodes) ``(m, dim)``, by ``kernel``."""

    WALL_TOLERANCE = 0.1

    def __init__(self, spaces, kernel: str = "ib4") -> None:
        if kernel not in core.KERNELS:
            raise ValueError(f"coupling: unknown kernel {kernel!r}; valid: {', '.join(core.KERNELS)}")
        self.spaces = spaces
        self.grid = spaces.velocity_grid
        self.kernel = kernel
        self._plan: Optional[core.Plan] = None

    def set_points(self, X: FloatArray) -> None:
        """The current positions of the solid's nodes ``(m, dim)``; sorts them (once per move).

        Nodes held at a wall by penalty tethers (a leaflet's attached edge) drift off it by the
        tether's compliance: a node at most ``WALL_TOLERANCE`` (0.1) lattice spacings outside the
        box is taken on the wall; farther out it is the core's error naming the node.
        """
        X = np.array(X, dtype=float)
        lo, hi = np.asarray(self.grid.lower), np.asarray(self.grid.upper)
        tol = self.WALL_TOLERANCE * np.asarray(self.grid.spacing)
        near = (X >= lo - tol) & (X <= hi + tol)
        X = np.where(near, np.clip(X, lo, hi), X)
        if self._plan is None:
            self._plan = core.Plan(self.grid, self.kernel, X)
        else:
            self._plan.set_points(X)

    def _points(self, X: Optional[FloatArray]) -> core.Plan:
        if X is not None:
            self.set_points(X)
        if self._plan is None:
            raise ValueError("coupling: no points yet; pass X or call set_points(X)")
        return self._plan

    def fluid_to_solid(self, u: FloatArray, X: Optional[FloatArray] = None) -> FloatArray:
        """The velocity field ``u`` ``(dim, n)`` at the solid's nodes: ``(m, dim)``."""
        return self._points(X).interpolate(np.ascontiguousarray(np.asarray(u, dtype=float).T))

    def force_density(self, F: FloatArray, X: Optional[FloatArray] = None) -> FloatArray:
        """The Eulerian force density of nodal forces ``F`` ``(m, dim)``: ``(dim, n)``."""
        return np.ascontiguousarray(self._points(X).spread(np.asarray(F, dtype=float)).T)

    def solid_to_fluid(self, F: FloatArray, X: Optional[FloatArray] = None) -> FloatArray:
        """The fluid's body-force load vector ``(f_h, v)`` of nodal forces ``F``: ``(dim, n)``."""
        return self.spaces.mass(self.force_density(F, X))
