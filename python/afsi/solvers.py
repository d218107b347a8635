"""Linear solvers for the symmetric positive definite systems the fluid solves every time step.

A projection step solves, with matrices that do not change during a run, the velocity Helmholtz
system ``(rho/dt M + mu K) u = b`` (Q2), mass-matrix systems ``M u = b`` and the pressure Poisson
system ``K p = b`` (Q1), each restricted to its free (non-Dirichlet) DoFs. Two strategies:

* :class:`SparseDirect` factorizes ``A_ff`` once and then solves by forward/back substitution.
  This is the default for every system that fits in memory: one factorization per run, thousands
  of solves, and the solve is exact to round-off. It uses CHOLMOD's sparse Cholesky through the
  optional pip wheel ``cholespy`` where that imports, and otherwise SciPy's SuperLU with the
  ``MMD_AT_PLUS_A`` ordering and the symmetric options (no row pivoting:
  ``diag_pivot_thresh=0``, ``SymmetricMode=True``). :attr:`SparseDirect.backend` says which.
* :class:`AMGCG`: conjugate gradients preconditioned by one V-cycle of a pyamg smoothed-aggregation
  hierarchy (built once), to a relative residual ``rtol``. For systems whose factor does not fit
  or takes too long to compute (large 3D boxes: fill-in grows like ``n^(4/3)``), and where a
  warm start from the previous step pays. Needs the optional dependency pyamg.

Neither handles a singular ``A_ff``: a pure-Neumann Poisson matrix (no Dirichlet DoF) has the
constants as its null space, and the caller must pin one DoF (leave it out of ``free``, value 0)
or otherwise make the system definite. :class:`SparseDirect` with CHOLMOD then raises a
``ValueError`` ("not positive definite"), SuperLU may return a meaningless answer.

Measured with ``python benches/sparse_direct.py`` (its default run; the 3D COLAMD row with
``--full``) on two cores of an Intel Xeon, numpy 2.4.6, scipy 1.17.1, cholespy 2.2.0, pypardiso
0.4.7 (MKL 2026.2), qdldl 0.1.9: valve channel 8 x 1.61 with 256 x 64 cells, Q2 with Dirichlet on
x-, y-, y+ (rho 100, mu 10, dt 1e-4), Q1 Poisson with Dirichlet on x+; box of 16^3 cells, Q2, all
faces Dirichlet. Factorization once; solve: best of 10, one right-hand side (three at once in
brackets); every residual in this table is below 1e-12. The script prints all candidates tried.
(*) 2086 and 2236 ms in two other runs.

::

    system (free DoFs)        solver                    factorize ms   solve ms
    valve Q2 Helmholtz        splu COLAMD (default)         702        18.4  (30.0)
      (65024)                 splu MMD_AT_PLUS_A sym        219         6.3  (12.2)
                              pardiso SPD (mtype 2)         318         7.8  (45.9)
                              qdldl                         250         4.5  (15.0)
                              cholespy (CHOLMOD)            589         3.2  (4.9)
    valve Q2 mass (65024)     splu MMD_AT_PLUS_A sym        186         5.8  (11.6)
                              cholespy                      615         3.1  (4.7)
    valve Q1 Poisson (16640)  splu MMD_AT_PLUS_A sym         56         1.08 (2.18)
                              cholesky_banded after RCM     110 (*)     1.20 (3.75)
                              cholespy                      103         0.56 (0.89)
    box 16^3 Q2 Helmholtz     splu COLAMD (--full)        25670        86    (521)
      (29791)                 splu MMD_AT_PLUS_A sym       4149        33    (65)
                              pardiso SPD                   435        15    (41)
                              cholespy                     2712        12.7  (18.0)

Decision: CHOLMOD's solves are 1.9x to 2.6x faster than the best SciPy configuration on all four
systems (2.4x to 3.6x with three right-hand sides), over the 1.5x that justifies an optional
dependency, so :class:`SparseDirect` uses cholespy when it imports (``pip install cholespy``).
Without it, SuperLU with ``MMD_AT_PLUS_A`` solves 1.3x (Q1) to 2.5x-3.2x (Q2) faster than with
its default COLAMD ordering, which is also what ``splu`` and ``factorized`` use when
scikit-umfpack is absent (scikit-umfpack and scikit-sparse have no wheel for this platform); the
symmetric options change the speed by less than the run-to-run noise (~30%) and are the right
ones for an SPD matrix. Banded Cholesky after reverse Cuthill-McKee only fits the Q1 system (its
band is 501 x 65024 for 2D Q2). Pardiso's solves (MKL on both cores) vary up to 3x between runs
here and stay slower than CHOLMOD's; qdldl is second for one 2D right-hand side but slow to
factorize in 3D (17 s). For scale, :class:`AMGCG` to 1e-10 takes 41 ms (valve Q2 Helmholtz),
25 ms (Q1 Poisson; 50 ms in another run) and 81 ms (box) per solve, after a 30-165 ms set-up.
"""

from __future__ import annotations

import inspect

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["AMGCG", "SparseDirect", "rtol_keyword"]

FloatArray = npt.NDArray[np.float64]


def _restrict(A, free) -> tuple:
    """``(n, free index array, A_ff as CSC with sorted indices)``, after checking the shapes."""
    if not sp.issparse(A):
        raise TypeError(f"A must be a scipy.sparse matrix, got {type(A).__name__}")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    if free is None:
        idx = np.arange(n)
        Aff = sp.csc_matrix(A, dtype=np.float64)
    else:
        idx = np.asarray(free)
        if idx.dtype == bool:
            if idx.shape != (n,):
                raise ValueError(f"a boolean free mask must have shape ({n},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise ValueError("free must be a 1-D integer index array (or a boolean mask)")
        idx = idx.astype(np.intp)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(f"free indices must lie in [0, {n})")
        if np.unique(idx).size != idx.size:
            raise ValueError("free indices must not repeat")
        Aff = sp.csr_matrix(A, dtype=np.float64)[idx][:, idx].tocsc()
    Aff.sum_duplicates()
    Aff.sort_indices()
    return n, idx, Aff


def _check_symmetric(Aff) -> None:
    if Aff.nnz == 0:
        return
    scale = np.abs(Aff.data).max()
    asym = abs(Aff - Aff.T)
    if asym.nnz and asym.max() > 1e-12 * scale:
        raise ValueError(f"A_ff is not symmetric: max |A - A^T| = {asym.max():.3e} (max |A| = {scale:.3e})")


def _rhs(b, n: int) -> tuple:
    """``(b as float64 2-D (m, n), whether it was 1-D)``."""
    b = np.asarray(b, dtype=np.float64)
    if b.ndim == 1 and b.shape[0] == n:
        return b[None, :], True
    if b.ndim == 2 and b.shape[1] == n:
        return b, False
    raise ValueError(f"b must have shape ({n},) or (m, {n}), got {b.shape}")


class SparseDirect:
    """Factorize ``A[free][:, free]`` once; :meth:`solve` then solves ``A_ff x_f = b_f``.

    ``A``: square scipy.sparse matrix, symmetric and positive definite on the free DoFs;
    ``free``: integer indices (or a boolean mask) of the free DoFs, None for all. The solution is
    returned full length with zeros on the non-free DoFs (the caller adds its Dirichlet lift).

    ``backend``: ``"auto"`` (CHOLMOD through cholespy where it imports, else SuperLU),
    ``"cholmod"`` (cholespy required) or ``"superlu"``. A singular ``A_ff`` (pure Neumann) is not
    handled: pin a DoF first (see the module docstring).
    """

    def __init__(self, A, free: npt.ArrayLike | None = None, *, backend: str = "auto") -> None:
        if backend not in ("auto", "cholmod", "superlu"):
            raise ValueError(f"backend must be 'auto', 'cholmod' or 'superlu', got {backend!r}")
        self.n, self.free, Aff = _restrict(A, free)
        self._all_free = free is None or self.free.size == self.n and np.array_equal(self.free, np.arange(self.n))
        _check_symmetric(Aff)
        self.shape = Aff.shape
        if backend == "auto":
            try:
                import cholespy  # noqa: F401

                backend = "cholmod"
            except ImportError:
                backend = "superlu"
        self.backend = backend
        nf = Aff.shape[0]
        if nf == 0:
            self._solve = lambda bf: np.zeros_like(bf)
        elif backend == "cholmod":
            try:
                import cholespy
            except ImportError as e:
                raise ImportError("backend='cholmod' needs cholespy: pip install cholespy") from e
            try:
                fac = cholespy.CholeskySolverD(
                    nf, Aff.indptr.astype(np.int32), Aff.indices.astype(np.int32), np.ascontiguousarray(Aff.data), cholespy.MatrixType.CSC
                )
            except ValueError as e:
                raise ValueError(f"A_ff is not positive definite ({e}); a pure-Neumann operator is singular: pin a DoF") from e

            def solve(bf):  # bf: (nf, m), C order
                x = np.empty_like(bf)
                fac.solve(bf, x)
                return x

            self._solve = solve
        else:
            lu = spla.splu(Aff, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
            self._solve = lu.solve

    def solve(self, b: npt.ArrayLike) -> FloatArray:
        """The solution for ``b`` of shape ``(n,)`` or ``(m, n)`` (m right-hand sides as rows),
        in the same shape, zero on the non-free DoFs; only ``b``'s free entries are read."""
        B, one = _rhs(b, self.n)
        if B.shape[0] == 0:
            return np.zeros_like(B)
        if self._all_free:
            X = np.ascontiguousarray(self._solve(np.ascontiguousarray(B.T)).reshape(self.n, -1).T)
        else:
            X = np.zeros_like(B)
            X[:, self.free] = self._solve(np.ascontiguousarray(B[:, self.free].T)).reshape(self.free.size, -1).T
        return X[0] if one else X


def rtol_keyword(krylov) -> str:
    """The name of a scipy Krylov solver's relative tolerance (``spla.cg``, ``spla.gmres``):
    SciPy renamed ``tol`` to ``rtol`` in 1.12 (and dropped ``tol`` in 1.14); Debian's is 1.10."""
    return "rtol" if "rtol" in inspect.signature(krylov).parameters else "tol"


_CG_RTOL = rtol_keyword(spla.cg)


class AMGCG:
    """Preconditioned CG on ``A[free][:, free]``: a pyamg smoothed-aggregation hierarchy, built
    once, applied as one V-cycle per iteration; :meth:`solve` iterates to the relative residual
    ``|b_f - A_ff x_f| <= rtol |b_f|`` within ``maxiter`` iterations, or raises RuntimeError.

    ``iterations`` holds the iteration count of the last :meth:`solve` (the largest over its
    right-hand sides); ``hierarchy`` is pyamg's multilevel solver. Needs pyamg (optional). A
    singular ``A_ff`` (pure Neumann) is not handled: pin a DoF first (see the module docstring).
    """

    def __init__(self, A, free: npt.ArrayLike | None = None, rtol: float = 1e-10, maxiter: int = 500) -> None:
        try:
            import pyamg
        except ImportError as e:
            raise ImportError("the 'amg' solver needs pyamg: pip install pyamg") from e
        if not rtol > 0:
            raise ValueError(f"rtol must be positive, got {rtol}")
        if int(maxiter) < 1:
            raise ValueError(f"maxiter must be at least 1, got {maxiter}")
        self.n, self.free, Aff = _restrict(A, free)
        _check_symmetric(Aff)
        self.rtol, self.maxiter = float(rtol), int(maxiter)
        self._A = Aff.tocsr()
        self.iterations = 0
        if self._A.shape[0]:
            self.hierarchy = pyamg.smoothed_aggregation_solver(self._A, symmetry="symmetric")
            self._M = self.hierarchy.aspreconditioner(cycle="V")
        else:
            self.hierarchy, self._M = None, None

    def solve(self, b: npt.ArrayLike, x0: npt.ArrayLike | None = None) -> FloatArray:
        """The solution for ``b`` of shape ``(n,)`` or ``(m, n)``, in the same shape and zero on the
        non-free DoFs. ``x0``: full-length initial guess of ``b``'s shape (its free entries are used)."""
        B, one = _rhs(b, self.n)
        X0 = None
        if x0 is not None:
            X0 = np.asarray(x0, dtype=np.float64)
            if X0.shape != np.shape(b):
                raise ValueError(f"x0 must have b's shape {np.shape(b)}, got {X0.shape}")
            X0 = X0.reshape(B.shape)
        X = np.zeros_like(B)
        self.iterations = 0
        for k in range(B.shape[0]):
            bf = B[k, self.free]
            if bf.size == 0:
                continue
            count = [0]

            def callback(_xk, count=count):
                count[0] += 1

            kw = {_CG_RTOL: self.rtol}
            xf, info = spla.cg(
                self._A, bf, x0=None if X0 is None else X0[k, self.free], atol=0.0, maxiter=self.maxiter, M=self._M, callback=callback, **kw
            )
            self.iterations = max(self.iterations, count[0])
            if info != 0:
                bn = np.linalg.norm(bf)
                res = np.linalg.norm(bf - self._A @ xf) / (bn if bn > 0 else 1.0)
                raise RuntimeError(
                    f"AMG-preconditioned CG did not converge: {count[0]} iterations (maxiter {self.maxiter}), "
                    f"relative residual {res:.3e} > rtol {self.rtol:.1e} (cg info {info})"
                )
            X[k, self.free] = xf
        return X[0] if one else X
