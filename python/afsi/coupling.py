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

Two faces, one core:

* ``IBInterpolation(spaces)`` with the scikit-fem box spaces: velocity fields in lattice order
  ``(dim, n)`` (the back end's own order; no map needed), ``solid_to_fluid`` gives the load vector;
* ``IBInterpolation(ibmesh)`` with an :class:`IBMesh` (the AFSI paper's API) whose
  :meth:`IBMesh.build_map` took the coordinates of a finite-element back end's velocity DoFs, in
  any order: fields are that back end's DoF vectors, and ``solid_to_fluid`` gives the force density
  as its DoF vector (the back end integrates ``(f_h, v)`` itself).
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import numpy.typing as npt

from afsi import core

__all__ = ["IBInterpolation", "IBMesh"]

FloatArray = npt.NDArray[np.float64]


class IBMesh:
    """The background box mesh of the fluid (``lower``, ``upper``, ``cells``, velocity order) and
    the map from a finite-element back end's velocity DoFs to its lattice of DoF points."""

    def __init__(self, lower, upper, cells, order: int = 2) -> None:
        self.grid = core.Grid(lower, upper, cells, order)
        self.dim = self.grid.dim
        self.dofmap: Optional[core.DofMap] = None

    def build_map(self, coords: FloatArray, components: Optional[npt.ArrayLike] = None) -> core.DofMap:
        """Maps DoFs at ``coords`` ``(n_dofs, dim)`` with ``components`` (one per DoF; default
        interleaved ``dof % dim``) to lattice slots; an off-lattice coordinate is the core's error."""
        coords = np.asarray(coords, dtype=float)
        comps = np.arange(coords.shape[0]) % self.dim if components is None else np.asarray(components)
        self.dofmap = core.DofMap.from_dofs(self.grid, coords, comps, self.dim)
        if not self.dofmap.is_complete:
            raise ValueError("IBMesh.build_map: the DoFs do not cover every velocity lattice point of the box "
                             f"({self.dofmap.num_dofs} DoFs for {self.grid.num_nodes} points x {self.dim} components)")
        return self.dofmap


class IBInterpolation:
    """Coupling of a fluid with Lagrangian points (solid nodes) ``(m, dim)``, by ``kernel``: on
    :class:`afsi.backends.skfem.BoxFluidSpaces` (lattice-ordered velocity fields ``(dim, n)``) or on
    an :class:`IBMesh` with a DoF map (back-end DoF vectors ``(n_dofs,)``)."""

    WALL_TOLERANCE = 0.1

    def __init__(self, spaces, kernel: str = "ib4") -> None:
        if kernel not in core.KERNELS:
            raise ValueError(f"coupling: unknown kernel {kernel!r}; valid: {', '.join(core.KERNELS)}")
        self.spaces = spaces
        self.dofmap: Optional[core.DofMap] = None
        if isinstance(spaces, IBMesh):
            if spaces.dofmap is None:
                raise ValueError("coupling: call IBMesh.build_map(dof coordinates) before IBInterpolation(ibmesh)")
            self.dofmap = spaces.dofmap
        self.grid = spaces.grid if isinstance(spaces, IBMesh) else spaces.velocity_grid
        self.kernel = kernel
        self._plan: Optional[core.Plan] = None

    def evaluate_current_points(self, X: FloatArray) -> None:
        """The AFSI name of :meth:`set_points`."""
        self.set_points(X)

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
        """The velocity field ``u`` (``(dim, n)``, or a back-end DoF vector) at the solid's nodes: ``(m, dim)``."""
        plan = self._points(X)
        if self.dofmap is not None:
            return plan.interpolate(self.dofmap.to_lattice(np.asarray(u, dtype=float)))
        return plan.interpolate(np.ascontiguousarray(np.asarray(u, dtype=float).T))

    def force_density(self, F: FloatArray, X: Optional[FloatArray] = None) -> FloatArray:
        """The Eulerian force density of nodal forces ``F`` ``(m, dim)``: ``(dim, n)`` (or a back-end DoF vector)."""
        f = self._points(X).spread(np.asarray(F, dtype=float))
        if self.dofmap is not None:
            return self.dofmap.from_lattice(f)
        return np.ascontiguousarray(f.T)

    def solid_to_fluid(self, F: FloatArray, X: Optional[FloatArray] = None) -> FloatArray:
        """What the fluid takes of nodal forces ``F``: on the box spaces its body-force load vector
        ``(f_h, v)`` ``(dim, n)``; on an :class:`IBMesh` the force density's DoF vector."""
        if self.dofmap is not None:
            return self.force_density(F, X)
        return self.spaces.mass(self.force_density(F, X))
