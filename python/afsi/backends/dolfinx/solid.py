"""The solid's assembly on dolfinx: UFL forms, PETSc and MPI (a
:class:`afsi.backends.base.SolidAssembler` for :class:`afsi.solid.Solid`).

:func:`DolfinxSolid` is :class:`afsi.solid.Solid` with this assembler (same arguments,
attributes, node order and errors). The stress is ``P = ufl.diff(psi, F)`` of the material's own
``psi`` with UFL as its namespace; the tangent of Newton's method is ``ufl.derivative`` of the
force form, solved by PETSc LU. The dolfinx mesh is built from the
:class:`afsi.meshes.SolidMesh` and distributed over ``comm``; the Lagrangian data (positions,
displacements, forces) are replicated numpy arrays in the SolidMesh node order on every rank,
while Newton's vectors are this rank's owned entries of the distributed displacement (the
reductions :meth:`DolfinxSolidAssembler.norm` etc. are global).
Quadrature is ``quadrature_degree = intorder`` (default ``2 * order``) for cells and facets; on
triangles (and intervals, quads) basix and scikit-fem then use the same rules, on tetrahedra
they do not (the forces differ by the quadrature error).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import basix
import numpy as np
import numpy.typing as npt
import skfem
import ufl
from dolfinx import fem
from dolfinx import mesh as dmesh
from dolfinx.fem import petsc as fpetsc
from mpi4py import MPI
from petsc4py import PETSc
from scipy import sparse as sp
from scipy.spatial import cKDTree

from afsi import materials
from afsi.errors import InvertedElementError
from afsi.solid import Solid

__all__ = ["DolfinxSolid", "DolfinxSolidAssembler"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

_UFL_CELL = {"tri": "triangle", "tet": "tetrahedron", "quad": "quadrilateral", "hex": "hexahedron"}
_BASIX_CELL = {
    "tri": basix.CellType.triangle,
    "tet": basix.CellType.tetrahedron,
    "quad": basix.CellType.quadrilateral,
    "hex": basix.CellType.hexahedron,
}


def _vertex_permutation(kind: str) -> npt.NDArray[np.intp]:
    """dolfinx local vertex ``i`` = scikit-fem local vertex ``perm[i]``: dolfinx numbers the
    vertices of quads and hexes lexicographically (vertex ``i`` at the reference point with
    coordinates the bits of ``i``), scikit-fem counter-clockwise per face."""
    if kind in ("tri", "tet"):
        return np.arange(3 if kind == "tri" else 4)
    ref = (skfem.MeshQuad1 if kind == "quad" else skfem.MeshHex1).init_refdom().p.T  # (nv, d)
    d = ref.shape[1]
    lex = np.array([[(i >> k) & 1 for k in range(d)] for i in range(2**d)], dtype=float)
    return np.array([int(np.flatnonzero(np.all(ref == row, axis=1))[0]) for row in lex])


def _match(reference: FloatArray, points: FloatArray, tol: float) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Index of the nearest reference point for each point, and whether it is within ``tol``."""
    if len(points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    d, i = cKDTree(reference).query(points)
    return i.astype(np.int64), d <= tol


def DolfinxSolid(mesh, material, comm: MPI.Comm | None = None, **options: Any) -> Solid:
    """A :class:`afsi.solid.Solid` on ``mesh`` with ``material``, assembled by dolfinx
    (:class:`DolfinxSolidAssembler`); ``options`` are :class:`afsi.solid.Solid`'s (fibres,
    tethers, pressures, clamped, intorder, volumetric).

    ``comm`` (default ``MPI.COMM_WORLD``) distributes the dolfinx mesh; every rank passes the
    same arguments and gets the same (replicated) positions, displacements and forces.
    Boundary parts must be exterior facets.
    """
    return Solid(mesh, material, assembler=DolfinxSolidAssembler, comm=MPI.COMM_WORLD if comm is None else comm, **options)


class DolfinxSolidAssembler:
    """The force, energy and volume of a solid, and Newton's linear solves, by dolfinx on
    ``comm`` (the arguments are those :class:`afsi.solid.Solid` has checked). ``fibres`` (raw,
    as given) become dolfinx Constants / Functions (P_k per node, DG0 per cell), normalized at
    the points; ``fibres_q`` (scikit-fem's quadrature points) are not used. Quadrature is
    ``quadrature_degree = intorder`` for cells and facets. The volumetric penalty's ``U(J)`` is
    :func:`afsi.materials.volumetric` in UFL; ``penalty`` (``J -> (U, U', U'')`` on numpy arrays)
    gives ``U''`` for the tangent. ``active``: the fibre of the active stress ``P_a = T (F f0)
    (x) f0``, its tension a P_k Function of the nodal values each call brings
    (:class:`afsi.solid.Loads`), interpolated at the points as scikit-fem's assembler does.
    """

    def __init__(
        self,
        mesh,
        material,
        *,
        scalar,
        intorder: int,
        fibres: Mapping[str, FloatArray],
        fibres_q: Mapping[str, FloatArray],
        tethers: Mapping[str, float],
        pressures: Sequence[str],
        clamped: Sequence[str],
        volumetric: Mapping[str, Any] | None,
        comm: MPI.Comm | None = None,
        penalty: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]] | None = None,
        active: str | None = None,
    ) -> None:
        self.comm: MPI.Comm = MPI.COMM_WORLD if comm is None else comm
        self.dim = mesh.dim
        self.intorder = intorder
        self.n_nodes: int = int(scalar.N)
        self.X: FloatArray = np.ascontiguousarray(scalar.doflocs.T)
        self.volumetric = volumetric
        tol = 1e-8 * (float(np.abs(self.X).max()) or 1.0)  # for matching points of the two meshes

        self._build_mesh(mesh, tol)
        self._build_space(mesh.order, tol)
        part_ids = self._tag_boundary_parts(mesh, sorted(set(tethers) | set(pressures) | set(clamped)), tol)
        self._build_forms(material, fibres, tethers, pressures, part_ids, penalty, mesh.cell_type, active, mesh.order, tol)
        self._owned_cells = np.arange(self._n_owned_cells, dtype=np.int32)
        self._clamped_parts = tuple(clamped)
        self._newton_data: tuple | None = None
        self._free_tangent: PETSc.Mat | None = None
        self._block_nodes_global: IntArray | None = None

    # -- set-up helpers ---------------------------------------------------------------------

    def _build_mesh(self, mesh, tol: float) -> None:
        """The dolfinx mesh (rank 0 gives the data, dolfinx distributes) and the map from
        dolfinx cells (owned + ghost) to scikit-fem elements, by centroids."""
        d = self.dim
        kind = mesh.cell_type
        sk = mesh.mesh
        nv = sk.t.shape[0]
        if self.comm.rank == 0:
            cells = np.ascontiguousarray(sk.t.T[:, _vertex_permutation(kind)], dtype=np.int64)
            x = np.ascontiguousarray(sk.p.T, dtype=np.float64)
        else:
            cells, x = np.zeros((0, nv), np.int64), np.zeros((0, d), np.float64)
        domain = ufl.Mesh(ufl.VectorElement("Lagrange", _UFL_CELL[kind], 1))
        self.dmesh = msh = dmesh.create_mesh(self.comm, cells, x, domain)
        topo = msh.topology
        topo.create_connectivity(d - 1, d)
        cmap = topo.index_map(d)
        self._n_owned_cells = cmap.size_local
        n_cells = cmap.size_local + cmap.num_ghosts
        centroids = dmesh.compute_midpoints(msh, d, np.arange(n_cells, dtype=np.int32))[:, :d]
        self._cell_element, ok = _match(sk.p[:, sk.t].mean(axis=1).T, centroids, tol)
        if not ok.all():
            raise RuntimeError("DolfinxSolid: dolfinx cells do not match the SolidMesh elements")

    def _build_space(self, order: int, tol: float) -> None:
        """The P_order vector space, the map from its DoF blocks to the SolidMesh nodes, and
        the displacement Function."""
        d = self.dim
        self.V = V = fem.VectorFunctionSpace(self.dmesh, ("Lagrange", order))
        self._n_owned = V.dofmap.index_map.size_local
        dofx = V.tabulate_dof_coordinates()[:, :d]
        self._block_node, ok = _match(self.X, dofx, tol)
        if not ok.all():
            raise RuntimeError("DolfinxSolid: dolfinx DoF points do not match the SolidMesh nodes")
        self._owned_node = self._block_node[: self._n_owned]
        self._u = fem.Function(V)

    def _tag_boundary_parts(self, mesh, used: Sequence[str], tol: float) -> dict[str, tuple[int, ...]]:
        """One meshtags (``self._facet_tags``) for the boundary parts ``used``, a tag per
        distinct set of parts; sets ``self._part_facets`` (each part's local dolfinx facets)
        and returns each part's tags (empty for an empty part)."""
        msh, sk = self.dmesh, mesh.mesh
        d = self.dim
        fdim = d - 1
        fmap = msh.topology.index_map(fdim)
        nf = fmap.size_local + fmap.num_ghosts
        part_ids: dict[str, tuple[int, ...]] = {p: () for p in used}
        facet_indices = np.zeros(0, np.int32)
        facet_values = np.zeros(0, np.int32)
        part_facets: dict[str, np.ndarray] = {}
        if used:
            all_f = np.unique(np.concatenate([mesh.boundaries[p] for p in used]))
            interior = [p for p in used if np.any(sk.f2t[1, mesh.boundaries[p]] >= 0)]
            if interior:
                raise ValueError(f"DolfinxSolid: boundary part(s) {', '.join(interior)} contain interior facets; only exterior facets are supported")
            masks = np.zeros(all_f.size, np.int64)
            for k, p in enumerate(used):
                masks[np.isin(all_f, mesh.boundaries[p])] |= 1 << k
            uniq, tag_of = np.unique(masks, return_inverse=True)
            for k, p in enumerate(used):
                part_ids[p] = tuple(int(t) + 1 for t, m in enumerate(uniq) if m & (1 << k))
            mids = dmesh.compute_midpoints(msh, fdim, np.arange(nf, dtype=np.int32))[:, :d]
            idx, ok = _match(sk.p[:, sk.facets[:, all_f]].mean(axis=1).T, mids, tol)
            facet_indices = np.flatnonzero(ok).astype(np.int32)
            facet_values = (tag_of[idx[ok]] + 1).astype(np.int32)
            for k, p in enumerate(used):
                part_facets[p] = facet_indices[(uniq[facet_values - 1] & (1 << k)) != 0]
        self._facet_tags = dmesh.meshtags(msh, fdim, facet_indices, facet_values)
        self._part_facets = part_facets
        return part_ids

    def _build_forms(
        self,
        material,
        fibres: Mapping[str, FloatArray],
        tethers: Mapping[str, float],
        pressures: Sequence[str],
        part_ids: Mapping[str, tuple[int, ...]],
        penalty: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]] | None,
        kind: str,
        active: str | None = None,
        order: int = 1,
        tol: float = 0.0,
    ) -> None:
        """The force form ``b`` (kept in UFL for the tangent), the stored energy, the volume
        ``int J dX`` and ``J`` at the quadrature points of a ``kind`` cell: the material's
        stress, the active stress along the fibre ``active``, then the mean-dilatation penalty,
        the tethers and the follower pressures."""
        msh = self.dmesh
        md = {"quadrature_degree": self.intorder}
        dx = ufl.Measure("dx", domain=msh, metadata=md)
        ds = ufl.Measure("ds", domain=msh, subdomain_data=self._facet_tags, metadata=md)
        u, v = self._u, ufl.TestFunction(self.V)
        F = ufl.variable(ufl.Identity(self.dim) + ufl.grad(u))
        J = ufl.det(F)
        self._qp = basix.make_quadrature(_BASIX_CELL[kind], self.intorder)[0]  # the forms' points on the reference cell
        self._quadrature_space: tuple | None = None  # for fibres given as functions (_quadrature_fibre)
        fib = {name: self._fibre_field(name, value) for name, value in fibres.items()}
        b, energy = self._material_terms(material, fib, F, v, dx)
        self._active = None  # the active tension, a P_k Function, and its DoFs' nodes
        if active is not None:
            S = fem.FunctionSpace(msh, ("Lagrange", order))
            nodes, ok = _match(self.X, S.tabulate_dof_coordinates()[:, : self.dim], tol)
            if not ok.all():
                raise RuntimeError("DolfinxSolid: the scalar DoF points do not match the SolidMesh nodes")
            T = fem.Function(S)
            self._active = (T, nodes)
            f = fib[active]
            Ff = ufl.dot(F, f)
            b = b - ufl.inner(T * ufl.outer(Ff, f), ufl.grad(v)) * dx
            energy = energy + T / 2 * (ufl.dot(Ff, Ff) - 1) * dx
        if self.volumetric is not None:
            b, energy = self._mean_dilatation_terms(b, energy, F, J, v, dx, penalty)
        b, energy = self._tether_terms(b, energy, tethers, part_ids, u, v, ds)
        b = self._pressure_terms(b, pressures, part_ids, F, J, v, ds)
        self._b_ufl = b
        self._energy_form = fem.form(energy)
        self._b_form = fem.form(b)
        self._b_vec = fpetsc.create_vector(self._b_form)
        self._J_form = fem.form(J * dx)
        self._J_expr = fem.Expression(J, self._qp)

    def _material_terms(self, material, fib: Mapping[str, Any], F, v, dx):
        """The material's force ``-int P : grad v dX`` with ``P = d psi / d F`` and its stored
        energy ``int psi dX`` (no follower-pressure part), ``fib`` the fibres' UFL fields; for
        materials by subdomain (:class:`afsi.materials.BySubdomain`) the sum of each part's over
        its cells (a cell tag per part)."""
        if not hasattr(material, "parts"):
            return self._one_material(material, fib, F, v, dx)
        d = self.dim
        tag_of_element = np.zeros(material.nelements, np.int32)
        for k, (_, elements, _) in enumerate(material.parts):
            tag_of_element[elements] = k + 1
        cells = np.arange(self._cell_element.size, dtype=np.int32)
        tags = dmesh.meshtags(self.dmesh, d, cells, tag_of_element[self._cell_element])
        dx_tagged = ufl.Measure("dx", domain=self.dmesh, subdomain_data=tags, metadata=dx.metadata())
        b = energy = None
        for k, (_, _, m) in enumerate(material.parts):
            bk, ek = self._one_material(m, fib, F, v, dx_tagged(k + 1))
            b, energy = (bk, ek) if b is None else (b + bk, energy + ek)
        return b, energy

    def _one_material(self, material, fib, F, v, dx):
        params = {
            k: (fem.Constant(self.dmesh, PETSc.ScalarType(val)) if isinstance(val, (int, float)) and not isinstance(val, bool) else val)
            for k, val in material.params.items()
        }
        psi = material.psi(F, params, fib, ufl)
        P = ufl.diff(psi, F)
        return -ufl.inner(P, ufl.grad(v)) * dx, psi * dx

    def _mean_dilatation_terms(self, b, energy, F, J, v, dx, penalty):
        """Add the volumetric penalty ``U(Jbar)`` of the per-cell mean dilatation ``Jbar`` (a
        DG0 Function updated by :meth:`_update`) to the force and the energy; sets up Jbar's
        form, the cell volumes and ``G`` for the tangent."""
        msh = self.dmesh
        Q0 = fem.FunctionSpace(msh, ("DG", 0))
        w = ufl.TestFunction(Q0)
        self._Jbar = fem.Function(Q0)
        self._Jbar.x.array[:] = 1.0
        self._Jbar_form = fem.form(J * w * dx)
        self._Jbar_vec = fpetsc.create_vector(self._Jbar_form)
        vol = fpetsc.assemble_vector(fem.form(w * dx))
        vol.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self._cell_volume = vol.array.copy()
        Jb = ufl.variable(self._Jbar)
        U = materials.volumetric(Jb, self.volumetric["kappa"], self.volumetric["penalty"], ufl)
        self._penalty = penalty  # J -> (U, U', U''): U'' for the tangent
        g = J * ufl.inner(ufl.inv(F).T, ufl.grad(v))  # V_e dJbar/du, per cell
        # for the tangent: G[A, e] = int_e J F^-T : grad phi_A (a DG0 trial function)
        self._G_ufl = ufl.TrialFunction(Q0) * g * dx
        return b - ufl.diff(U, Jb) * g * dx, energy + U * dx

    @staticmethod
    def _tether_terms(b, energy, tethers: Mapping[str, float], part_ids, u, v, ds):
        """Add the tethers' springs ``-beta int u . v dA`` and energies ``beta/2 int |u|^2 dA``
        (nothing for an empty part)."""
        for part, beta in tethers.items():
            if not part_ids[part]:  # an empty part
                continue
            b = b - beta * ufl.inner(u, v) * ds(part_ids[part])
            energy = energy + beta / 2 * ufl.inner(u, u) * ds(part_ids[part])
        return b, energy

    def _pressure_terms(self, b, pressures: Sequence[str], part_ids, F, J, v, ds):
        """Add the follower pressures ``-p int J F^-T N . v dA``, one Constant per part
        (``self._pressures``, set by :meth:`_update`; none in the form for an empty part)."""
        N = ufl.FacetNormal(self.dmesh)
        self._pressures: dict[str, fem.Constant] = {}
        for part in pressures:
            pc = self._pressures[part] = fem.Constant(self.dmesh, PETSc.ScalarType(0.0))
            if not part_ids[part]:
                continue
            b = b - pc * J * ufl.inner(ufl.dot(ufl.inv(F).T, N), v) * ds(part_ids[part])
        return b

    def _fibre_field(self, name: str, a):
        """The UFL field of a fibre direction (shapes already checked): a Constant, a P_k
        Function (per node), a DG0 Function (per cell) or, for a function of the position, a
        Function of the quadrature element at the forms' points; of unit length at the points."""
        d, msh = self.dim, self.dmesh
        if callable(a):
            return self._quadrature_fibre(a)
        if a.shape == (d,):
            return fem.Constant(msh, PETSc.ScalarType(a / np.linalg.norm(a)))
        if a.shape == (self.n_nodes, d):
            f = fem.Function(self.V)
            f.x.array[:] = a[self._block_node].ravel()
        else:
            W = fem.VectorFunctionSpace(msh, ("DG", 0))
            f = fem.Function(W)
            unit = a / np.linalg.norm(a, axis=1, keepdims=True)
            n_cells = len(self._cell_element)
            dofs = np.asarray(W.dofmap.list.array, dtype=np.int64).reshape(-1)[:n_cells]
            vals = f.x.array.reshape(-1, d)
            vals[dofs] = unit[self._cell_element]
            return f
        return f / ufl.sqrt(ufl.dot(f, f))

    def _quadrature_fibre(self, g):
        """A unit direction ``g(X (d, n)) -> (n, d)`` evaluated at the quadrature points of the
        forms (basix's default rule of degree ``intorder``, as ``dx``), in a Function of the
        quadrature element; every cell, ghosts included."""
        if self._quadrature_space is None:  # the space, its points (d, n) and their DoFs, once
            msh, n_cells, n_q = self.dmesh, len(self._cell_element), len(self._qp)
            Q = fem.FunctionSpace(msh, ufl.VectorElement("Quadrature", msh.ufl_cell(), self.intorder, quad_scheme="default"))
            x = fem.Expression(ufl.SpatialCoordinate(msh), self._qp).eval(np.arange(n_cells, dtype=np.int32))
            points = np.ascontiguousarray(x.reshape(n_cells * n_q, -1)[:, : self.dim].T)
            self._quadrature_space = (Q, points, np.asarray(Q.dofmap.list.array, dtype=np.int64).reshape(-1)[: n_cells * n_q])
        Q, points, dofs = self._quadrature_space
        values = np.asarray(g(points), dtype=float)
        f = fem.Function(Q)
        f.x.array.reshape(-1, self.dim)[dofs] = values / np.linalg.norm(values, axis=1, keepdims=True)
        return f

    # -- state ------------------------------------------------------------------------------

    def _set_displacement(self, u: FloatArray) -> None:
        """Scatter a replicated node-major displacement into the (owned + ghost) Function."""
        self._u.x.array[:] = np.asarray(u, dtype=float).reshape(-1, self.dim)[self._block_node].ravel()

    def _gather(self, vec_owned: FloatArray) -> FloatArray:
        """Owned block values ``(n_owned * dim,)`` -> replicated ``(n_nodes, dim)`` (summed over ranks)."""
        out = np.zeros((self.n_nodes, self.dim))
        out[self._owned_node] = vec_owned.reshape(-1, self.dim)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    def _check_inverted(self, where: str) -> None:
        """``det F > 0`` at every quadrature point of every (owned) cell, on all ranks together."""
        J = self._J_expr.eval(self._owned_cells).reshape(self._n_owned_cells, -1)
        bad = ~(J > 0)
        rows = np.flatnonzero(bad.any(axis=1))
        first = None
        if rows.size:
            elems = self._cell_element[rows]
            r = rows[np.argmin(elems)]
            qi = int(np.flatnonzero(bad[r])[0])
            first = (int(self._cell_element[r]), float(J[r, qi]), qi)
        count = rows.size
        if self.comm.size > 1:
            info = self.comm.allgather((count, first))
            count = sum(c for c, _ in info)
            firsts = [f for _, f in info if f is not None]
            first = min(firsts) if firsts else None
        if count:
            assert first is not None  # (some rank found the element)
            e, j, qi = first
            raise InvertedElementError(
                f"solid: inverted element {e} (J = {j:.3g} at quadrature point {qi}; {count} element(s) in all){' ' + where if where else ''}"
            )

    def _update(self, pressures: Mapping[str, float] | None, where: str) -> None:
        """After the displacement changed: the inversion check, Jbar, the pressure values (left
        as they are without ``pressures``)."""
        self._check_inverted(where)
        if self.volumetric is not None:
            vec = self._Jbar_vec
            with vec.localForm() as loc:
                loc.set(0.0)
            fpetsc.assemble_vector(vec, self._Jbar_form)
            vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            n = len(self._cell_volume)
            self._Jbar.x.array[:n] = vec.array / self._cell_volume
            self._Jbar.x.scatter_forward()
        for part, pc in self._pressures.items():
            if pressures is not None:
                pc.value = pressures[part]
        tension = getattr(pressures, "active", None)
        if self._active is not None and tension is not None:
            T, nodes = self._active
            T.x.array[:] = np.asarray(tension, dtype=float)[nodes]

    def _assemble_force(self) -> PETSc.Vec:
        vec = self._b_vec
        with vec.localForm() as loc:
            loc.set(0.0)
        fpetsc.assemble_vector(vec, self._b_form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return vec

    # -- forces (replicated) ----------------------------------------------------------------

    def force(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, node-major) at displacement ``u``, replicated on every rank."""
        self._set_displacement(u)
        self._update(pressures, where)
        return self._gather(self._assemble_force().array).ravel()

    def tangent(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> sp.csr_matrix:
        """``K = -d b / d u`` with no clamped rows removed, replicated on every rank as a scipy
        matrix on the flat node-major DoFs (as the scikit-fem assembler's): for a coupling that
        solves a small system over the solid's nodes on every rank. Each rank assembles its
        owned rows; they are gathered once per call."""
        _, K_form, _, _, _ = self._newton_setup()
        self._set_displacement(u)
        self._update(pressures, where)
        if self._free_tangent is None:
            self._free_tangent = fpetsc.create_matrix(K_form)
        A = self._free_tangent
        A.zeroEntries()
        fpetsc.assemble_matrix(A, K_form)
        A.assemble()
        if self._G is not None:
            A.axpy(1.0, self._mean_dilatation_tangent([]), structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        indptr, cols, vals = A.getValuesCSR()
        d = self.dim
        node_of_block = self._global_block_nodes()
        local_rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
        rows = self._owned_node[local_rows // d] * d + local_rows % d
        cols = node_of_block[cols // d] * d + cols % d
        if self.comm.size > 1:
            parts = self.comm.allgather((rows, cols, vals))
            rows, cols, vals = (np.concatenate([p[i] for p in parts]) for i in range(3))
        n = self.n_nodes * d
        return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))

    def _global_block_nodes(self) -> IntArray:
        """The SolidMesh node of every global DoF block of the displacement space."""
        if self._block_nodes_global is None:
            start = self.V.dofmap.index_map.local_range[0]
            parts = self.comm.allgather((start, self._owned_node)) if self.comm.size > 1 else [(start, self._owned_node)]
            out = np.zeros(self.n_nodes, dtype=np.int64)
            for first, nodes in parts:
                out[first : first + len(nodes)] = nodes
            self._block_nodes_global = out
        return self._block_nodes_global

    def deformation_gradient(self, u: FloatArray, where: str = ""):
        raise NotImplementedError("solid: the dolfinx assembler has no replicated deformation gradient")

    def volume(self, u: FloatArray) -> float:
        """The current volume (area in 2D), ``int J dX``, over all ranks."""
        self._set_displacement(u)
        self._check_inverted("")
        return float(self.comm.allreduce(fem.assemble_scalar(self._J_form), op=MPI.SUM))

    def energy(self, u: FloatArray, active: FloatArray | None = None) -> float:
        """The stored energy, over all ranks: ``int Psi dX``, the mean-dilatation ``sum_e V_e
        U(Jbar_e)``, the tethers' ``beta/2 int |u|^2 dA`` and the active term at the nodal
        tension ``active`` (no follower-pressure part)."""
        self._set_displacement(u)
        self._update(None, "")
        if self._active is not None:
            T, nodes = self._active
            T.x.array[:] = 0.0 if active is None else np.asarray(active, dtype=float)[nodes]
        return float(self.comm.allreduce(fem.assemble_scalar(self._energy_form), op=MPI.SUM))

    # -- Newton: this rank's owned entries of the distributed displacement ------------------

    def _newton_setup(self):
        if self._newton_data is None:
            V, d = self.V, self.dim
            fdim = d - 1
            facets = (
                np.unique(np.concatenate([self._part_facets[p] for p in self._clamped_parts])).astype(np.int32)
                if self._clamped_parts
                else np.zeros(0, np.int32)
            )
            dofs = fem.locate_dofs_topological(V, fdim, facets)
            bc = fem.dirichletbc(np.zeros(d, dtype=PETSc.ScalarType), dofs, V)
            du = ufl.TrialFunction(V)
            K_form = fem.form(-ufl.derivative(self._b_ufl, self._u, du))
            A = fpetsc.create_matrix(K_form)
            ksp = PETSc.KSP().create(self.comm)
            ksp.setOperators(A)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("lu")
            if PETSc.Sys.hasExternalPackage("mumps"):
                pc.setFactorSolverType("mumps")
            elif self.comm.size > 1:
                pc.setFactorSolverType("superlu_dist")
            x = A.createVecRight()
            G = None
            if self.volumetric is not None:
                G_form = fem.form(self._G_ufl)
                G = (G_form, fpetsc.create_matrix(G_form))
            self._G = G
            self._newton_data = (bc, K_form, A, ksp, x)
        return self._newton_data

    def _mean_dilatation_tangent(self, bcs: Sequence) -> PETSc.Mat:
        """The part of the tangent through Jbar: ``G diag(U''(Jbar_e) / V_e) G^T`` with
        ``G[A, e] = int_e J F^-T : grad phi_A`` (rows of ``bcs`` zero); ``ufl.derivative`` of the
        force form, with Jbar a Function, gives the rest."""
        G_form, G = self._G
        G.zeroEntries()
        fpetsc.assemble_matrix(G, G_form, bcs=list(bcs))
        G.assemble()
        n = len(self._cell_volume)
        d2U = self._penalty(self._Jbar.x.array[:n])[2]
        scale = G.createVecRight()
        scale.array[:] = d2U / self._cell_volume
        Gs = G.copy()
        Gs.diagonalScale(None, scale)
        return Gs.matTransposeMult(G)

    def _owned_u(self) -> FloatArray:
        return self._u.x.array[: self._n_owned * self.dim].copy()

    def _set_owned_u(self, a: FloatArray) -> None:
        self._u.x.array[: self._n_owned * self.dim] = a
        self._u.x.scatter_forward()

    def newton_start(self, u: FloatArray) -> FloatArray:
        """The owned entries of ``u`` with the clamped DoFs zero."""
        bc = self._newton_setup()[0]
        self._set_displacement(u)
        free = fem.Function(self.V)  # 1 on the free DoFs, 0 on the clamped ones
        free.x.array[:] = 1.0
        fpetsc.set_bc(free.vector, [bc])
        x = self._owned_u()
        return x * free.x.array[: x.size]

    def newton_finish(self, x: FloatArray) -> FloatArray:
        """The replicated displacement (flat node-major) of the owned entries ``x``."""
        self._set_owned_u(x)
        return self._gather(x).ravel()

    def free_force(self, x: FloatArray, pressures: Mapping[str, float], where: str) -> FloatArray:
        """The force on the free DoFs (clamped ones zero), owned entries, at ``x``."""
        bc = self._newton_setup()[0]
        self._set_owned_u(x)
        self._update(pressures, where)
        vec = self._assemble_force()
        fpetsc.set_bc(vec, [bc])
        return vec.array.copy()

    def solve_tangent(self, x: FloatArray, pressures: Mapping[str, float], where: str, r: FloatArray) -> FloatArray:
        """``K^-1 r`` with the tangent ``K = -d b / d u`` at ``x`` (clamped rows and columns
        identity) by PETSc LU (MUMPS where available); NaN where the solve failed. The
        volumetric penalty's tangent is exact: ``ufl.derivative`` with Jbar held fixed plus
        ``G diag(U''(Jbar) / V) G^T`` (:meth:`_mean_dilatation_tangent`)."""
        bc, K_form, A, ksp, sol = self._newton_setup()
        self._set_owned_u(x)
        self._update(pressures, where)
        A.zeroEntries()
        fpetsc.assemble_matrix(A, K_form, bcs=[bc])
        A.assemble()
        if self._G is not None:
            A.axpy(1.0, self._mean_dilatation_tangent([bc]), structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        rvec = self._b_vec
        rvec.array[:] = r
        ksp.setOperators(A)
        ksp.solve(rvec, sol)
        du = sol.array.copy()
        if ksp.getConvergedReason() < 0:
            du[:] = np.nan
        return du

    @staticmethod
    def step(x: FloatArray, du: FloatArray, alpha: float) -> FloatArray:
        return x + alpha * du

    def norm(self, a: FloatArray) -> float:
        s = float(a @ a)
        return float(np.sqrt(self.comm.allreduce(s, op=MPI.SUM) if self.comm.size > 1 else s))

    def max_abs(self, a: FloatArray) -> float:
        m = float(np.abs(a).max()) if a.size else 0.0
        return float(self.comm.allreduce(m, op=MPI.MAX) if self.comm.size > 1 else m)

    def all_finite(self, a: FloatArray) -> bool:
        ok = bool(np.all(np.isfinite(a)))
        return bool(self.comm.allreduce(ok, op=MPI.LAND) if self.comm.size > 1 else ok)
