"""Immersed-boundary coupling between the fluid's velocity lattice and the solid's nodes.

Nodal coupling as in the AFSI paper: the Eulerian interaction points are the velocity DoF points
of the background mesh (the core's lattice), the Lagrangian ones the solid's nodes.

* :meth:`IBInterpolation.fluid_to_solid`: ``U_A = sum_i u_i prod_a phi((x_i - X_A)_a / h_a)``,
  the velocity at the solid's nodes;
* :meth:`IBInterpolation.solid_to_fluid`: the force density ``f_i = sum_A F_A delta_h(x_i - X_A)``
  of the nodal forces ``F_A``, and from it the fluid's load vector, of one of two kinds (``load``):

  - ``"mass"`` (the default): ``b = M f``, the Q_k field ``f_h`` with nodal values ``f``
    integrated against the test functions (``M`` the velocity mass matrix), as the AFSI code
    assembles it. The velocity change it makes in one (unprojected, inviscid) step is the spread
    density itself, local; but on Q2 the consistent mass weighs the lattice's vertex, edge, face
    and cell nodes unequally, so the power balance fails by the difference between ``M`` and
    ``|cell| I``: a loaded solid nearly at rest in a fluid of low viscosity (the pressurized
    ventricle) gains energy from the coupling until an element inverts;
  - ``"adjoint"``: ``b = |cell| f``, ``b_i = sum_A phi_iA F_A``, the transpose of interpolation.
    The power the fluid takes is exactly what the solid gives, ``b . u = sum_A F_A . U_A``; the
    velocity change it makes goes through ``M^-1``, larger at the lattice's scale, so an explicit
    coupling's elastic step limit is about 0.7 of the mass load's (docs/coupling.md). In the
    pressurized ventricle its lattice noise carries the fluid through the wall;
  - ``"mass_adjoint"``: the mass load with its exact adjoint as the interpolation: ``b = M f'``
    with ``f'`` the spread density of ``F_A / c_A``, and ``U_A = (W (M u))_A / (c_A |cell|)``,
    where ``c_A = (W w)_A / |cell|`` (``w`` the row sums of ``M``; ``c = 1`` in the interior with
    ib4's even-odd sums). Exact power balance, constants reproduced up to the walls, and one
    unprojected step's velocity change is ``f'`` itself, local, as the mass load's: the
    ventricle's wall then holds the fluid as the lattice is refined (docs/coupling.md). It needs
    the velocity mass matrix for the interpolation too (one product per interpolation); its
    explicit elastic limit is about the adjoint load's.

The two core operations are exact adjoints (``sum_A F_A . U_A = sum_i f_i . u_i * |cell|``, with
``|cell|`` the lattice cell volume).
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

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from afsi import core
from afsi.errors import OutsideBoxError

__all__ = [
    "LOADS",
    "DistributedIBInterpolation",
    "IBInterpolation",
    "IBMesh",
    "OutsideBoxError",
    "Response",
    "node_masses",
    "overlap",
    "response",
    "stencil_matrix",
]

#: the kinds of load vector a coupling gives the fluid (see the module's description)
LOADS = ("adjoint", "mass", "mass_adjoint")


def _check_load(load: str) -> str:
    if load not in LOADS:
        raise ValueError(f"coupling: unknown load {load!r}; valid: {', '.join(LOADS)}")
    return load


FloatArray = npt.NDArray[np.float64]


def stencil_matrix(plan: core.Plan) -> sp.csr_matrix:
    """The interpolation of ``plan`` as a sparse matrix ``W`` ``(m, num_nodes)`` over the
    lattice's scalar nodes: ``U = W u`` for each component; spreading is ``W^T / |cell|``."""
    nodes, weights = plan.stencils()
    m, size = weights.shape
    W = sp.csr_matrix((weights.ravel(), nodes.ravel(), np.arange(0, m * size + 1, size)), shape=(m, plan.grid.num_nodes))
    W.sum_duplicates()  # the off-lattice slots (node 0, weight 0)
    W.eliminate_zeros()
    return W


def node_masses(grid: core.Grid) -> FloatArray:
    """The row sums of the Q_k mass matrix on the box's lattice ``(num_nodes,)``, C order: the
    product over the axes of the 1D row sums (per element of size ``H``: ``H/2, H/2`` for Q1;
    ``H/6, 2H/3, H/6`` for Q2)."""
    k = grid.order
    per_element = {1: np.array([0.5, 0.5]), 2: np.array([1.0, 4.0, 1.0]) / 6.0}[k]
    w = np.ones(1)
    for n, H in zip(grid.cells, np.asarray(grid.spacing) * k):
        axis = np.zeros(k * n + 1)
        for j in range(k + 1):
            axis[j : j + k * n : k] += H * per_element[j]
        w = np.multiply.outer(w, axis).ravel()
    return w


def response(plan: core.Plan, load: str, masses: FloatArray | None = None) -> sp.csr_matrix:
    """The lattice's response between the points of ``plan`` ``R`` ``(m, m)``: nodal forces ``F``
    spread as the load vector of the kind ``load`` change the interpolated velocity of an
    unprojected, inviscid fluid of density ``rho`` by ``(dt / rho) R F`` in one step. With the
    mass load it is exact, ``R = G / |cell|`` (:func:`overlap`: the velocity change is the spread
    density itself); with the adjoint load ``R = W M^-1 W^T`` (``W`` the interpolation), taken
    with the mass matrix lumped by rows, ``W diag(1 / w) W^T`` (``masses``: ``w``, by default
    :func:`node_masses`); with the mass-adjoint pair ``D W M W^T D / |cell|^2``, ``D = diag(1 / c)``,
    lumped alike: ``D W diag(w) W^T D / |cell|^2``."""
    return Response(plan, load, masses).matrix()


def _pair_weights(grid: core.Grid, masses: FloatArray) -> FloatArray:
    """``w / |cell|`` ``(num_nodes, 1)``: what the mass-adjoint pair's ``c`` interpolates."""
    return np.ascontiguousarray(masses[:, None] / grid.lattice_cell_volume)


class Response:
    """The lattice's response :func:`response` between the points of ``plan``, applied without
    forming it: ``R F = W (s * (W^T F))`` with ``W`` the interpolation's stencil rows
    (:func:`stencil_matrix`) restricted to the lattice nodes they touch and ``s`` the lattice's
    inverse masses (``1 / w`` for the adjoint load, ``1 / |cell|`` for the mass load; for the
    mass-adjoint pair ``w / |cell|^2``, with each point's row divided by its ``c``). Two sparse
    products of ``m * width^d`` nonzeros each, where the formed ``R`` couples every point with all
    those within two kernel radii (hundreds in 3D). Frozen at the points it was made at."""

    def __init__(self, plan: core.Plan, load: str, masses: FloatArray | None = None) -> None:
        W = stencil_matrix(plan).tocsc()
        touched = np.flatnonzero(np.diff(W.indptr))  # the lattice nodes some stencil reaches
        W = W[:, touched].tocsr()
        vol = plan.grid.lattice_cell_volume
        if _check_load(load) == "mass":
            self._s = np.full(touched.size, 1.0 / vol)
        else:
            w = (node_masses(plan.grid) if masses is None else masses)[touched]
            if load == "adjoint":
                self._s = 1.0 / w
            else:
                W = sp.diags(vol / (W @ w)) @ W  # the rows over c
                self._s = w / vol**2
        self._W, self._WT = W.tocsr(), W.T.tocsr()
        self.shape = (W.shape[0], W.shape[0])
        #: the stencil rows' nonzeros (one of the two products of :meth:`apply`, per column)
        self.nnz = int(W.nnz)

    def apply(self, F: FloatArray) -> FloatArray:
        """``R F`` for point values ``F`` ``(m,)`` or ``(m, k)`` (each column alone)."""
        F = np.asarray(F, dtype=float)
        y = self._WT @ F
        y *= self._s if y.ndim == 1 else self._s[:, None]
        return self._W @ y

    def matrix(self) -> sp.csr_matrix:
        """``R`` formed, ``W diag(s) W^T`` ``(m, m)``: nonzero wherever two stencils share a node."""
        return (self._W @ sp.diags(self._s) @ self._WT).tocsr()

    def diagonal(self) -> FloatArray:
        """``R_AA`` ``(m,)``: each point's own response."""
        return np.asarray(self._W.multiply(self._W) @ self._s).ravel()


def overlap(plan: core.Plan) -> sp.csr_matrix:
    """The kernel overlap of the points of ``plan``, ``G_AB = sum_i phi_iA phi_iB`` ``(m, m)``
    (``phi_iA`` the interpolation weight of lattice node ``i`` at point ``A``): interpolation
    after spreading, ``S* S = G / |cell|``, the lattice's response between two points. Symmetric
    and positive semi-definite; nonzero where two stencils share a node."""
    W = stencil_matrix(plan)
    return (W @ W.T).tocsr()


class IBMesh:
    """The background box mesh of the fluid (``lower``, ``upper``, ``cells``, velocity order) and
    the map from a finite-element back end's velocity DoFs to its lattice of DoF points."""

    def __init__(self, lower, upper, cells, order: int = 2) -> None:
        self.grid = core.Grid(lower, upper, cells, order)
        self.dim = self.grid.dim
        self.dofmap: core.DofMap | None = None

    def build_map(self, coords: FloatArray, components: npt.ArrayLike | None = None) -> core.DofMap:
        """Maps DoFs at ``coords`` ``(n_dofs, dim)`` with ``components`` (one per DoF; default
        interleaved ``dof % dim``) to lattice slots; an off-lattice coordinate is the core's error."""
        coords = np.asarray(coords, dtype=float)
        comps = np.arange(coords.shape[0]) % self.dim if components is None else np.asarray(components)
        self.dofmap = core.DofMap.from_dofs(self.grid, coords, comps, self.dim)
        if not self.dofmap.is_complete:
            raise ValueError(
                "IBMesh.build_map: the DoFs do not cover every velocity lattice point of the box "
                f"({self.dofmap.num_dofs} DoFs for {self.grid.num_nodes} points x {self.dim} components)"
            )
        return self.dofmap


class _LoadMasses:
    """The lattice's node masses, for the loads that need them (both couplings share it)."""

    load: str | None  # None: an IBMesh coupling's force density, no load vector
    grid: core.Grid
    _node_masses: FloatArray | None

    def _masses(self) -> FloatArray | None:
        """The lattice's node masses (:func:`node_masses`), once, for the adjoint load's response
        and the mass-adjoint pair."""
        if self.load not in ("adjoint", "mass_adjoint"):
            return None
        if self._node_masses is None:
            self._node_masses = node_masses(self.grid)
        return self._node_masses

    def _pair(self) -> FloatArray:
        """The mass-adjoint pair's weights ``w / |cell|`` on the lattice."""
        masses = self._masses()
        assert masses is not None  # (the pair's load has them)
        return _pair_weights(self.grid, masses)


class IBInterpolation(_LoadMasses):
    """Coupling of a fluid with Lagrangian points (solid nodes) ``(m, dim)``, by ``kernel``: on
    :class:`afsi.backends.skfem.BoxFluidSpaces` (lattice-ordered velocity fields ``(dim, n)``) or on
    an :class:`IBMesh` with a DoF map (back-end DoF vectors ``(n_dofs,)``). ``load``: the kind of
    load vector :meth:`solid_to_fluid` gives on the box spaces (:data:`LOADS`, default
    ``"mass"``); an IBMesh gives the force density, which its back end integrates, and takes
    no ``load``."""

    WALL_TOLERANCE = 0.1

    def __init__(self, spaces, kernel: str = "ib4", load: str | None = None) -> None:
        if kernel not in core.KERNELS:
            raise ValueError(f"coupling: unknown kernel {kernel!r}; valid: {', '.join(core.KERNELS)}")
        self.spaces = spaces
        self.dofmap: core.DofMap | None = None
        if isinstance(spaces, IBMesh):
            if spaces.dofmap is None:
                raise ValueError("coupling: call IBMesh.build_map(dof coordinates) before IBInterpolation(ibmesh)")
            if load is not None:
                raise ValueError("coupling: an IBMesh coupling gives the force density (its back end assembles the load) and takes no load")
            self.dofmap = spaces.dofmap
        self.load = None if self.dofmap is not None else _check_load(load or "mass")
        self.grid = spaces.grid if isinstance(spaces, IBMesh) else spaces.velocity_grid
        self.kernel = kernel
        self._plan: core.Plan | None = None
        self._node_masses: FloatArray | None = None
        self._weights: FloatArray | None = None  # the mass-adjoint pair's w / |cell|
        self._c: FloatArray | None = None

    def evaluate_current_points(self, X: FloatArray) -> None:
        """The AFSI name of :meth:`set_points`."""
        self.set_points(X)

    def set_points(self, X: FloatArray) -> None:
        """The current positions of the solid's nodes ``(m, dim)``; sorts them (once per move).

        Nodes held at a wall by penalty tethers (a leaflet's attached edge) drift off it by the
        tether's compliance: a node at most ``WALL_TOLERANCE`` (0.1) lattice spacings outside the
        box is taken on the wall; farther out it is the core's :class:`OutsideBoxError` naming the
        node (the one wall policy, :func:`afsi.core.clip_to_box`).
        """
        X = core.clip_to_box(self.grid, X, self.WALL_TOLERANCE)
        if self._plan is None:
            self._plan = core.Plan(self.grid, self.kernel, X)
        else:
            self._plan.set_points(X)
        self._c = None  # the mass-adjoint pair's c at these points (on first use)

    def _points(self, X: FloatArray | None) -> core.Plan:
        if X is not None:
            self.set_points(X)
        if self._plan is None:
            raise ValueError("coupling: no points yet; pass X or call set_points(X)")
        return self._plan

    def overlap(self, X: FloatArray | None = None) -> sp.csr_matrix:
        """The kernel overlap :func:`overlap` of the nodes ``(m, m)`` (at ``X``, or the current points)."""
        return overlap(self._points(X))

    def response(self, X: FloatArray | None = None) -> sp.csr_matrix:
        """The lattice's response :func:`response` between the nodes ``(m, m)``, for this coupling's
        :attr:`load` (at ``X``, or the current points)."""
        return response(self._points(X), self.load or "mass", self._masses())

    def response_operator(self, X: FloatArray | None = None) -> Response:
        """The lattice's response between the nodes as a matrix-free :class:`Response` (at ``X``,
        or the current points), for this coupling's :attr:`load`."""
        return Response(self._points(X), self.load or "mass", self._masses())

    def fluid_to_solid(self, u: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """The velocity field ``u`` (``(dim, n)``, or a back-end DoF vector) at the solid's nodes: ``(m, dim)``."""
        plan = self._points(X)
        if self.dofmap is not None:
            return plan.interpolate(self.dofmap.to_lattice(np.asarray(u, dtype=float)))
        if self.load == "mass_adjoint":
            Mu = self.spaces.mass(np.asarray(u, dtype=float))
            return plan.interpolate(core.transpose(Mu, 1.0 / self.grid.lattice_cell_volume)) / self._scale(plan)[:, None]
        return plan.interpolate(core.transpose(u))

    def _scale(self, plan: core.Plan) -> FloatArray:
        """``c_A = (W w)_A / |cell|`` of the mass-adjoint pair at the current points (once a move)."""
        if self._c is None:
            if self._weights is None:
                self._weights = self._pair()
            self._c = plan.interpolate(self._weights)[:, 0]
        return self._c

    def force_density(self, F: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """The Eulerian force density of nodal forces ``F`` ``(m, dim)``: ``(dim, n)`` (or a back-end DoF vector)."""
        return self._density(F, X, 1.0)

    def _density(self, F: FloatArray, X: FloatArray | None, scale: float) -> FloatArray:
        f = self._points(X).spread(np.asarray(F, dtype=float))
        if self.dofmap is not None:
            return self.dofmap.from_lattice(scale * f if scale != 1.0 else f)
        return core.transpose(f, scale)  # (dim, n), scaled on the way

    def solid_to_fluid(self, F: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """What the fluid takes of nodal forces ``F``: on the box spaces its body-force load vector
        ``(dim, n)`` of the kind :attr:`load` (``|cell| f`` or ``M f``); on an :class:`IBMesh` the
        force density's DoF vector."""
        if self.dofmap is not None:
            return self.force_density(F, X)
        if self.load == "adjoint":
            return self._density(F, X, self.grid.lattice_cell_volume)
        if self.load == "mass_adjoint":
            F = np.asarray(F, dtype=float) / self._scale(self._points(X))[:, None]
            X = None  # the points are set: not sorted again
        return self.spaces.mass(self.force_density(F, X))


class DistributedIBInterpolation(_LoadMasses):
    """:class:`IBInterpolation` for a velocity space distributed over MPI ranks (or serial).

    ``grid``: the global velocity lattice; ``coords`` ``(n_local, dim)``: this rank's scalar
    velocity DoF coordinates (owned and ghost); ``owned`` ``(n_local,)``: which of them this rank
    owns; ``comm``: an mpi4py communicator (``None``: serial, no reduction); ``mass``: applies the
    velocity mass matrix to rows ``(m, n_local)`` (for :meth:`solid_to_fluid` with ``load="mass"``);
    ``load``: the kind of load vector (:data:`LOADS`, as :class:`IBInterpolation`). Velocity fields
    are local arrays ``(dim, n_local)`` with consistent ghosts; Lagrangian arrays ``(m, dim)`` are
    replicated on every rank.

    The Eulerian data never leave the rank. Each rank works on a sub-lattice: the lattice index box
    of its DoFs widened by ``kernel_width // 2 + 1`` spacings, rounded outward to whole cells and
    clipped to the lattice. Every stencil node among its DoFs is then inside the sub-lattice, so
    spreading into the local DoFs (ghosts included) is exact; interpolation sums each rank's owned
    DoFs only (each lattice node once) and reduces the ``(m, dim)`` result over the ranks. The
    wall policy (truncation) is the global lattice's: the sub-box meets the box walls exactly.
    """

    WALL_TOLERANCE = IBInterpolation.WALL_TOLERANCE

    def __init__(
        self,
        grid: core.Grid,
        kernel: str,
        coords: FloatArray,
        owned: npt.ArrayLike,
        comm=None,
        mass: Callable[[FloatArray], FloatArray] | None = None,
        load: str = "mass",
    ) -> None:
        if kernel not in core.KERNELS:
            raise ValueError(f"coupling: unknown kernel {kernel!r}; valid: {', '.join(core.KERNELS)}")
        self.load = _check_load(load)
        coords = np.ascontiguousarray(coords, dtype=float)
        owned = np.asarray(owned, dtype=bool)
        dim = grid.dim
        if coords.ndim != 2 or coords.shape[1] != dim or owned.shape != (coords.shape[0],):
            raise ValueError(f"coupling: coords must be (n_local, {dim}) and owned (n_local,), got {coords.shape} and {owned.shape}")
        self.grid, self.kernel, self.comm, self.mass = grid, kernel, comm, mass
        self.dim, self.n_local = dim, coords.shape[0]
        self.owned = owned
        self.subgrid: core.Grid | None = None
        self.dofmap: core.DofMap | None = None
        self._plan: core.Plan | None = None
        self._mine = np.zeros(0, np.int64)  # indices of the points in this rank's sub-box
        self._num_points: int | None = None
        self._X = np.zeros((0, dim))
        self._global_plan: core.Plan | None = None  # for the overlap and the response
        self._node_masses: FloatArray | None = None
        self._c: FloatArray | None = None  # the mass-adjoint pair's c at the current points
        self._weights: FloatArray | None = None  # its w / |cell| on the global lattice
        if self.n_local == 0:
            return
        shape = np.asarray(grid.shape)
        flat = grid.locate(coords)
        index = np.stack(np.unravel_index(flat, tuple(shape)), axis=1)  # (n_local, dim) lattice indices
        k = grid.order
        pad = core.kernel_width(kernel) // 2 + 1
        i0 = np.maximum((index.min(axis=0) - pad) // k * k, 0)
        i1 = np.minimum(-((-(index.max(axis=0) + pad)) // k) * k, shape - 1)
        lo, hi, sp = np.asarray(grid.lower), np.asarray(grid.upper), np.asarray(grid.spacing)
        sub_lower = np.where(i0 == 0, lo, lo + i0 * sp)
        sub_upper = np.where(i1 == shape - 1, hi, lo + i1 * sp)
        self.subgrid = core.Grid(sub_lower.tolist(), sub_upper.tolist(), ((i1 - i0) // k).tolist(), k)
        comps = np.repeat(np.arange(dim), self.n_local)
        self.dofmap = core.DofMap.from_dofs(self.subgrid, np.tile(coords, (dim, 1)), comps, dim)

    def evaluate_current_points(self, X: FloatArray) -> None:
        """The AFSI name of :meth:`set_points`."""
        self.set_points(X)

    def set_points(self, X: FloatArray) -> None:
        """The solid's node positions ``(m, dim)`` (the same on every rank); nodes within
        ``WALL_TOLERANCE`` lattice spacings outside the box are taken on the wall, others outside
        are an :class:`OutsideBoxError` naming the node (as :meth:`IBInterpolation.set_points`)."""
        X = np.array(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"points must have shape (m, {self.dim}), got shape {X.shape}")
        X = core.clip_to_box(self.grid, X, self.WALL_TOLERANCE)  # every rank sees the same X: all raise alike
        self._num_points, self._X = X.shape[0], X
        self._c = None
        if self.subgrid is None:
            self._mine = np.zeros(0, np.int64)
            return
        slo, shi = np.asarray(self.subgrid.lower), np.asarray(self.subgrid.upper)
        self._mine = np.flatnonzero(np.all((X >= slo) & (X <= shi), axis=1))
        Xm = np.ascontiguousarray(X[self._mine])
        if self._plan is None:
            self._plan = core.Plan(self.subgrid, self.kernel, Xm)
        else:
            self._plan.set_points(Xm)

    def _points(self, X: FloatArray | None) -> int:
        if X is not None:
            self.set_points(X)
        if self._num_points is None:
            raise ValueError("coupling: no points yet; pass X or call set_points(X)")
        return self._num_points

    def overlap(self, X: FloatArray | None = None) -> sp.csr_matrix:
        """The kernel overlap :func:`overlap` of the nodes ``(m, m)``, the same on every rank: it
        depends on the global lattice and the (replicated) points only, so each rank builds it
        whole, without communication."""
        return overlap(self._whole_plan(X))

    def response(self, X: FloatArray | None = None) -> sp.csr_matrix:
        """The lattice's response :func:`response` between the nodes ``(m, m)``, for this coupling's
        :attr:`load`; like :meth:`overlap`, the same on every rank, without communication."""
        return response(self._whole_plan(X), self.load or "mass", self._masses())

    def response_operator(self, X: FloatArray | None = None) -> Response:
        """The lattice's response between the nodes as a matrix-free :class:`Response`; like
        :meth:`response`, the same on every rank, without communication."""
        return Response(self._whole_plan(X), self.load or "mass", self._masses())

    def _whole_plan(self, X: FloatArray | None) -> core.Plan:
        """The points on the global lattice (for :meth:`overlap` and :meth:`response`)."""
        self._points(X)
        if self._global_plan is None:
            self._global_plan = core.Plan(self.grid, self.kernel, self._X)
        else:
            self._global_plan.set_points(self._X)
        return self._global_plan

    @property
    def num_local_points(self) -> int:
        """How many of the points this rank handles (those in its sub-box)."""
        return int(self._mine.size)

    def fluid_to_solid(self, u: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """The velocity field ``u`` (local ``(dim, n_local)``) at the solid's nodes: ``(m, dim)``, on every rank."""
        m = self._points(X)
        u = np.asarray(u, dtype=float)
        if u.shape != (self.dim, self.n_local):
            raise ValueError(f"u must have shape {(self.dim, self.n_local)}, got {u.shape}")
        if self.load == "mass_adjoint":
            u = self._mass()(u) / self.grid.lattice_cell_volume
        out = np.zeros((m, self.dim))
        if self._plan is not None and self._mine.size:
            local = np.where(self.owned, u, 0.0)  # each lattice node counted once over the ranks
            assert self.dofmap is not None  # (made with the plan's sub-lattice)
            out[self._mine] = self._plan.interpolate(self.dofmap.to_lattice(local.ravel()))
        if self.comm is not None and self.comm.size > 1:
            from mpi4py import MPI

            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        if self.load == "mass_adjoint":
            out /= self._scale()[:, None]
        return out

    def _scale(self) -> FloatArray:
        """``c_A = (W w)_A / |cell|`` of the mass-adjoint pair at the current points, from the
        global lattice (the same on every rank, without communication; once a move)."""
        if self._c is None:
            if self._weights is None:
                self._weights = self._pair()
            self._c = self._whole_plan(None).interpolate(self._weights)[:, 0]
        return self._c

    def _mass(self) -> Callable[[FloatArray], FloatArray]:
        if self.mass is None:
            raise ValueError(f"coupling: load {self.load!r} needs the velocity mass matrix (pass mass=...)")
        return self.mass

    def force_density(self, F: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """The Eulerian force density of nodal forces ``F`` ``(m, dim)``: local ``(dim, n_local)``, ghosts included."""
        m = self._points(X)
        F = np.asarray(F, dtype=float)
        if F.shape != (m, self.dim):
            raise ValueError(f"F must have shape {(m, self.dim)}, got {F.shape}")
        if self._plan is None:
            return np.zeros((self.dim, self.n_local))
        f = self._plan.spread(np.ascontiguousarray(F[self._mine]))
        assert self.dofmap is not None  # (made with the plan's sub-lattice)
        return self.dofmap.from_lattice(f).reshape(self.dim, self.n_local)

    def solid_to_fluid(self, F: FloatArray, X: FloatArray | None = None) -> FloatArray:
        """The fluid's body-force load vector of nodal forces ``F``, of the kind :attr:`load`
        (``|cell| f`` or ``M f``): local ``(dim, n_local)``, ghosts consistent."""
        if self.load == "adjoint":
            return self.grid.lattice_cell_volume * self.force_density(F, X)
        if self.load == "mass_adjoint":
            self._points(X)
            F = np.asarray(F, dtype=float) / self._scale()[:, None]
            return self._mass()(self.force_density(F))
        return self._mass()(self.force_density(F, X))
