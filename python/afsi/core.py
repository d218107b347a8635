"""The coupling core: background lattice, DoF maps, delta kernels, spreading and interpolation.

Thin Python classes around the native objects of :mod:`afsi._core` (crates/afsi-core):
validation and dtype conversion here, the work in Rust with the GIL released.

Conventions
-----------
* A :class:`Grid` on the box ``[lower, upper]`` with ``cells`` cells per axis and velocity order
  ``k`` has a lattice of ``k * cells + 1`` nodes per axis (the Q_k velocity DoF points), spacing
  ``h / k``. Lattice arrays are ``(num_nodes, ncomp)`` with nodes flat in C order over ``shape``.
* Kernels are 1D functions ``phi(r)`` of the distance in lattice spacings, tensor products in 2D
  and 3D: ``delta_h(x) = prod_a phi(x_a / h_a) / h_a``.
* ``interpolate`` returns ``U_A = sum_i u_i prod_a phi((x_i - X_A)_a / h_a)``; ``spread`` returns
  the density ``f_i = sum_A F_A delta_h(x_i - X_A)``. They are exact adjoints:
  ``(spread(g, k, F, X) * u).sum() * prod(g.spacing) == (F * interpolate(g, k, u, X)).sum()``.
* Near the walls stencils are truncated to the lattice (both directions alike); a point outside
  the closed box is an :class:`~afsi.errors.OutsideBoxError` (a ``ValueError``) naming the point.
  :func:`clip_to_box` is the one wall policy: it takes points within a tolerance of the box onto
  its walls and raises that error for the first point farther out.
* The core's errors are one class per kind (:mod:`afsi.errors`: ``GridError``, ``DofMapError``,
  ``OutsideBoxError``, ``KernelError``, ``ShapeError``, ``SolverError``, all ``CoreError``, a
  ``ValueError``); the core checks what it can, this module only what Python must convert.
* ``threads=None`` uses rayon's global pool (``RAYON_NUM_THREADS``); ``threads=n`` an n-thread
  pool. Results are bitwise identical for any number of threads.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from afsi import _core
from afsi.errors import CoreError, ShapeError, SolverError

__all__ = [
    "DEFAULT_LOCATE_TOL",
    "KERNELS",
    "DofMap",
    "FastDiagSolver",
    "convection",
    "Grid",
    "KronOperator",
    "Plan",
    "SlabFastDiagSolver",
    "SolidAssembly",
    "SymmetricFactor",
    "clip_to_box",
    "combine",
    "max_abs",
    "transpose",
    "pointwise",
    "delta",
    "interpolate",
    "kernel_width",
    "spread",
]

KERNELS: tuple[str, ...] = tuple(_core.KERNELS)
"""Kernel names: ``linear``, ``ib3``, ``ib4`` (Peskin's 4-point, the default), ``ib6``,
``bspline3``, ``bspline4``."""

DEFAULT_LOCATE_TOL: float = _core.DEFAULT_LOCATE_TOL
"""Default tolerance of :meth:`Grid.locate`, in lattice spacings."""

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike | FloatArray


def _floats(a: ArrayLike) -> FloatArray:
    return np.ascontiguousarray(a, dtype=np.float64)  # no copy when already contiguous float64


def _rows(a: ArrayLike, cols: int, name: str) -> FloatArray:
    """A 2D float array (the core checks the column count)."""
    arr = _floats(a)
    if arr.ndim != 2:
        raise ShapeError(f"{name} must have shape (n, {cols}), got shape {arr.shape}")
    return arr


def _count(v: object, name: str, minimum: int = 0) -> int:
    """An integer argument in [minimum, 2**63) (what the native conversion takes), else a
    :class:`CoreError` that names it; the core checks the value itself."""
    try:
        i = operator.index(v)  # type: ignore[arg-type]
    except TypeError:
        raise CoreError(f"{name} must be an integer, got {v!r}") from None
    if not minimum <= i < 2**63:
        raise CoreError(f"{name} must be an integer >= {minimum}, got {i}")
    return i


def _threads(threads: int | None) -> int | None:
    return None if threads is None else _count(threads, "threads")


def _values(a: ArrayLike, rows: int, name: str) -> tuple[FloatArray, bool]:
    """Values as (rows, k); a 1D array is one component (returned as 1D again). The core checks
    the number of rows."""
    arr = _floats(a)
    scalar = arr.ndim == 1
    if scalar:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise ShapeError(f"{name} must have shape ({rows},) or ({rows}, k), got shape {np.shape(a)}")
    return arr, scalar


class Grid:
    """A uniform box grid in 2D or 3D and the lattice of its velocity DoF points.

    >>> g = Grid(lower=(0.0, 0.0), upper=(1.0, 1.0), cells=(16, 16), order=2)
    >>> g.shape
    (33, 33)
    """

    __slots__ = ("_native",)

    def __init__(self, lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], order: int = 2) -> None:
        cells_i = [_count(c, "grid: cells") for c in cells]
        self._native = _core.Grid([float(v) for v in lower], [float(v) for v in upper], cells_i, _count(order, "grid: order"))

    @classmethod
    def _wrap(cls, native: _core.Grid) -> Grid:
        g = cls.__new__(cls)
        g._native = native
        return g

    @property
    def dim(self) -> int:
        """Spatial dimension, 2 or 3."""
        return self._native.dim

    @property
    def order(self) -> int:
        """Velocity element order k."""
        return self._native.order

    @property
    def lower(self) -> tuple[float, ...]:
        return self._native.lower

    @property
    def upper(self) -> tuple[float, ...]:
        return self._native.upper

    @property
    def cells(self) -> tuple[int, ...]:
        return self._native.cells

    @property
    def shape(self) -> tuple[int, ...]:
        """Lattice nodes per axis, ``order * cells + 1``."""
        return self._native.shape

    @property
    def spacing(self) -> tuple[float, ...]:
        """Lattice spacing per axis, ``h / order``."""
        return self._native.spacing

    @property
    def num_nodes(self) -> int:
        """Number of lattice nodes, ``prod(shape)``."""
        return self._native.num_nodes

    @property
    def lattice_cell_volume(self) -> float:
        """``prod(spacing)``, the volume (area) of one lattice cell."""
        return self._native.lattice_cell_volume

    def locate(self, coords: ArrayLike, tol: float = DEFAULT_LOCATE_TOL) -> npt.NDArray[np.int64]:
        """Flat lattice index (C order over :attr:`shape`) of each coordinate ``(n, dim)``.

        ``tol`` is in lattice spacings. A coordinate off the lattice or outside the box raises
        :class:`~afsi.errors.DofMapError` naming the DoF (its row) and its coordinates.
        """
        return self._native.locate(_rows(coords, self.dim, "coords"), float(tol))

    def node_coordinates(self) -> FloatArray:
        """Coordinates ``(num_nodes, dim)`` of the lattice nodes, in C order over :attr:`shape`."""
        return self._native.node_coordinates()

    def __repr__(self) -> str:
        return repr(self._native)


def delta(kernel: str, r: ArrayLike) -> float | FloatArray:
    """``phi(r)`` of the 1D kernel, r in lattice spacings, elementwise (a float for a scalar r)."""
    arr = np.asarray(r, dtype=np.float64)
    out = _core.delta(kernel, np.ascontiguousarray(arr).reshape(arr.shape))
    return float(out) if arr.ndim == 0 else out


def kernel_width(kernel: str) -> int:
    """Support width of the kernel in lattice spacings."""
    return _core.kernel_width(kernel)


class Plan:
    """Lagrangian points sorted once, for repeated spreading and interpolation at them.

    Both directions reuse the sort; call :meth:`set_points` when the points move.
    """

    __slots__ = ("_native", "grid")

    def __init__(self, grid: Grid, kernel: str, points: ArrayLike, threads: int | None = None) -> None:
        self.grid = grid
        self._native = _core.Plan(grid._native, kernel, _rows(points, grid.dim, "points"), _threads(threads))

    @property
    def num_points(self) -> int:
        return self._native.num_points

    @property
    def kernel(self) -> str:
        return self._native.kernel

    def order(self) -> npt.NDArray[np.int64]:
        """The sort: entry j is the input index of the j-th point in the plan's order."""
        return self._native.order()

    def set_points(self, points: ArrayLike, threads: int | None = None) -> None:
        """Replaces the points (any number of them) and sorts them, reusing the plan's buffers.

        A time loop whose points move calls this once per step. On error the plan keeps its
        previous points.
        """
        self._native.set_points(_rows(points, self.grid.dim, "points"), _threads(threads))

    def stencils(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """The interpolation weights as rows, one per point in the caller's order: ``(nodes,
        weights)``, each ``(m, width^dim)``, with ``U_A = sum_j weights[A, j] u[nodes[A, j]]``
        (spreading is the transpose over the lattice cell volume). Stencil nodes off the lattice
        (truncation at a wall) have weight 0. For products of the coupling with itself, e.g. the
        kernel overlap :func:`afsi.coupling.overlap`."""
        return self._native.stencils()

    def interpolate(self, u: ArrayLike, threads: int | None = None, out: FloatArray | None = None) -> FloatArray:
        """Lattice values ``(num_nodes, k)`` (or ``(num_nodes,)``) to the points: ``(m, k)`` (or ``(m,)``).

        ``out``, a C-contiguous float64 array of shape ``(m, k)``, receives the result (no allocation).
        """
        arr, scalar = _values(u, self.grid.num_nodes, "u")
        res = self._native.interpolate(arr, _threads(threads), _out(out, (self.num_points, arr.shape[1])))
        if out is not None:
            return out
        return res[:, 0] if scalar else res

    def spread(self, f: ArrayLike, threads: int | None = None, out: FloatArray | None = None) -> FloatArray:
        """Point values ``(m, k)`` (or ``(m,)``) to a lattice density ``(num_nodes, k)`` (or ``(num_nodes,)``).

        ``out``, a C-contiguous float64 array of shape ``(num_nodes, k)``, is overwritten with the
        result (no allocation).
        """
        arr, scalar = _values(f, self.num_points, "F")
        res = self._native.spread(arr, _threads(threads), _out(out, (self.grid.num_nodes, arr.shape[1])))
        if out is not None:
            return out
        return res[:, 0] if scalar else res


def _out(out: FloatArray | None, shape: tuple[int, int]) -> FloatArray | None:
    """A caller's output array, viewed as ``shape`` (a 1D array for one component is accepted)."""
    if out is None:
        return None
    if not isinstance(out, np.ndarray) or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ShapeError("out must be a writable C-contiguous float64 numpy array")
    if out.size != shape[0] * shape[1] or out.shape[0] != shape[0]:
        raise ShapeError(f"out must have shape {shape}, got {out.shape}")
    return out.reshape(shape)


def clip_to_box(grid: Grid, X: ArrayLike, tolerance: float = 0.0) -> FloatArray:
    """The one wall policy for Lagrangian points ``X`` ``(m, dim)``: a new array in which every
    coordinate at most ``tolerance`` lattice spacings outside the box is moved onto the wall.
    A point still outside (or not finite) is an :class:`~afsi.errors.OutsideBoxError` naming the
    first one (its row and position, and the box); the error's ``index`` is that row and its
    ``count`` the number of points outside. ``tolerance = 0`` only checks."""
    return _core.clip_to_box(grid._native, _rows(X, grid.dim, "points"), float(tolerance))


def interpolate(grid: Grid, kernel: str, u: ArrayLike, X: ArrayLike, threads: int | None = None) -> FloatArray:
    """Interpolates lattice values ``u`` ``(num_nodes, k)`` to the points ``X`` ``(m, dim)``: ``(m, k)``."""
    return Plan(grid, kernel, X, threads).interpolate(u, threads)


def spread(grid: Grid, kernel: str, F: ArrayLike, X: ArrayLike, threads: int | None = None) -> FloatArray:
    """Spreads point values ``F`` ``(m, k)`` at ``X`` ``(m, dim)`` to a lattice density ``(num_nodes, k)``."""
    return Plan(grid, kernel, X, threads).spread(F, threads)


class DofMap:
    """From a finite-element back end's velocity DoFs to lattice slots.

    Build it from one coordinate and one component per DoF (:meth:`from_dofs`, any ordering), or
    from node coordinates with an interleaved (``node * ncomp + c``) or blocked
    (``c * nnodes + node``) vector layout.
    """

    __slots__ = ("_native", "grid")

    def __init__(self, grid: Grid, native: _core.DofMap) -> None:
        self.grid = grid
        self._native = native

    @classmethod
    def from_dofs(cls, grid: Grid, coords: ArrayLike, components: ArrayLike, ncomp: int, tol: float = DEFAULT_LOCATE_TOL) -> DofMap:
        comps = np.ascontiguousarray(components, dtype=np.int64)
        if comps.ndim != 1:
            raise ShapeError(f"components must be one integer per DoF, got shape {comps.shape}")
        return cls(grid, _core.DofMap.from_dofs(grid._native, _rows(coords, grid.dim, "coords"), comps, _count(ncomp, "ncomp"), float(tol)))

    @classmethod
    def interleaved(cls, grid: Grid, node_coords: ArrayLike, ncomp: int, tol: float = DEFAULT_LOCATE_TOL) -> DofMap:
        return cls(grid, _core.DofMap.interleaved(grid._native, _rows(node_coords, grid.dim, "node_coords"), _count(ncomp, "ncomp"), float(tol)))

    @classmethod
    def blocked(cls, grid: Grid, node_coords: ArrayLike, ncomp: int, tol: float = DEFAULT_LOCATE_TOL) -> DofMap:
        return cls(grid, _core.DofMap.blocked(grid._native, _rows(node_coords, grid.dim, "node_coords"), _count(ncomp, "ncomp"), float(tol)))

    @property
    def num_dofs(self) -> int:
        return self._native.num_dofs

    @property
    def ncomp(self) -> int:
        return self._native.ncomp

    @property
    def is_complete(self) -> bool:
        """Whether every lattice slot carries a DoF."""
        return self._native.is_complete

    def slots(self) -> npt.NDArray[np.int64]:
        """Lattice slot ``node * ncomp + c`` of each DoF."""
        return self._native.slots()

    def to_lattice(self, values: ArrayLike) -> FloatArray:
        """A back-end DoF vector ``(num_dofs,)`` as a lattice array ``(num_nodes, ncomp)`` (0 where no DoF)."""
        v = _floats(values)
        if v.ndim != 1:
            raise ShapeError(f"values must be a DoF vector of shape ({self.num_dofs},), got shape {v.shape}")
        return self._native.to_lattice(v)

    def from_lattice(self, lattice: ArrayLike) -> FloatArray:
        """A lattice array ``(num_nodes, ncomp)`` as a back-end DoF vector ``(num_dofs,)``."""
        return self._native.from_lattice(_rows(lattice, self.ncomp, "lattice"))


class FastDiagSolver:
    """Exact solver of ``(alpha M + beta K) x = b`` on a grid's lattice by fast diagonalization.

    ``M`` and ``K`` are the Q_k (k = ``grid.order``) mass and stiffness matrices of the uniform box
    grid; ``bcs[a] = (lower, upper)`` gives each face of axis ``a`` as ``"dirichlet"`` (its lattice
    nodes are not unknowns; ``x`` is 0 there, so lift inhomogeneous data beforehand) or
    ``"neumann"``. ``b`` and ``x`` are lattice vectors ``(num_nodes,)``; map back-end vectors with a
    scalar :class:`DofMap`. A pure Neumann Poisson operator (``alpha = 0``) is singular: the
    solution then has zero mean and the constant part of ``b`` is ignored (:attr:`is_singular`).
    """

    __slots__ = ("_native", "grid")

    def __init__(self, grid: Grid, bcs: Sequence[tuple[str, str]], alpha: float, beta: float) -> None:
        pairs = [tuple(p) for p in bcs]
        if any(len(p) != 2 for p in pairs):  # the core checks the number of axes
            raise SolverError(f"bcs must give (lower, upper) for each of the {grid.dim} axes, got {bcs!r}")
        self.grid = grid
        self._native = _core.FastDiag(grid._native, [(str(lo), str(hi)) for lo, hi in pairs], float(alpha), float(beta))

    @property
    def is_singular(self) -> bool:
        return self._native.is_singular

    @property
    def banded_axis(self) -> int:
        """The axis solved by banded elimination; the others are diagonalized."""
        return self._native.banded_axis

    def solve(self, b: ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """``x`` with ``(alpha M + beta K) x = b`` on the unknowns, for a lattice vector ``b``
        ``(num_nodes,)`` or a batch of them ``(m, num_nodes)`` (one solve per row)."""
        v = _floats(b)
        n = self.grid.num_nodes
        if v.ndim not in (1, 2):  # the core checks the length
            raise ShapeError(f"b must have shape ({n},) or (m, {n}), got {v.shape}")
        if v.ndim == 1:
            return self._native.solve(v[None, :], None if out is None else out.reshape(1, n))[0]
        return self._native.solve(v, out)


class SlabFastDiagSolver:
    """One MPI rank's part of :class:`FastDiagSolver`'s solve on a lattice split into slabs of
    planes along its first axis (the core's ``SlabFastDiag``).

    ``planes = (x0, x1)``: this rank's lattice planes; ``modes = (y0, y1)``: the range of the second
    axis' unknowns whose lines along the first axis this rank solves. A solve is
    :meth:`forward` (the slab's unknowns, the other axes diagonalized: rows ``(m, nx_local, n_1,
    ...)`` flattened), a transpose to ``(m, n_x, n_1 local, ...)`` (every free plane, this rank's
    modes), :meth:`lines`, the transpose back and :meth:`backward`; the transposes are the
    caller's (:class:`afsi.backends.lattice.SlabFluidSpaces` makes them with MPI).
    """

    __slots__ = ("_native", "grid", "planes", "modes")

    def __init__(
        self, grid: Grid, bcs: Sequence[tuple[str, str]], alpha: float, beta: float, planes: tuple[int, int], modes: tuple[int, int]
    ) -> None:
        pairs = [tuple(p) for p in bcs]
        if any(len(p) != 2 for p in pairs):
            raise SolverError(f"bcs must give (lower, upper) for each of the {grid.dim} axes, got {bcs!r}")
        self.grid, self.planes, self.modes = grid, (int(planes[0]), int(planes[1])), (int(modes[0]), int(modes[1]))
        self._native = _core.SlabFastDiag(grid._native, [(str(lo), str(hi)) for lo, hi in pairs], float(alpha), float(beta), self.planes, self.modes)

    @property
    def is_singular(self) -> bool:
        """Whether this rank holds the null mode of a singular operator."""
        return self._native.is_singular

    @property
    def free_planes(self) -> tuple[int, int]:
        """Positions ``(f0, f1)`` of this slab's planes among the first axis' unknowns."""
        f0, f1 = self._native.free_planes
        return int(f0), int(f1)

    @property
    def unknowns_per_axis(self) -> list[int]:
        return list(self._native.unknowns_per_axis)

    @property
    def lines_len(self) -> int:
        """The length of :meth:`lines`' rows."""
        return self._native.lines_len

    # (the outputs are made uninitialized: every entry is written; zeroing them would cost a pass)

    def forward(self, b: ArrayLike) -> FloatArray:
        """Rows ``(m, slab_len)`` of slab values to the rows ``(m, forward_len)`` of stage 1."""
        bb = _floats(b)
        return self._native.forward(bb, np.empty((bb.shape[0], self._native.forward_len)))

    def lines(self, t: ArrayLike) -> FloatArray:
        """The banded solves of this rank's lines: rows ``(m, lines_len)`` in and out."""
        tt = _floats(t)
        return self._native.lines(tt, np.empty((tt.shape[0], self._native.lines_len)))

    def backward(self, t: ArrayLike) -> FloatArray:
        """Rows ``(m, forward_len)`` to slab rows ``(m, slab_len)`` (zero on Dirichlet faces). A
        C-contiguous writable float64 ``t`` is overwritten (the work space); others are copied."""
        tt = (
            t
            if isinstance(t, np.ndarray) and t.dtype == np.float64 and t.flags.c_contiguous and t.flags.writeable
            else np.array(t, dtype=np.float64, order="C")
        )
        return self._native.backward(tt, np.empty((tt.shape[0], self._native.slab_len)))


class KronOperator:
    """The Kronecker product ``A_0 (x) A_1 (x) ...`` of 1D operators, one per axis, acting on
    C-order tensors flattened to vectors (lattice vectors, or values at tensor quadrature points).

    ``factors``: 2D arrays or SciPy sparse matrices; each row's nonzeros must be few and contiguous
    (banded: finite-element matrices of one axis). Applying costs ``O(band)`` per entry and axis.
    """

    __slots__ = ("_native", "shape")

    def __init__(self, factors: Sequence[object]) -> None:
        import scipy.sparse as sp

        args = []
        for a in factors:
            m = sp.csr_matrix(a)
            m.sort_indices()
            args.append((m.shape[0], m.shape[1], m.indptr.astype(np.int64), m.indices.astype(np.int64), _floats(m.data)))
        self._native = _core.Kron(args)
        self.shape = (self._native.output_len, self._native.input_len)

    def apply(self, x: ArrayLike, out: FloatArray | None = None) -> FloatArray:
        """The product applied to ``x`` ``(input_len,)`` or to each row of ``(m, input_len)``."""
        v = _floats(x)
        n = self.shape[1]
        if v.ndim not in (1, 2):  # the core checks the length
            raise ShapeError(f"x must have shape ({n},) or (m, {n}), got {v.shape}")
        if v.ndim == 1:
            return self._native.apply(v[None, :], None if out is None else out.reshape(1, -1))[0]
        return self._native.apply(v, out)

    __matmul__ = apply


def combine(out: FloatArray, a: float, b: float, terms: Sequence[tuple[float, FloatArray]] = (), plus: FloatArray | None = None) -> bool:
    """``out = a out - b (c_0 x_0 + c_1 x_1 + ...) + plus`` in place, in one parallel pass (the
    same operations in the same order as the separate NumPy statements: the same bits). Returns
    False, doing nothing, unless every array is C-contiguous float64 of ``out``'s shape and none
    overlaps a writable ``out`` (the caller then does it in NumPy)."""
    arrays = [out, *(x for _, x in terms), *(() if plus is None else (plus,))]
    if not all(isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous and x.shape == out.shape for x in arrays):
        return False
    if not out.flags.writeable or any(np.may_share_memory(out, x) for x in arrays[1:]):
        return False
    flat = [(float(w), x.reshape(-1)) for w, x in terms]
    _core.combine(out.reshape(-1), float(a), float(b), flat, None if plus is None else plus.reshape(-1))
    return True


def transpose(x: ArrayLike, scale: float = 1.0, out: FloatArray | None = None) -> FloatArray:
    """``scale x.T`` of a 2D array as a new C-contiguous array (or into ``out``), in one parallel
    pass: the fluid's ``(dim, n)`` velocity fields to the coupling's ``(n, dim)`` lattice values
    and back."""
    v = _floats(x)
    if v.ndim != 2:
        raise ShapeError(f"transpose: x must be a 2D array, got shape {v.shape}")
    return _core.transpose(v, float(scale), out)


def pointwise(function: int, user_data: int, inputs: ArrayLike, sizes: Sequence[int]) -> list[FloatArray]:
    """A compiled pointwise kernel at every row of ``inputs`` ``(n, nin)``, the rows in parallel
    threads: ``function`` the address of a C function ``f(out, in, user_data)`` that reads one
    row and writes ``sum(sizes)`` values (a symengine LLVM kernel's ``as_ctypes()`` entry point
    and its data pointer, as the materials compile them). Returns one ``(n, sizes[k])`` array per
    output. The address must be such a function, safe to call from several threads: anything
    else crashes the process."""
    x = _floats(inputs)
    if x.ndim != 2:
        raise ShapeError(f"pointwise: inputs must be a 2D array (points, inputs), got shape {x.shape}")
    return list(_core.pointwise(int(function), int(user_data), x, [int(k) for k in sizes]))


def max_abs(x: ArrayLike) -> float:
    """``max |x|`` over all values in one parallel pass (0 for none), NaN when any value is NaN:
    a finite result also says that every value is finite."""
    return float(_core.max_abs(_floats(x).reshape(-1)))


def convection(
    grid: Grid, w: ArrayLike, u: ArrayLike, out: FloatArray | None = None, skew: bool = False, cell: Sequence[float] | None = None
) -> FloatArray:
    """The convection load ``((w . grad) u_c, v_i)`` of Q_k fields on the grid's lattice (k =
    ``grid.order``): ``w`` ``(dim, num_nodes)``, ``u`` ``(nc, num_nodes)``, result like ``u``.
    Matrix-free by sum factorization, exact Gauss quadrature (``k + 2`` points per axis). With
    ``skew``, the skew-symmetric form ``1/2 [((w . grad) u_c, v_i) - ((w . grad) v_i, u_c)]``,
    which does no work on ``u`` (``sum_c u_c . out_c = 0`` to round-off) whatever ``w``. ``cell``:
    the cell lengths per axis in place of the grid's ``(upper - lower) / cells`` (a part of a larger
    grid, computed as the whole grid computes it, to the bit)."""
    uu = _floats(u)
    ww = _floats(w)
    if uu.ndim != 2 or ww.ndim != 2:
        raise ShapeError(f"w and u must be 2D arrays (components, num_nodes), got shapes {ww.shape} and {uu.shape}")
    return _core.convection(grid._native, ww, uu, out, skew, None if cell is None else [float(h) for h in cell])


class SolidAssembly:
    """The Lagrangian solid's element loop in the core: the deformation gradient at the quadrature
    points, the nodal force from the stress there, and the tangent from the stress derivative,
    into a CSR pattern computed once (:attr:`indptr`, :attr:`indices`; sorted columns).

    ``elements`` ``(nel, nloc)``: node numbers (any Lagrange element); ``grads`` ``(nel, nq, nloc,
    dim)``: the scalar basis gradients at the quadrature points; ``dx`` ``(nel, nq)``: the
    quadrature weights; ``num_nodes`` nodes of ``dim`` DoFs each, node-major. The materials stay
    with the caller: it evaluates ``P`` and ``A`` at the ``F`` that :meth:`kinematics` returns.
    With a mean-dilatation penalty ``sum_e V_e U(Jbar_e)`` the caller evaluates ``U'`` and ``U''``
    at the ``Jbar`` that :meth:`kinematics` returns and passes them with that ``F``.
    On a surface (the faces as elements: each with its element's nodes, the element's basis
    gradients at the face's quadrature points and the face's weights) :meth:`pressure_force` and
    :meth:`pressure_tangent` give a follower pressure's load.
    Results are bitwise identical for any number of threads.
    """

    __slots__ = ("_native", "indptr", "indices", "volumes")

    def __init__(self, elements: npt.ArrayLike, grads: ArrayLike, dx: ArrayLike, num_nodes: int) -> None:
        el = np.ascontiguousarray(elements, dtype=np.int64)
        g, w = _floats(grads), _floats(dx)
        if el.ndim != 2 or g.ndim != 4 or w.ndim != 2:
            raise ShapeError(
                f"elements (nel, nloc), grads (nel, nq, nloc, dim) and dx (nel, nq) expected, got shapes {el.shape}, {g.shape}, {w.shape}"
            )
        self._set(_core.SolidAssembly(g.shape[3], _count(num_nodes, "num_nodes"), el, g, w))

    @classmethod
    def affine(cls, elements: npt.ArrayLike, reference: ArrayLike, maps: ArrayLike, dx: ArrayLike, num_nodes: int) -> SolidAssembly:
        """The same for affine elements (simplices), the gradients given by ``reference``
        ``(nq, nloc, dim)``, the reference basis gradients at the points, and ``maps`` ``(nel,
        dim, dim)``, each element's inverse Jacobian: ``grads[e, q, a, j] = sum_k reference[q, a,
        k] maps[e, k, j]``, formed in the loops instead of stored (far less memory to read)."""
        el = np.ascontiguousarray(elements, dtype=np.int64)
        r, m, w = _floats(reference), _floats(maps), _floats(dx)
        if el.ndim != 2 or r.ndim != 3 or m.ndim != 3 or w.ndim != 2:
            raise ShapeError(
                f"elements (nel, nloc), reference (nq, nloc, dim), maps (nel, dim, dim) and dx (nel, nq) expected, "
                f"got shapes {el.shape}, {r.shape}, {m.shape}, {w.shape}"
            )
        s = cls.__new__(cls)
        s._set(_core.SolidAssembly.affine(_count(num_nodes, "num_nodes"), el, r, m, w))
        return s

    def _set(self, native: _core.SolidAssembly) -> None:
        self._native = native
        indptr, indices = self._native.pattern()
        small = indptr[-1] < 2**31  # scipy's own index type when it fits
        self.indptr: npt.NDArray[np.integer] = indptr.astype(np.int32) if small else indptr
        self.indices: npt.NDArray[np.integer] = indices.astype(np.int32) if small else indices
        # Matrices built on the pattern share these arrays: read-only, so that no in-place sparse
        # operation (eliminate_zeros, ...) on one of them can change the others.
        self.indptr.flags.writeable = self.indices.flags.writeable = False
        self.volumes: FloatArray = self._native.volumes()

    @property
    def dim(self) -> int:
        return self._native.dim

    @property
    def num_nodes(self) -> int:
        return self._native.num_nodes

    @property
    def nnz(self) -> int:
        return self._native.nnz

    def kinematics(self, u: ArrayLike, threads: int | None = None) -> tuple[FloatArray, FloatArray, tuple[int, int, float, int] | None]:
        """``F = I + grad u`` ``(nel, nq, dim, dim)`` from the flat node-major displacement, the
        element-mean Jacobians ``Jbar`` ``(nel,)``, and the first inverted point (``det F <= 0``
        or not finite) as ``(element, point, det F, number of inverted elements)``, or None."""
        return self._native.kinematics(_floats(u).reshape(-1), _threads(threads))

    def force(self, P: ArrayLike, F: ArrayLike | None = None, dU: ArrayLike | None = None, threads: int | None = None) -> FloatArray:
        """``b = -sum (P + U'(Jbar_e) cof F) : grad phi dx``, flat node-major; ``P`` ``(nel, nq, dim,
        dim)``; the penalty's part with ``F`` and ``dU`` = ``U'(Jbar)`` ``(nel,)``."""
        return self._native.force(_floats(P), None if F is None else _floats(F), None if dU is None else _floats(dU), _threads(threads))

    def tangent(
        self, A: ArrayLike, F: ArrayLike | None = None, dU: ArrayLike | None = None, d2U: ArrayLike | None = None, threads: int | None = None
    ) -> FloatArray:
        """The data of ``K = -db/du`` on the pattern (:attr:`indptr`, :attr:`indices`); ``A``
        ``(nel, nq, dim, dim, dim, dim)``; the penalty's part with ``F``, ``dU`` and ``d2U``."""
        f, du, d2u = (None if v is None else _floats(v) for v in (F, dU, d2U))
        return self._native.tangent(_floats(A), f, du, d2u, _threads(threads))

    def pressure_force(self, u: ArrayLike, phi: ArrayLike, normals: ArrayLike, p: float, threads: int | None = None) -> FloatArray:
        """A follower pressure ``p`` on this surface: ``b_(a,i) = -p sum_q (cof F N)_i phi_a dx``
        (flat node-major), from the basis values ``phi`` ``(nel, nq, nloc)`` and the reference
        unit normals ``normals`` ``(nel, nq, dim)`` at the points."""
        return self._native.pressure_force(_floats(u).reshape(-1), _floats(phi), _floats(normals), float(p), _threads(threads))

    def pressure_tangent(self, u: ArrayLike, phi: ArrayLike, normals: ArrayLike, p: float, threads: int | None = None) -> FloatArray:
        """The data of the follower pressure's tangent ``-db/du`` on the pattern (unsymmetric)."""
        return self._native.pressure_tangent(_floats(u).reshape(-1), _floats(phi), _floats(normals), float(p), _threads(threads))


class SymmetricFactor:
    """A sparse symmetric matrix's direct factorization on a fixed pattern: faer's supernodal
    ``L B L^T`` (Bunch-Kaufman pivoting inside the supernodes, ``B`` with 1x1 and 2x2 blocks)
    after an approximate-minimum-degree ordering. For symmetric matrices that need not be
    positive definite (a hyperelastic tangent away from equilibrium), where Cholesky stops.

    The pattern (``indptr``, ``indices``: CSR or CSC of an ``n x n`` matrix, symmetric, with every
    diagonal entry present) is analysed once; :meth:`factorize` takes the values in that
    pattern's order and reads one triangle only: each compressed row's (or column's) entries up
    to its diagonal (the caller vouches for the symmetry).
    :attr:`negative_eigenvalues` is the matrix's inertia (0: positive definite). A matrix with
    an exactly zero pivot raises :class:`SolverError`; a nearly singular one does not, so a
    caller checks the residual. It runs on the calling thread (faer's parallel kernels gained
    nothing on the solid's Newton matrices)."""

    __slots__ = ("_native",)

    def __init__(self, indptr: npt.ArrayLike, indices: npt.ArrayLike, n: int) -> None:
        ip = np.ascontiguousarray(indptr, dtype=np.int64)
        ix = np.ascontiguousarray(indices, dtype=np.int64)
        if ip.ndim != 1 or ix.ndim != 1:
            raise ShapeError(f"indptr and indices must be 1D, got shapes {ip.shape} and {ix.shape}")
        self._native = _core.SymmetricFactor(_count(n, "n"), ip, ix)

    @property
    def n(self) -> int:
        return self._native.n

    @property
    def factor_nnz(self) -> int:
        """Entries stored in the factor (the fill)."""
        return self._native.factor_nnz

    @property
    def negative_eigenvalues(self) -> int:
        return self._native.negative_eigenvalues

    def factorize(self, data: ArrayLike) -> None:
        self._native.factorize(_floats(data).reshape(-1))

    def solve(self, b: ArrayLike) -> FloatArray:
        """``A^-1 b`` for ``b`` of shape ``(n,)`` or ``(n, k)``."""
        bb = _floats(b)
        if bb.ndim not in (1, 2) or bb.shape[0] != self.n:
            raise ShapeError(f"b must have shape ({self.n},) or ({self.n}, k), got {bb.shape}")
        x = self._native.solve(np.ascontiguousarray(bb.reshape(self.n, -1).T))
        return x[0] if bb.ndim == 1 else np.ascontiguousarray(x.T)
