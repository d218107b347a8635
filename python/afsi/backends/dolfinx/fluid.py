"""dolfinx back end: the fluid's background box mesh, its Q_k velocity and Q1 pressure spaces.

:class:`DolfinxFluidSpaces` is the dolfinx (0.5) counterpart of
:class:`afsi.backends.skfem.BoxFluidSpaces`: the same discrete operators (UFL forms with exact
quadrature on the affine box cells, assembled once into PETSc matrices; convection assembled per
call), PETSc Krylov or direct solvers, and MPI: the work and memory split over the ranks by
dolfinx's partition of the box mesh.

It is the dolfinx back end's fluid for ``fluid.kernels = "assembled"``, an implementation of the box
spaces independent of the lattice kernels (UFL forms compiled by FFCx, PETSc's solvers): the tests
check the lattice kernels and fast diagonalization against it, and it is the path to PETSc's
solvers. On one process its step costs 11x (the 2D valve channel) to 42x (a 32^3 box)
scikit-fem's (benches/fluid_step.py --backends), so the back end's default fluid is
:class:`afsi.backends.lattice.SlabFluidSpaces` (``"lattice"``: the box's tensor-product kernels
on a lattice split in slabs over the ranks).

Layout: a velocity component or a pressure is a numpy array over this rank's **local DoFs** of the
scalar space ``V`` (Q_k) or ``Q`` (Q1), dolfinx's local order: the owned DoFs first
(``n_owned_*``), then the ghosts; a velocity field is ``(dim, n_velocity)``. Inputs must be
consistent (ghost entries equal to their owners'); every output is ghost-updated. Operators,
solves and reductions (:meth:`~DolfinxFluidSpaces.max_abs`, :meth:`~DolfinxFluidSpaces.evaluate`,
:meth:`~DolfinxFluidSpaces.to_lattice`) are collective: call them on every rank. The immersed-
boundary coupling (:meth:`~DolfinxFluidSpaces.coupling`) keeps the Eulerian data on their ranks
(:class:`afsi.coupling.DistributedIBInterpolation`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import ufl
from dolfinx import fem, geometry
from dolfinx import mesh as dmesh
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from afsi import core
from afsi.coupling import DistributedIBInterpolation

__all__ = ["DolfinxFluidSpaces", "DolfinxHelmholtz", "FACES", "KERNELS", "SOLVERS"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

FACES: tuple[str, ...] = ("x-", "x+", "y-", "y+", "z-", "z+")
"""Face names: axis letter and the side (``-`` lower, ``+`` upper), as scikit-fem's."""

SOLVERS: tuple[str, ...] = ("auto", "cg", "amg", "direct")
"""Linear-solver strategies of :meth:`DolfinxFluidSpaces.helmholtz`: ``"cg"`` (CG, Jacobi
preconditioner), ``"amg"`` (CG, hypre BoomerAMG, else GAMG), ``"direct"`` (LU, MUMPS when PETSc
has it), ``"auto"`` (per system: ``"cg"`` for mass-dominated ones, ``alpha M + beta K`` with
``beta <= alpha h^2``; ``"amg"`` for the others when hypre is there, else ``"cg"``)."""

KERNELS: tuple[str, ...] = ("lattice", "assembled")
"""The dolfinx back end's two fluids (the scene's ``fluid.kernels``): ``"lattice"`` (the default,
:class:`afsi.backends.lattice.SlabFluidSpaces`: the box's tensor-product kernels and fast
diagonalization on a lattice split in slabs over the ranks) and ``"assembled"``
(:class:`DolfinxFluidSpaces`: UFL forms in distributed PETSc matrices, Krylov solves)."""

RTOL = 1e-13
"""Relative residual tolerance of the Krylov solves (the two back ends agree to it)."""


def _rows(x: npt.ArrayLike, n: int, name: str) -> tuple[FloatArray, bool]:
    """``x`` as rows ``(m, n)`` and whether it was one vector ``(n,)``."""
    a = np.asarray(x, dtype=float)
    one = a.ndim == 1
    a2 = a.reshape(1, -1) if one else a
    if a2.ndim != 2 or a2.shape[1] != n:
        raise ValueError(f"{name} must have shape ({n},) or (m, {n}), got shape {a.shape}")
    return a2, one


def _has_pc(kind: str) -> bool:
    try:
        pc = PETSc.PC().create(PETSc.COMM_SELF)
        pc.setType(kind)
        pc.destroy()
        return True
    except PETSc.Error:
        return False


_AUTO = "amg" if _has_pc("hypre") else "cg"


class _Space:
    """One scalar space (V or Q): its DoF layout, coordinates and lattice map."""

    def __init__(self, V: fem.FunctionSpace, grid: core.Grid, dim: int) -> None:
        self.V, self.grid = V, grid
        imap = V.dofmap.index_map
        self.n_owned = imap.size_local
        self.n = imap.size_local + imap.num_ghosts
        self.points = np.ascontiguousarray(V.tabulate_dof_coordinates()[: self.n, :dim].T)
        self.lattice = grid.locate(self.points.T)  # lattice index of each local DoF
        self.work = fem.Function(V)  # scratch for mat-vecs
        self.out = fem.Function(V)
        self.comm: MPI.Comm = V.mesh.comm
        owned = np.ascontiguousarray(self.lattice[: self.n_owned], dtype=np.int64)
        self._counts = np.array(self.comm.allgather(self.n_owned), dtype=np.int64)
        if int(self._counts.sum()) != grid.num_nodes:
            raise RuntimeError(f"the ranks own {int(self._counts.sum())} DoFs of a lattice of {grid.num_nodes} nodes")
        if self.comm.size == 1:
            everyone = owned
        else:
            everyone = np.empty(grid.num_nodes, dtype=np.int64)
            self.comm.Allgatherv(owned, [everyone, self._counts])
        # the lattice from every rank's owned entries, in rank order: lattice[order] = gathered
        self._order = np.argsort(everyone)
        self._recv = np.empty(grid.num_nodes) if self.comm.size > 1 else None

    def gather(self, x: FloatArray, root: int | None = None) -> FloatArray:
        """Rows ``(m, n)`` of local consistent arrays as the rows ``(m, num_nodes)`` of the whole
        lattice, the same on every rank (collective), or on ``root`` alone (elsewhere ``(m, 0)``)."""
        if root is not None and self._recv is not None and self.comm.rank != root:
            for k in range(x.shape[0]):
                self.comm.Gatherv(np.ascontiguousarray(x[k, : self.n_owned]), None, root=root)
            return np.empty((x.shape[0], 0))
        out = np.empty((x.shape[0], self.grid.num_nodes))
        for k in range(x.shape[0]):
            if self._recv is None:
                np.take(x[k], self._order, out=out[k])
            elif root is not None:
                self.comm.Gatherv(np.ascontiguousarray(x[k, : self.n_owned]), [self._recv, self._counts], root=root)
                np.take(self._recv, self._order, out=out[k])
            else:
                self.comm.Allgatherv(np.ascontiguousarray(x[k, : self.n_owned]), [self._recv, self._counts])
                np.take(self._recv, self._order, out=out[k])
        return out

    def result(self, vec: PETSc.Vec, f: fem.Function) -> FloatArray:
        vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return f.x.array.copy()


class DolfinxHelmholtz:
    """Solves ``(alpha M + beta K) x = b`` on the DoFs off the Dirichlet faces, ``x = g`` on them
    (built by :meth:`DolfinxFluidSpaces.helmholtz`; see there)."""

    def __init__(
        self,
        spaces: DolfinxFluidSpaces,
        space: str,
        alpha: float,
        beta: float,
        dirichlet_faces: Sequence[str],
        strategy: str,
        lift: bool,
        pin: bool = False,
    ) -> None:
        if strategy not in SOLVERS:
            raise ValueError(f"unknown solver {strategy!r}; valid for the assembled dolfinx fluid: {', '.join(SOLVERS)}")
        if strategy == "auto":
            # A mass-dominated system (alpha M + beta K with beta <= alpha h^2, h the smallest
            # lattice spacing: the momentum and mass solves of a time step) is well conditioned
            # after diagonal scaling, and Jacobi-CG beats AMG-CG there (its cycles cost more than
            # the iterations they save); Poisson-like systems get AMG.
            h = min(spaces._space(space).grid.spacing)
            strategy = "cg" if alpha > 0 and beta <= alpha * h * h else _AUTO
        sp = spaces._space(space)
        self.spaces, self.space, self.strategy, self.pin = spaces, space, strategy, bool(pin)
        self._sp = sp
        comm = spaces.comm
        faces = list(dirichlet_faces)
        D = np.unique(np.concatenate([spaces.face_dofs(f, space) for f in faces])) if faces else np.zeros(0, np.int64)
        self.D = D
        pinned = np.zeros(0, np.int64)
        if pin and strategy == "direct":  # LU needs a regular matrix: fix the DoF of global index 0
            glob = sp.V.dofmap.index_map.local_to_global(np.arange(sp.n, dtype=np.int32))
            pinned = np.flatnonzero(np.asarray(glob) == 0).astype(np.int64)
        self._pinned = pinned
        form = spaces._helmholtz_form(space, alpha, beta)
        zero = PETSc.ScalarType(0.0)
        bc_dofs = np.union1d(D, pinned).astype(np.int32)
        self._bc = fem.dirichletbc(zero, bc_dofs, sp.V)
        self.A = fem_petsc.assemble_matrix(form, bcs=[self._bc])
        self.A.assemble()
        self._A_full: PETSc.Mat | None = None
        if lift and D.size:
            self._A_full = fem_petsc.assemble_matrix(form)
            self._A_full.assemble()
        if pin:
            self._weights = spaces._mass_of(space, np.ones(sp.n))  # (1, phi_i)
            self._wsum = spaces._sum_owned(self._weights, space)
            if strategy != "direct":
                self._nullspace = PETSc.NullSpace().create(constant=True, comm=comm)
                self.A.setNullSpace(self._nullspace)
        ksp = PETSc.KSP().create(comm)
        ksp.setOperators(self.A)
        pc = ksp.getPC()
        if strategy == "direct":
            ksp.setType("preonly")
            pc.setType("lu")
            if PETSc.Sys.hasExternalPackage("mumps"):
                pc.setFactorSolverType("mumps")
            elif comm.size > 1 and PETSc.Sys.hasExternalPackage("superlu_dist"):
                pc.setFactorSolverType("superlu_dist")
        else:
            ksp.setType("cg")
            ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
            ksp.setTolerances(rtol=RTOL, atol=1e-300, max_it=100000)
            # Each row's previous solution is the start (a time step changes it little); the
            # test stays relative to |b|, so the accuracy is the same as from zero.
            ksp.setInitialGuessNonzero(True)
            if strategy == "amg" and _has_pc("hypre"):
                pc.setType("hypre")
                pc.setHYPREType("boomeramg")
            elif strategy == "amg":
                pc.setType("gamg")
            else:
                pc.setType("jacobi")
        ksp.setUp()
        self.ksp = ksp
        self._x = fem.Function(sp.V)
        self._b = fem.Function(sp.V)
        self._g = fem.Function(sp.V)
        self._r = fem.Function(sp.V)
        self._previous: dict[int, FloatArray] = {}  # row -> its last solution (Krylov start)

    def solve(self, b: FloatArray, g: FloatArray | None = None) -> FloatArray:
        """``b``: load vector ``(n,)`` or rows ``(m, n)`` (local, consistent; ignored on the
        Dirichlet DoFs); ``g``: the Dirichlet values, same shape (or None: 0). Lifted when built
        with ``lift``: the right-hand side is ``b - A[:, D] g_D``."""
        sp, D = self._sp, self.D
        bb, one = _rows(b, sp.n, "b")
        gg = None if g is None else _rows(g, sp.n, "g")[0]
        if gg is not None and gg.shape[0] != bb.shape[0]:
            raise ValueError(f"g must have the shape of b, got {np.shape(np.asarray(g))} and {np.shape(b)}")
        out = np.empty_like(bb)
        for k in range(bb.shape[0]):
            rhs = bb[k].copy()
            if self.pin:  # make the singular system consistent: remove the part along (1, phi_i)
                rhs -= self.spaces._sum_owned(rhs, self.space) / self._wsum * self._weights
            if gg is not None and self._A_full is not None and self.spaces._any(gg[k, D]):
                self._g.x.array[:] = 0.0
                self._g.x.array[D] = gg[k, D]
                self._A_full.mult(self._g.vector, self._r.vector)
                self._r.x.scatter_forward()
                rhs -= self._r.x.array
            rhs[D] = 0.0 if gg is None else gg[k, D]
            rhs[self._pinned] = 0.0
            self._b.x.array[:] = rhs
            start = self._previous.get(k)
            self._x.x.array[:] = 0.0 if start is None or self.strategy == "direct" else start
            self.ksp.solve(self._b.vector, self._x.vector)
            reason = self.ksp.getConvergedReason()
            if reason <= 0:
                raise RuntimeError(
                    f"dolfinx {self.strategy} solve of the {self.space} system did not converge "
                    f"(PETSc reason {reason}, {self.ksp.getIterationNumber()} iterations, "
                    f"residual {self.ksp.getResidualNorm():.3e})"
                )
            self._x.x.scatter_forward()
            x = self._x.x.array.copy()
            if self.pin:
                x -= self.spaces._sum_owned(x * self._weights, self.space) / self._wsum
            if gg is not None:
                x[D] = gg[k, D]
            out[k] = x
            self._previous[k] = self._x.x.array.copy()
        return out[0] if one else out


class DolfinxFluidSpaces:
    """Spaces and operators of the fluid on the box ``[lower, upper]`` with ``cells`` cells per
    axis, velocity order ``order``, distributed over ``comm`` (default ``MPI.COMM_WORLD``).

    Vectors are local DoF arrays (module notes); the operators equal those of
    :class:`afsi.backends.skfem.BoxFluidSpaces` after reordering by DoF coordinates.
    """

    SOLVERS = SOLVERS
    AUTO_SOLVER = "auto"  # chosen per system (see SOLVERS)
    kernels = "assembled"

    def __init__(
        self,
        lower: Sequence[float],
        upper: Sequence[float],
        cells: Sequence[int],
        order: int = 2,
        comm: MPI.Comm | None = None,
    ) -> None:
        dim = len(cells)
        if dim not in (2, 3) or len(lower) != dim or len(upper) != dim:
            raise ValueError(f"fluid box: lower, upper and cells must all have length 2 or 3, got {lower}, {upper}, {cells}")
        if order not in (1, 2):
            raise ValueError(f"fluid box: velocity order must be 1 or 2, got {order}")
        self.dim, self.order = dim, int(order)
        self.lower = tuple(float(v) for v in lower)
        self.upper = tuple(float(v) for v in upper)
        self.cells = tuple(int(n) for n in cells)
        self.comm: MPI.Comm = MPI.COMM_WORLD if comm is None else comm
        self.velocity_grid = core.Grid(self.lower, self.upper, self.cells, order)
        self.pressure_grid = core.Grid(self.lower, self.upper, self.cells, 1)
        if dim == 2:
            self.mesh = dmesh.create_rectangle(
                self.comm, [np.array(self.lower), np.array(self.upper)], list(self.cells), cell_type=dmesh.CellType.quadrilateral
            )
        else:
            self.mesh = dmesh.create_box(
                self.comm, [np.array(self.lower), np.array(self.upper)], list(self.cells), cell_type=dmesh.CellType.hexahedron
            )
        self.V = fem.FunctionSpace(self.mesh, ("Lagrange", self.order))
        self.Q = fem.FunctionSpace(self.mesh, ("Lagrange", 1))
        self._v = _Space(self.V, self.velocity_grid, dim)
        self._q = _Space(self.Q, self.pressure_grid, dim)
        self.n_velocity, self.n_owned_velocity = self._v.n, self._v.n_owned
        self.n_pressure, self.n_owned_pressure = self._q.n, self._q.n_owned
        self.velocity_points: FloatArray = self._v.points
        self.pressure_points: FloatArray = self._q.points
        self._face_dofs: dict[tuple[str, str], IntArray] = {}
        self._mats: dict[str, PETSc.Mat] = {}
        self._alpha = {s: fem.Constant(self.mesh, PETSc.ScalarType(0.0)) for s in ("velocity", "pressure")}
        self._beta = {s: fem.Constant(self.mesh, PETSc.ScalarType(0.0)) for s in ("velocity", "pressure")}

    # -- layout ---------------------------------------------------------------------------------

    @property
    def faces(self) -> tuple[str, ...]:
        return FACES[: 2 * self.dim]

    def _space(self, space: str) -> _Space:
        if space == "velocity":
            return self._v
        if space == "pressure":
            return self._q
        raise ValueError(f"unknown space {space!r}; valid: velocity, pressure")

    def face_dofs(self, face: str, space: str = "velocity") -> IntArray:
        """Local indices (owned and ghost, sorted) of the velocity (or ``"pressure"``) DoFs on one face."""
        if face not in self.faces:
            raise ValueError(f"unknown face {face!r}; valid faces: {', '.join(self.faces)}")
        key = (face, space)
        if key not in self._face_dofs:
            sp = self._space(space)
            a = "xyz".index(face[0])
            idx = np.unravel_index(sp.lattice, sp.grid.shape)[a]
            dofs = np.flatnonzero(idx == (0 if face[1] == "-" else sp.grid.shape[a] - 1)).astype(np.int64)
            dofs.flags.writeable = False
            self._face_dofs[key] = dofs
        return self._face_dofs[key]

    # -- forms and matrices ---------------------------------------------------------------------

    def _dx(self, degree: int) -> ufl.Measure:
        return ufl.Measure("dx", domain=self.mesh, metadata={"quadrature_degree": int(degree)})

    def _fs(self, space: str) -> fem.FunctionSpace:
        return self._space(space).V

    def _k(self, space: str) -> int:
        return self.order if space == "velocity" else 1

    def _helmholtz_form(self, space: str, alpha: float, beta: float) -> fem.FormMetaClass:
        """``alpha (u, v) + beta (grad u, grad v)``; the constants are set before each assembly."""
        W = self._fs(space)
        u, v = ufl.TrialFunction(W), ufl.TestFunction(W)
        a, b = self._alpha[space], self._beta[space]
        a.value, b.value = float(alpha), float(beta)
        dx = self._dx(2 * self._k(space))
        return fem.form(a * u * v * dx + b * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx)

    def _matrix(self, name: str) -> PETSc.Mat:
        if name not in self._mats:
            k = self.order
            if name in ("mass", "pressure_mass", "stiffness"):
                space = "pressure" if name == "pressure_mass" else "velocity"
                W = self._fs(space)
                u, v = ufl.TrialFunction(W), ufl.TestFunction(W)
                dx = self._dx(2 * self._k(space))
                form = u * v * dx if name != "stiffness" else ufl.inner(ufl.grad(u), ufl.grad(v)) * dx
            else:  # "div0", "div1", ...: (d u / d x_c, q)
                c = int(name[3:])
                u, q = ufl.TrialFunction(self.V), ufl.TestFunction(self.Q)
                form = u.dx(c) * q * self._dx(k + 1)
            A = fem_petsc.assemble_matrix(fem.form(form))
            A.assemble()
            self._mats[name] = A
        return self._mats[name]

    def _apply(self, name: str, x: FloatArray, src: _Space, dst: _Space, transpose: bool = False, scale: float = 1.0) -> FloatArray:
        xx, one = _rows(x, src.n, "x")
        A = self._matrix(name)
        out = np.empty((xx.shape[0], dst.n))
        for k in range(xx.shape[0]):
            src.work.x.array[:] = xx[k]
            (A.multTranspose if transpose else A.mult)(src.work.vector, dst.out.vector)
            out[k] = dst.result(dst.out.vector, dst.out)
        if scale != 1.0:
            out *= scale
        return out[0] if one else out

    # -- operators (local consistent arrays in and out) ------------------------------------------

    def mass(self, u: FloatArray) -> FloatArray:
        """Velocity mass ``(u, v)`` of ``(n_velocity,)`` or of each row of ``(m, n_velocity)``."""
        return self._apply("mass", u, self._v, self._v)

    def pressure_mass(self, p: FloatArray) -> FloatArray:
        """Pressure mass ``(p, q)`` of ``(n_pressure,)`` or rows ``(m, n_pressure)``."""
        return self._apply("pressure_mass", p, self._q, self._q)

    def _mass_of(self, space: str, x: FloatArray) -> FloatArray:
        return self.mass(x) if space == "velocity" else self.pressure_mass(x)

    def stiffness(self, u: FloatArray) -> FloatArray:
        """Velocity stiffness ``(grad u, grad v)`` of ``(n,)`` or rows ``(m, n)``."""
        return self._apply("stiffness", u, self._v, self._v)

    def divergence(self, u: FloatArray) -> FloatArray:
        """``(div u, q_i)`` of a velocity field ``(dim, n_velocity)``: ``(n_pressure,)``."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.dim, self.n_velocity):
            raise ValueError(f"u must have shape {(self.dim, self.n_velocity)}, got {u.shape}")
        out = self._apply("div0", u[0], self._v, self._q)
        for c in range(1, self.dim):
            out = out + self._apply(f"div{c}", u[c], self._v, self._q)
        return out

    def gradient(self, p: FloatArray) -> FloatArray:
        """``-(p, d v_i / d x_c)`` per component (``-B_c^T p``): ``(dim, n_velocity)``."""
        p = np.asarray(p, dtype=float)
        if p.shape != (self.n_pressure,):
            raise ValueError(f"p must have shape ({self.n_pressure},), got {p.shape}")
        return np.stack([self._apply(f"div{c}", p, self._q, self._v, transpose=True, scale=-1.0) for c in range(self.dim)])

    @functools.cached_property
    def _vector_space(self) -> fem.FunctionSpace:
        """The vector Q_k space: one assembly of the convection for all components (its nodes are
        the scalar space's, DoF ``node * dim + c``; checked by their coordinates)."""
        W = fem.VectorFunctionSpace(self.mesh, ("Lagrange", self.order))
        X = W.tabulate_dof_coordinates()
        if X.shape[0] < self.n_velocity or not np.array_equal(X[: self.n_velocity, : self.dim].T, self.velocity_points):
            raise RuntimeError("dolfinx numbered the vector Q_k space's nodes unlike the scalar space's")
        return W

    def _convection_form(self, skew: bool) -> tuple[fem.Function, fem.Function, fem.FormMetaClass, PETSc.Vec]:
        key = "_skew_form" if skew else "_convective_form"
        if key not in self.__dict__:
            W = self._vector_space
            w, u = self.__dict__.setdefault("_convection_coefficients", (fem.Function(W), fem.Function(W)))
            v = ufl.TestFunction(W)
            dx = self._dx(3 * self.order)  # (w . grad) u_c v: degree 3k per axis on the affine cells
            form = ufl.inner(ufl.grad(u) * w, v)
            if skew:
                form = 0.5 * (form - ufl.inner(ufl.grad(v) * w, u))
            compiled = fem.form(form * dx)
            self.__dict__[key] = (w, u, compiled, fem_petsc.create_vector(compiled))
        return self.__dict__[key]

    def convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """Load vectors ``((w . grad) u_c, v_i)`` for each component c: ``(dim, n_velocity)``."""
        return self._convect(w, u, skew=False)

    def skew_convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """The skew-symmetric form ``1/2 [((w . grad) u_c, v_i) - ((w . grad) v_i, u_c)]`` (as the
        scikit-fem spaces'): ``u . N = 0`` for any ``w``."""
        return self._convect(w, u, skew=True)

    def _convect(self, w: FloatArray, u: FloatArray, skew: bool) -> FloatArray:
        shape = (self.dim, self.n_velocity)
        w, u = np.asarray(w, dtype=float), np.asarray(u, dtype=float)
        if w.shape != shape or u.shape != shape:
            raise ValueError(f"w and u must have shape {shape}, got {w.shape} and {u.shape}")
        return self._assemble_convection(self._convection_form(skew), w, u)

    def _assemble_convection(self, parts, w: FloatArray, u: FloatArray) -> FloatArray:
        wf, uf, form, b = parts
        wf.x.array.reshape(-1, self.dim)[:] = w.T
        uf.x.array.reshape(-1, self.dim)[:] = u.T
        with b.localForm() as loc:
            loc.set(0.0)
        fem_petsc.assemble_vector(b, form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with b.localForm() as loc:
            return loc.getArray(readonly=True)[: self.dim * self.n_velocity].reshape(-1, self.dim).T.copy()

    # -- solvers --------------------------------------------------------------------------------

    def helmholtz(
        self, space: str, alpha: float, beta: float, dirichlet_faces: Sequence[str], strategy: str, lift: bool, pin: bool = False
    ) -> DolfinxHelmholtz:
        """A solver of ``(alpha M + beta K) x = b`` on the velocity (or ``"pressure"``) DoFs off the
        ``dirichlet_faces``, ``x = g`` on them (:meth:`DolfinxHelmholtz.solve`).

        ``strategy``: one of :data:`SOLVERS`.
        ``lift``: inhomogeneous Dirichlet data are lifted (``b - A[:, D] g_D``). ``pin``: the
        operator is singular (pure Neumann); the part of ``b`` along ``(1, phi_i)`` is removed
        (as fast diagonalization does) and the solution has zero mean ``sum_i x_i (1, phi_i) = 0``.
        """
        return DolfinxHelmholtz(self, space, alpha, beta, dirichlet_faces, strategy, lift, pin)

    # -- global reductions ----------------------------------------------------------------------

    def _owned(self, x: FloatArray, space: str | None = None) -> FloatArray:
        x = np.asarray(x)
        if space is None:
            n = x.shape[-1]
            space = "velocity" if n == self.n_velocity else "pressure"
            if n not in (self.n_velocity, self.n_pressure):
                raise ValueError(f"expected arrays over {self.n_velocity} velocity or {self.n_pressure} pressure DoFs, got shape {x.shape}")
        return x[..., : self._space(space).n_owned]

    def _sum_owned(self, x: FloatArray, space: str) -> float:
        return float(self.comm.allreduce(float(np.sum(self._owned(x, space))), op=MPI.SUM))

    def _any(self, x: FloatArray) -> bool:
        """Whether ``x`` (any local array) has a nonzero entry on any rank."""
        return bool(self.comm.allreduce(bool(np.any(x)), op=MPI.LOR))

    def max_abs(self, x: FloatArray) -> float:
        """The global ``max |x|`` over the owned entries of a velocity or pressure array."""
        o = self._owned(x)
        return float(self.comm.allreduce(float(np.abs(o).max()) if o.size else 0.0, op=MPI.MAX))

    def all_finite(self, x: FloatArray) -> bool:
        """Whether every entry of ``x`` on every rank is finite."""
        return bool(self.comm.allreduce(bool(np.isfinite(x).all()), op=MPI.LAND))

    def inner(self, x: FloatArray, y: FloatArray) -> float:
        """The global ``sum x * y`` over the owned entries of two velocity (or two pressure)
        arrays of the same shape, e.g. ``inner(u, mass(u))``."""
        return float(self.comm.allreduce(float(np.sum(self._owned(x) * self._owned(y))), op=MPI.SUM))

    # -- point evaluation -----------------------------------------------------------------------

    @functools.cached_property
    def _tree(self) -> geometry.BoundingBoxTree:
        return geometry.BoundingBoxTree(self.mesh, self.mesh.topology.dim)

    def evaluate(self, u: FloatArray, points: FloatArray) -> FloatArray:
        """The velocity field ``u`` ``(dim, n_velocity)`` at ``points`` ``(n, dim)`` (the same on every
        rank): ``(n, dim)`` on every rank. Each point is evaluated by the lowest rank owning a
        cell that contains it."""
        u = np.asarray(u, dtype=float)
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise ValueError(f"points must have shape (n, {self.dim}), got shape {pts.shape}")
        n = pts.shape[0]
        p3 = np.zeros((n, 3))
        p3[:, : self.dim] = pts
        n_cells = self.mesh.topology.index_map(self.mesh.topology.dim).size_local
        cells = np.full(n, -1, dtype=np.int32)
        if n:
            cand = geometry.compute_collisions(self._tree, p3)
            coll = geometry.compute_colliding_cells(self.mesh, cand, p3)
            for i in range(n):
                own = [c for c in coll.links(i) if c < n_cells]
                if own:
                    cells[i] = own[0]
        rank, size = self.comm.rank, self.comm.size
        who = np.where(cells >= 0, rank, size).astype(np.int64)
        self.comm.Allreduce(MPI.IN_PLACE, who, op=MPI.MIN)
        missing = np.flatnonzero(who == size)
        if missing.size:
            i = int(missing[0])
            raise ValueError(f"point {i} at {tuple(pts[i])} is outside the fluid box")
        mine = np.flatnonzero(who == rank)
        out = np.zeros((n, self.dim))
        if mine.size:
            f = self._v.work
            for c in range(self.dim):
                f.x.array[:] = u[c]
                f.x.scatter_forward()
                out[mine, c] = f.eval(p3[mine], cells[mine])[:, 0]
        self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    # -- lattice order (output, checkpoints) ----------------------------------------------------

    def to_lattice(self, x: FloatArray, space: str = "velocity", root: int | None = None) -> FloatArray:
        """A local array ``(n,)`` or rows ``(m, n)`` as the global array in lattice order
        (``(num_nodes,)`` or ``(m, num_nodes)``), the same on every rank (collective); with
        ``root``, on that rank only (the others get rows of no entries)."""
        sp = self._space(space)
        xx, one = _rows(x, sp.n, "x")
        out = sp.gather(xx, root)
        return out[0] if one else out

    def from_lattice(self, x: FloatArray, space: str = "velocity") -> FloatArray:
        """A global lattice-order array ``(num_nodes,)`` or ``(m, num_nodes)`` as the local array."""
        sp = self._space(space)
        xx, one = _rows(x, sp.grid.num_nodes, "x")
        out = np.ascontiguousarray(xx[:, sp.lattice])
        return out[0] if one else out

    # -- coupling -------------------------------------------------------------------------------

    def coupling(self, kernel: str = "ib4", load: str = "mass") -> DistributedIBInterpolation:
        """The immersed-boundary coupling with Lagrangian points on this rank's velocity DoFs, its
        load vector of the kind ``load``."""
        owned = np.arange(self.n_velocity) < self.n_owned_velocity
        return DistributedIBInterpolation(self.velocity_grid, kernel, self.velocity_points.T, owned, comm=self.comm, mass=self.mass, load=load)
