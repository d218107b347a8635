"""scikit-fem back end: the fluid's background box mesh, its Q2 velocity and Q1 pressure spaces.

:class:`BoxFluidSpaces` gives a projection step everything it needs on the structured background
mesh (quadrilaterals in 2D, hexahedra in 3D), with vectors in **lattice order**: a velocity
component is a vector over the ``velocity_grid`` lattice (the Q_k DoF points, C order), a pressure
a vector over the ``pressure_grid`` lattice (the Q1 vertices). That is the order the coupling core
spreads into and interpolates from, so no reordering happens per step.

On the uniform box every operator is a Kronecker product (or a sum of them) of 1D matrices: the
Q_k mass ``M = Mx (x) My (x) Mz``, the stiffness ``K = Kx (x) My (x) Mz + ...``, the divergence
blocks ``B_0 = Dx (x) Ny (x) Nz`` with ``(B_c u)_i = (d u / d x_c, q_i)``. The 1D matrices are
assembled by scikit-fem on a 1D mesh of each axis (``ElementLineP2``/``ElementLineP1``); the
products are applied matrix-free by the core's :class:`afsi.core.KronOperator` (``O(band)`` per
entry and axis), and assembled as SciPy sparse matrices only when a sparse solver asks for them.
The nonlinear convection load is evaluated matrix-free by the core's sum-factorized kernel
(:func:`afsi.core.convection`). Tests check all of them against scikit-fem's own 2D/3D assembly.

What a flow does not use is not built: the stiffness product for inviscid flow (and for fast
diagonalization, which needs none), the 2D/3D scikit-fem bases (point evaluation, output) until
asked for.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import skfem
from skfem.helpers import dot, grad

from afsi import core

__all__ = ["BoxFluidSpaces", "FACES", "SOLVERS", "box_mesh", "lagrange_element", "laplace_form", "mass_form"]

FloatArray = npt.NDArray[np.float64]

FACES: tuple[str, ...] = ("x-", "x+", "y-", "y+", "z-", "z+")
"""Face names: axis letter and the side (``-`` lower, ``+`` upper)."""

SOLVERS: tuple[str, ...] = ("auto", "fastdiag", "direct", "amg")
"""Linear-solver strategies of :meth:`BoxFluidSpaces.helmholtz` (``"auto"``: fast diagonalization)."""


@skfem.BilinearForm
def mass_form(u, v, w):
    """``(u, v)``."""
    return u * v


@skfem.BilinearForm
def laplace_form(u, v, w):
    """``(grad u, grad v)``."""
    return dot(grad(u), grad(v))


@skfem.BilinearForm
def _derivative_form(u, v, w):
    """``(u', v)`` in 1D."""
    return grad(u)[0] * v


def box_mesh(lower: Sequence[float], upper: Sequence[float], cells: Sequence[int]) -> skfem.Mesh:
    """The structured mesh of the box: quadrilaterals in 2D, hexahedra in 3D."""
    axes = [np.linspace(lo, hi, n + 1) for lo, hi, n in zip(lower, upper, cells)]
    return (skfem.MeshQuad if len(cells) == 2 else skfem.MeshHex).init_tensor(*axes)


def lagrange_element(dim: int, order: int) -> skfem.Element:
    """The scalar tensor-product Lagrange element Q_order on quadrilaterals (2D) or hexahedra (3D)."""
    return {(2, 1): skfem.ElementQuad1, (2, 2): skfem.ElementQuad2, (3, 1): skfem.ElementHex1, (3, 2): skfem.ElementHex2}[(dim, order)]()


class _Axis:
    """The 1D matrices of one axis, assembled by scikit-fem, rows and columns in lattice order.

    ``Mv``, ``Kv`` (velocity, Q_k), ``Mp``, ``Kp`` (pressure, Q1), ``N`` and ``D`` (Q1 test, Q_k
    trial: ``(phi_j, psi_i)`` and ``(phi_j', psi_i)``).
    """

    def __init__(self, lo: float, hi: float, cells: int, order: int) -> None:
        mesh = skfem.MeshLine(np.linspace(lo, hi, cells + 1))
        vb = skfem.Basis(mesh, skfem.ElementLineP2() if order == 2 else skfem.ElementLineP1(), intorder=2 * order)
        pb = skfem.Basis(mesh, skfem.ElementLineP1(), intorder=2 * order)
        h = (hi - lo) / cells

        def perm(basis, k):  # lattice index of each scikit-fem DoF -> permutation to lattice order
            lat = np.rint((basis.doflocs[0] - lo) / (h / k)).astype(np.int64)
            if not np.array_equal(np.sort(lat), np.arange(basis.N)):
                raise RuntimeError("fluid box: scikit-fem's 1D DoFs are not the lattice points (a scikit-fem change?)")
            return np.argsort(lat)

        iv, ip = perm(vb, order), perm(pb, 1)
        self.Mv = mass_form.assemble(vb).tocsr()[iv][:, iv]
        self.Kv = laplace_form.assemble(vb).tocsr()[iv][:, iv]
        self.Mp = mass_form.assemble(pb).tocsr()[ip][:, ip]
        self.Kp = laplace_form.assemble(pb).tocsr()[ip][:, ip]
        self.N = mass_form.assemble(vb, pb).tocsr()[ip][:, iv]
        self.D = _derivative_form.assemble(vb, pb).tocsr()[ip][:, iv]


def face_kinds(dirichlet_faces: Sequence[str], axis: str) -> tuple[str, str]:
    """``("dirichlet" | "neumann", same)`` of the lower and upper faces of ``axis`` (x, y or z)."""
    lower, upper = ("dirichlet" if f"{axis}{side}" in dirichlet_faces else "neumann" for side in "-+")
    return lower, upper


def mass_gradient_factors(axes: Sequence[_Axis], kinds: Sequence[tuple[str, str]], alpha: float) -> list[list[FloatArray]]:
    """The dense 1D factors of the velocity mass solve of the pressure gradient, ``alpha M`` on the
    DoFs off the Dirichlet faces: per axis, ``M_a^-1 G_a`` with ``G_a = -D_a^T`` (along the
    component) and ``N_a^T`` (across it), ``M_a`` the axis' free 1D mass (scaled by ``alpha`` on
    the first axis), zero rows on Dirichlet ends. ``M^-1 G_c`` is the Kronecker product of the
    axes' factors, "along" on axis ``c``."""
    factors = []
    for a, (ax, kind) in enumerate(zip(axes, kinds)):
        n = ax.Mv.shape[0]
        free = np.arange(int(kind[0] == "dirichlet"), n - int(kind[1] == "dirichlet"))
        mff = ax.Mv[free][:, free].toarray() * (alpha if a == 0 else 1.0)
        pair = []
        for g1 in ((-ax.D.T).toarray(), ax.N.T.toarray()):
            f = np.zeros(g1.shape)
            f[free] = np.linalg.solve(mff, g1[free])
            pair.append(f)
        factors.append(pair)
    return factors


def _kron_all(factors: Sequence[sp.spmatrix]) -> sp.csr_matrix:
    return functools.reduce(lambda a, b: sp.kron(a, b, format="csr"), factors).tocsr()


class _Helmholtz:
    """Solves ``(alpha M + beta K) x = b`` on the DoFs off the Dirichlet faces, ``x = g`` on them.

    ``pin``: the operator is singular (pure Neumann Poisson); the solution is returned with zero
    mean (fast diagonalization does so itself; the sparse strategies fix one DoF, then shift).
    """

    def __init__(
        self,
        spaces: BoxFluidSpaces,
        space: str,
        alpha: float,
        beta: float,
        dirichlet_faces: Sequence[str],
        strategy: str,
        lift: bool,
        pin: bool = False,
    ) -> None:
        grid = spaces.velocity_grid if space == "velocity" else spaces.pressure_grid
        n = grid.num_nodes
        self.spaces, self.space, self.pin = spaces, space, pin
        self.D: npt.NDArray[np.int64]
        self.A_D: sp.csr_matrix | None
        if lift:
            self.D, self.A_D = spaces.assembled_columns(alpha, beta, dirichlet_faces, space)
        else:
            faces = [spaces.face_dofs(f, space) for f in dirichlet_faces]
            self.D, self.A_D = (np.unique(np.concatenate(faces)) if faces else np.zeros(0, np.int64)), None
        self._alpha, self._beta = alpha, beta
        self._lift: tuple[FloatArray, FloatArray] | None = None  # (g_D, A_D g_D): :meth:`_lifted`
        self._mass_gradient: list[core.KronOperator] | None = None
        if strategy == "fastdiag":
            kinds = [face_kinds(dirichlet_faces, ax) for ax in "xyz"[: spaces.dim]]
            self._fd: core.FastDiagSolver | None = core.FastDiagSolver(grid, kinds, alpha, beta)
            self._sparse = None
            self._kinds = kinds
        else:
            from afsi import solvers

            self._fd = None
            free = np.setdiff1d(np.arange(n), self.D)
            if pin:
                free = free[1:]
            A = spaces.assembled(alpha, beta, space)
            self._sparse = solvers.SparseDirect(A, free) if strategy == "direct" else solvers.AMGCG(A, free)
            if pin:  # (1, phi_i): the zero-mean shift after the pinned solve
                self._mean_weights = (spaces.pressure_mass if space == "pressure" else spaces.mass)(np.ones(n))

    def solve_gradient(self, p: FloatArray) -> FloatArray:
        """``solve(spaces.gradient(p))`` (zero on the Dirichlet faces) for a velocity mass solver.

        By fast diagonalization the operator is a Kronecker product per component,
        ``(M_0^-1 G_0) (x) (M_1^-1 G_1) (x) ...`` with each axis' free 1D mass ``M_a`` and its 1D
        gradient factor ``G_a`` (``-D_a^T`` along the component, ``N_a^T`` across it): dense 1D
        factors applied by matrix products, instead of the gradient's pass and the mass solve's
        gathers, substitutions along every axis and scatters. The same operator, rounded differently.
        """
        if self._fd is None or self.space != "velocity" or self._beta != 0.0:
            return self.solve(self.spaces.gradient(p))
        if self._mass_gradient is None:
            factors = mass_gradient_factors(self.spaces.axes, self._kinds, self._alpha)
            dim = self.spaces.dim
            self._mass_gradient = [core.KronOperator([factors[a][0 if a == c else 1] for a in range(dim)]) for c in range(dim)]
        x = np.empty((len(self._mass_gradient), self._mass_gradient[0].shape[0]))
        for c, op in enumerate(self._mass_gradient):
            op.apply(p, out=x[c])
        return x

    def _lifted(self, gD: FloatArray) -> FloatArray:
        """``A_D g_D``, the Dirichlet values' part of the load, kept while they stay the same (a
        steady inflow's: made once, where each step's sparse product cost an eighth of the solve)."""
        assert self.A_D is not None  # (only with a lift)
        if self._lift is None or not np.array_equal(self._lift[0], gD):
            self._lift = (gD.copy(), (self.A_D @ gD.T).T)
        return self._lift[1]

    def solve(self, b: FloatArray, g: FloatArray | None = None) -> FloatArray:
        """``b``: ``(n,)`` or rows ``(m, n)``; ``g``: the Dirichlet values, same shape (or None: 0)."""
        rhs = b
        if g is not None and self.A_D is not None:
            gD = g[..., self.D]
            if bool(np.any(gD)):
                rhs = b - self._lifted(gD)
        if self._fd is not None:
            x = self._fd.solve(rhs)
        else:
            assert self._sparse is not None  # (one of the two is made)
            x = self._sparse.solve(rhs)
        if self.pin and self._fd is None:
            w = self._mean_weights
            x = x - (x @ w / w.sum())[..., None] if x.ndim == 2 else x - (x @ w) / w.sum()
        if g is not None:
            x[..., self.D] = g[..., self.D]
        return x


class BoxFluidSpaces:
    """Spaces and operators of the fluid on the box ``[lower, upper]`` with ``cells`` cells per axis.

    ``order`` is the velocity order (2 for the paper's Q2/Q1 pair; 1 gives an unstable equal-order
    pair and is for tests of the machinery only). Vectors are in lattice order (module notes);
    velocity fields are arrays ``(dim, n_velocity)``, one row per component.
    """

    SOLVERS = SOLVERS
    AUTO_SOLVER = "fastdiag"
    comm = None  # serial: one process holds the whole box

    def __init__(self, lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], order: int = 2) -> None:
        dim = len(cells)
        if dim not in (2, 3) or len(lower) != dim or len(upper) != dim:
            raise ValueError(f"fluid box: lower, upper and cells must all have length 2 or 3, got {lower}, {upper}, {cells}")
        if order not in (1, 2):
            raise ValueError(f"fluid box: velocity order must be 1 or 2, got {order}")
        self.dim = dim
        self.order = order
        self.lower = tuple(float(v) for v in lower)
        self.upper = tuple(float(v) for v in upper)
        self.cells = tuple(int(n) for n in cells)
        self.velocity_grid = core.Grid(lower, upper, cells, order)
        self.pressure_grid = core.Grid(lower, upper, cells, 1)
        self.axes = [_Axis(lo, hi, n, order) for lo, hi, n in zip(self.lower, self.upper, self.cells)]
        self.n_velocity = self.velocity_grid.num_nodes
        self.n_pressure = self.pressure_grid.num_nodes
        self._face_dofs: dict[tuple[str, str], npt.NDArray[np.int64]] = {}
        self._basis_of_lattice: dict[str, npt.NDArray[np.int64]] = {}

        ax = self.axes
        K = core.KronOperator
        self._mass_v = K([a.Mv for a in ax])
        self._mass_p = K([a.Mp for a in ax])
        self._div = [K([a.D if b == c else a.N for b, a in enumerate(ax)]) for c in range(dim)]
        self._grad = [K([-a.D.T if b == c else a.N.T for b, a in enumerate(ax)]) for c in range(dim)]

    # -- points and orders ------------------------------------------------------------------

    @property
    def velocity_points(self) -> FloatArray:
        """Coordinates ``(dim, n_velocity)`` of the velocity DoFs, lattice order."""
        return self.velocity_grid.node_coordinates().T

    @property
    def pressure_points(self) -> FloatArray:
        """Coordinates ``(dim, n_pressure)`` of the pressure DoFs, lattice order."""
        return self.pressure_grid.node_coordinates().T

    @property
    def faces(self) -> tuple[str, ...]:
        return FACES[: 2 * self.dim]

    def face_dofs(self, face: str, space: str = "velocity") -> npt.NDArray[np.int64]:
        """Lattice indices of the velocity (or ``"pressure"``) DoFs on one face of the box."""
        if face not in self.faces:
            raise ValueError(f"unknown face {face!r}; valid faces: {', '.join(self.faces)}")
        key = (face, space)
        if key not in self._face_dofs:
            g = {"velocity": self.velocity_grid, "pressure": self.pressure_grid}[space]
            a = "xyz".index(face[0])
            idx = np.arange(g.num_nodes).reshape(g.shape)
            dofs = np.ascontiguousarray(np.take(idx, 0 if face[1] == "-" else g.shape[a] - 1, axis=a).ravel())
            dofs.flags.writeable = False
            self._face_dofs[key] = dofs
        return self._face_dofs[key]

    # -- matrix-free operators (lattice vectors; velocity fields (dim, n)) ---------------------

    def mass(self, u: FloatArray) -> FloatArray:
        """Velocity mass ``(u, v)`` of one component ``(n,)`` or of each row of ``(m, n)``."""
        return self._mass_v.apply(u)

    def pressure_mass(self, p: FloatArray) -> FloatArray:
        """Pressure mass ``(p, q)``."""
        return self._mass_p.apply(p)

    @functools.cached_property
    def _stiffness_v(self) -> list[core.KronOperator]:
        return [core.KronOperator([a.Kv if b == c else a.Mv for b, a in enumerate(self.axes)]) for c in range(self.dim)]

    def stiffness(self, u: FloatArray) -> FloatArray:
        """Velocity stiffness ``(grad u, grad v)`` of ``(n,)`` or each row of ``(m, n)`` (built on first use)."""
        ops = self._stiffness_v
        out = ops[0].apply(u)
        for op in ops[1:]:
            out += op.apply(u)
        return out

    def divergence(self, u: FloatArray) -> FloatArray:
        """``(div u, q_i)`` for a velocity field ``(dim, n_velocity)``: ``(n_pressure,)``."""
        out = self._div[0].apply(u[0])
        for c, op in enumerate(self._div[1:], start=1):
            out += op.apply(u[c])
        return out

    def gradient(self, p: FloatArray) -> FloatArray:
        """``-(p, d v / d x_c)`` per component: ``(dim, n_velocity)``; equals ``(grad p, v)`` when the
        boundary term vanishes (p = 0 on traction faces, v = 0 on Dirichlet faces)."""
        return np.stack([op.apply(p) for op in self._grad])

    def convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """Load vectors ``((w . grad) u_c, v)`` for each component c, velocity fields ``(dim, n)``:
        matrix-free in the core (sum factorization, exact Gauss quadrature)."""
        return core.convection(self.velocity_grid, w, u)

    def skew_convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """The convection load in skew-symmetric form, ``1/2 [((w . grad) u_c, v) - ((w . grad) v, u_c)]``
        for each component c: ``u . N = 0`` exactly for any ``w`` (the convection neither makes nor
        takes energy, whatever the discrete divergence of ``w``). Matrix-free in the core, both terms
        with the same quadrature as :meth:`convection`."""
        return core.convection(self.velocity_grid, w, u, skew=True)

    # -- assembled matrices (lattice order), for sparse solvers and tests ------------------------

    def assembled(self, alpha: float, beta: float, space: str = "velocity") -> sp.csr_matrix:
        """``alpha M + beta K`` of the velocity (Q_k) or ``"pressure"`` (Q1) space, sparse, lattice order."""
        v = space == "velocity"
        M = [a.Mv if v else a.Mp for a in self.axes]
        K = [a.Kv if v else a.Kp for a in self.axes]
        out = alpha * _kron_all(M) if alpha else sp.csr_matrix(_kron_all(M).shape)
        if beta:
            for c in range(self.dim):
                out = out + beta * _kron_all([K[b] if b == c else M[b] for b in range(self.dim)])
        return out.tocsr()

    def assembled_columns(
        self, alpha: float, beta: float, dofs_of_faces: Sequence[str], space: str = "velocity"
    ) -> tuple[npt.NDArray[np.int64], sp.csr_matrix]:
        """The DoFs ``D`` of the given faces (sorted) and the columns ``(alpha M + beta K)[:, D]``,
        built face by face from the 1D matrices (never the whole matrix): for lifting Dirichlet data."""
        v = space == "velocity"
        grid = self.velocity_grid if v else self.pressure_grid
        M = [a.Mv if v else a.Mp for a in self.axes]
        K = [a.Kv if v else a.Kp for a in self.axes]
        blocks, ids = [], []
        for face in dofs_of_faces:
            a = "xyz".index(face[0])
            j = 0 if face[1] == "-" else grid.shape[a] - 1
            cols = [m[:, [j]] if b == a else m for b, m in enumerate(M)]
            kcols = [k[:, [j]] if b == a else k for b, k in enumerate(K)]
            blk = alpha * _kron_all(cols) if alpha else sp.csr_matrix((grid.num_nodes, int(np.prod([c.shape[1] for c in cols]))))
            if beta:
                for c in range(self.dim):
                    blk = blk + beta * _kron_all([kcols[b] if b == c else cols[b] for b in range(self.dim)])
            blocks.append(blk.tocsc())
            ids.append(self.face_dofs(face, space))
        if not blocks:
            return np.zeros(0, np.int64), sp.csr_matrix((grid.num_nodes, 0))
        D, first = np.unique(np.concatenate(ids), return_index=True)
        return D, sp.hstack(blocks, format="csc")[:, first].tocsr()

    @property
    def divergence_matrices(self) -> list[sp.csr_matrix]:
        """The sparse ``B_c`` (``n_pressure x n_velocity``), lattice order."""
        return [_kron_all([a.D if b == c else a.N for b, a in enumerate(self.axes)]) for c in range(self.dim)]

    # -- what the back-end-agnostic fluid and coupling use --------------------------------------

    def helmholtz(
        self, space: str, alpha: float, beta: float, dirichlet_faces: Sequence[str], strategy: str, lift: bool, pin: bool = False
    ) -> _Helmholtz:
        """A solver of ``(alpha M + beta K) x = b`` with ``x = g`` on the ``dirichlet_faces``
        (:class:`_Helmholtz`); ``strategy`` one of :data:`SOLVERS` but ``"auto"``."""
        return _Helmholtz(self, space, alpha, beta, dirichlet_faces, strategy, lift, pin)

    def coupling(self, kernel: str, load: str = "mass"):
        """The immersed-boundary coupling of this box with Lagrangian points, by ``kernel``, its
        load vector of the kind ``load``."""
        from afsi.coupling import IBInterpolation

        return IBInterpolation(self, kernel, load)

    def evaluate(self, u: FloatArray, points: FloatArray) -> FloatArray:
        """The velocity field ``u`` ``(dim, n_velocity)`` at ``points`` ``(n, dim)``: ``(n, dim)``."""
        return self.probes(np.asarray(points, dtype=float)) @ np.asarray(u).T

    @staticmethod
    def max_abs(x: FloatArray) -> float:
        """``max |x|`` (the whole box is here; a distributed back end reduces over its ranks), in
        one parallel pass in the core; NaN when a value is NaN."""
        return core.max_abs(x)

    @staticmethod
    def all_finite(x: FloatArray) -> bool:
        return bool(np.isfinite(core.max_abs(x)))

    @staticmethod
    def inner(x: FloatArray, y: FloatArray) -> float:
        """``sum x * y`` over all entries (the whole box is here; a distributed back end sums
        its owned entries over its ranks), e.g. ``inner(u, mass(u))``."""
        return float(np.sum(np.asarray(x) * np.asarray(y)))

    def to_lattice(self, x: FloatArray, space: str = "velocity", root: int | None = None) -> FloatArray:
        """Vectors in lattice order (for output and checkpoints): here they already are (one
        process: ``root`` is this one)."""
        return np.asarray(x, dtype=float)

    def from_lattice(self, x: FloatArray, space: str = "velocity") -> FloatArray:
        return np.array(x, dtype=float)

    # -- scikit-fem's own 2D/3D spaces (point evaluation, output, tests), built on first use ----

    @functools.cached_property
    def mesh(self) -> skfem.Mesh:
        return box_mesh(self.lower, self.upper, self.cells)

    @functools.cached_property
    def vbasis(self) -> skfem.Basis:
        """scikit-fem's Q_k basis on the box (its own DoF order: see :meth:`to_basis_order`)."""
        return skfem.Basis(self.mesh, lagrange_element(self.dim, self.order), intorder=2 * self.order + 2)

    @functools.cached_property
    def pbasis(self) -> skfem.Basis:
        return skfem.Basis(self.mesh, lagrange_element(self.dim, 1), intorder=2 * self.order + 2)

    def _perm(self, space: str) -> npt.NDArray[np.int64]:
        """``i`` such that lattice node ``l`` is the scikit-fem basis DoF ``i[l]``."""
        if space not in self._basis_of_lattice:
            basis, grid = (self.vbasis, self.velocity_grid) if space == "velocity" else (self.pbasis, self.pressure_grid)
            self._basis_of_lattice[space] = np.argsort(grid.locate(basis.doflocs.T))
        return self._basis_of_lattice[space]

    def to_basis_order(self, x: FloatArray, space: str = "velocity") -> FloatArray:
        """Lattice vectors ``(..., n)`` in :attr:`vbasis` (or ``"pressure"``: :attr:`pbasis`) DoF order."""
        x = np.asarray(x, dtype=float)
        out = np.empty_like(x)
        out[..., self._perm(space)] = x
        return out

    def from_basis_order(self, x: FloatArray, space: str = "velocity") -> FloatArray:
        """The inverse of :meth:`to_basis_order`."""
        return np.asarray(x, dtype=float)[..., self._perm(space)]

    def probes(self, points: FloatArray) -> sp.csr_matrix:
        """Sparse ``(n_points, n_velocity)`` point evaluation of lattice-ordered velocity components
        at ``points`` ``(n, dim)``."""
        P = self.vbasis.probes(np.asarray(points, dtype=float).T).tocsc()
        return P[:, self._perm("velocity")].tocsr()
