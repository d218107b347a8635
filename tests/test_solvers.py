"""afsi.solvers: SparseDirect and AMGCG against dense solves on small scikit-fem systems."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pyamg  # noqa: F401  (a test dependency: the AMGCG tests must run, not skip)
import pytest
import scipy.sparse as sp
import skfem

from afsi.backends.skfem import box_mesh, lagrange_element, laplace_form, mass_form
from afsi.solvers import AMGCG, SparseDirect

HAVE_CHOLESPY = importlib.util.find_spec("cholespy") is not None
BACKENDS = ["auto", "superlu", pytest.param("cholmod", marks=pytest.mark.skipif(not HAVE_CHOLESPY, reason="cholespy not installed (optional)"))]


def assemble(lower, upper, cells, order, dirichlet, alpha, beta):
    """``(A, free)``: ``alpha M + beta K`` on Q_order and the DoFs off the ``dirichlet`` faces."""
    mesh = box_mesh(lower, upper, cells)
    basis = skfem.Basis(mesh, lagrange_element(len(cells), order))
    A = sp.csr_matrix((basis.N, basis.N))
    if alpha:
        A = A + alpha * mass_form.assemble(basis)
    if beta:
        A = A + beta * laplace_form.assemble(basis)
    facets = [
        mesh.facets_satisfying(lambda x, a="xyz".index(f[0]), v=(lower if f[1] == "-" else upper)["xyz".index(f[0])]: np.isclose(x[a], v))  # noqa: B008 (binds the loop values)
        for f in dirichlet
    ]
    D = basis.get_dofs(np.concatenate(facets)).all() if facets else np.array([], dtype=int)
    return A.tocsr(), np.setdiff1d(np.arange(basis.N), D)


RHO, MU, DT = 100.0, 10.0, 1e-4
CASES = {
    "2d-q2-helmholtz": dict(lower=(0.0, 0.0), upper=(2.0, 0.4), cells=(10, 4), order=2, dirichlet=("x-", "y-", "y+"), alpha=RHO / DT, beta=MU),
    "2d-q1-poisson": dict(lower=(0.0, 0.0), upper=(2.0, 0.4), cells=(20, 6), order=1, dirichlet=("x+",), alpha=0.0, beta=1.0),
    "3d-q2-helmholtz": dict(
        lower=(0.0,) * 3, upper=(1.0, 0.5, 1.0), cells=(3, 2, 3), order=2, dirichlet=("x-", "x+", "y-", "y+", "z-", "z+"), alpha=RHO / DT, beta=MU
    ),
    "3d-q1-poisson": dict(lower=(0.0,) * 3, upper=(1.0, 0.5, 1.0), cells=(5, 3, 4), order=1, dirichlet=("z-",), alpha=0.0, beta=1.0),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    A, free = assemble(**CASES[request.param])
    Aff = A[free][:, free].toarray()
    assert 0 < free.size < A.shape[0]
    return A, free, Aff


def reference(Aff, free, n, B):
    """Dense solves of ``A_ff x_f = b_f`` for the rows of B, full length, zero elsewhere."""
    X = np.zeros_like(B)
    X[:, free] = np.linalg.solve(Aff, B[:, free].T).T
    return X


def rel(x, ref):
    return np.abs(x - ref).max() / np.abs(ref).max()


@pytest.mark.parametrize("backend", BACKENDS)
def test_sparse_direct_matches_dense_solve(case, backend, rng):
    A, free, Aff = case
    n = A.shape[0]
    s = SparseDirect(A, free, backend=backend)
    expected = ("cholmod" if HAVE_CHOLESPY else "superlu") if backend == "auto" else backend
    assert s.backend == expected
    B = rng.standard_normal((3, n))
    ref = reference(Aff, free, n, B)
    X = s.solve(B)
    assert X.shape == (3, n)
    assert rel(X, ref) < 1e-10
    fixed = np.setdiff1d(np.arange(n), free)
    assert np.all(X[:, fixed] == 0.0)
    x = s.solve(B[1])
    assert x.shape == (n,) and rel(x, ref[1]) < 1e-10
    # Only b's free entries are read.
    B2 = B.copy()
    B2[:, fixed] = 1e6
    np.testing.assert_array_equal(s.solve(B2), X)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sparse_direct_without_free_solves_the_whole_matrix(backend, rng):
    A, free = assemble(**CASES["2d-q2-helmholtz"])
    Aff = A[free][:, free]
    b = rng.standard_normal(free.size)
    x = SparseDirect(Aff, None, backend=backend).solve(b)
    assert rel(x, np.linalg.solve(Aff.toarray(), b)) < 1e-10
    mask = np.zeros(A.shape[0], dtype=bool)
    mask[free] = True
    bb = rng.standard_normal(A.shape[0])
    np.testing.assert_allclose(
        SparseDirect(A, mask, backend=backend).solve(bb), SparseDirect(A, free, backend=backend).solve(bb), rtol=0, atol=1e-14 * np.abs(bb).max()
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_pure_neumann_poisson_with_a_pinned_dof(backend, rng):
    """The documented recipe for a singular operator: pin one DoF, then solve a compatible system."""
    A, _ = assemble(**dict(CASES["2d-q1-poisson"], dirichlet=()))
    n = A.shape[0]
    free = np.arange(1, n)  # DoF 0 pinned to zero
    b = rng.standard_normal(n)
    b -= b.mean()  # compatible with the constant null space (A is symmetric: range = ones-perp)
    x = SparseDirect(A, free, backend=backend).solve(b)
    assert x[0] == 0.0
    assert np.linalg.norm(A @ x - b) < 1e-10 * np.linalg.norm(b)


def test_sparse_direct_rejects_bad_input(rng):
    A, free = assemble(**CASES["2d-q1-poisson"])
    with pytest.raises(ValueError, match="not symmetric"):
        SparseDirect(A + sp.random(A.shape[0], A.shape[0], density=0.01, random_state=0, format="csr"), free)
    with pytest.raises(ValueError, match="square"):
        SparseDirect(A[:, :-1], None)
    with pytest.raises(TypeError, match="scipy.sparse"):
        SparseDirect(A.toarray(), free)
    with pytest.raises(ValueError, match="must lie in"):
        SparseDirect(A, np.append(free, A.shape[0]))
    with pytest.raises(ValueError, match="backend"):
        SparseDirect(A, free, backend="umfpack")
    s = SparseDirect(A, free)
    with pytest.raises(ValueError, match="shape"):
        s.solve(np.ones(A.shape[0] + 1))


def test_amg_cg_matches_dense_solve(case, rng):
    A, free, Aff = case
    n = A.shape[0]
    s = AMGCG(A, free, rtol=1e-13)
    B = rng.standard_normal((2, n))
    ref = reference(Aff, free, n, B)
    X = s.solve(B)
    assert X.shape == (2, n) and rel(X, ref) < 1e-10
    assert np.all(X[:, np.setdiff1d(np.arange(n), free)] == 0.0)
    x = s.solve(B[0])
    assert x.shape == (n,) and rel(x, ref[0]) < 1e-10
    assert 1 <= s.iterations <= s.maxiter


def test_amg_cg_reaches_its_default_tolerance_and_warm_starts(rng):
    A, free = assemble(**CASES["2d-q1-poisson"])
    s = AMGCG(A, free)
    assert s.rtol == 1e-10 and s.maxiter == 500
    b = rng.standard_normal(A.shape[0])
    x = s.solve(b)
    cold = s.iterations
    Aff, bf = A[free][:, free], b[free]
    # CG stops on its recursive residual; the true one agrees to round-off.
    assert np.linalg.norm(bf - Aff @ x[free]) <= 1.01e-10 * np.linalg.norm(bf)
    assert cold > 2
    # A warm start near the solution needs fewer iterations; at the solution, none.
    s.solve(b, x0=x + 1e-6 * rng.standard_normal(x.shape) * np.abs(x).max())
    assert 0 < s.iterations < cold
    exact = np.zeros_like(b)
    exact[free] = np.linalg.solve(Aff.toarray(), bf)
    np.testing.assert_array_equal(s.solve(b, x0=exact), exact)
    assert s.iterations == 0
    with pytest.raises(ValueError, match="x0"):
        s.solve(b, x0=np.zeros(A.shape[0] - 1))


def test_amg_cg_raises_when_it_does_not_converge(rng):
    A, free = assemble(**CASES["2d-q1-poisson"])
    s = AMGCG(A, free, rtol=1e-14, maxiter=1)
    assert len(s.hierarchy.levels) > 1  # else the V-cycle is an exact solve and 1 iteration suffices
    with pytest.raises(RuntimeError, match=r"did not converge: 1 iterations \(maxiter 1\), relative residual \S+ > rtol 1\.0e-14"):
        s.solve(rng.standard_normal(A.shape[0]))


def test_amg_cg_needs_pyamg(monkeypatch):
    A, free = assemble(**CASES["2d-q1-poisson"])
    monkeypatch.setitem(sys.modules, "pyamg", None)
    with pytest.raises(ImportError, match=r"^the 'amg' solver needs pyamg: pip install pyamg$"):
        AMGCG(A, free)
