"""The core's sparse symmetric indefinite factorization (afsi.core.SymmetricFactor) against dense
numpy, its inertia, refactorization on a fixed pattern, errors; and the scikit-fem solid's Newton
solves, which use it for symmetric tangents and SuperLU for unsymmetric ones."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from afsi import core, materials, meshes
from afsi.errors import ShapeError, SolverError
from afsi.solid import Solid


def random_symmetric(n: int, seed: int, shift: float = 0.0) -> sp.csr_matrix:
    """A sparse symmetric matrix with a full diagonal, indefinite unless ``shift`` is large."""
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=min(1.0, 6.0 / n), random_state=rng, data_rvs=lambda k: rng.standard_normal(k))
    A = (A + A.T + sp.diags(rng.standard_normal(n) + shift)).tocsr()
    A.sort_indices()
    return A


@pytest.mark.parametrize("n", [1, 7, 200, 1500])
def test_solves_symmetric_indefinite_systems_like_dense_numpy(n):
    A = random_symmetric(n, n)
    f = core.SymmetricFactor(A.indptr, A.indices, n)
    f.factorize(A.data)
    rng = np.random.default_rng(1)
    b = rng.standard_normal((n, 3))
    x = f.solve(b)
    dense = A.toarray()
    np.testing.assert_allclose(x, np.linalg.solve(dense, b), rtol=1e-8, atol=1e-8 * np.abs(x).max())
    np.testing.assert_allclose(f.solve(b[:, 0]), x[:, 0], rtol=1e-10, atol=1e-10 * np.abs(x).max())
    assert f.negative_eigenvalues == int((np.linalg.eigvalsh(dense) < 0).sum())
    assert f.factor_nnz >= (A.nnz + n) // 2


def test_refactorizes_on_the_same_pattern_and_reads_one_triangle_only():
    A = random_symmetric(300, 4, shift=50.0)  # positive definite (diagonally dominant)
    f = core.SymmetricFactor(A.indptr, A.indices, 300)
    f.factorize(A.data)
    assert f.negative_eigenvalues == 0
    b = np.arange(300.0)
    x1 = f.solve(b)
    f.factorize(-A.data)
    assert f.negative_eigenvalues == 300
    np.testing.assert_allclose(f.solve(b), -x1, rtol=1e-12)
    # Garbage after the diagonal of each compressed row changes nothing: only the entries up to
    # the diagonal are read (a CSR matrix's lower triangle, a CSC matrix's upper one).
    after = sp.triu(sp.csr_matrix((np.arange(A.nnz) + 1.0, A.indices, A.indptr)), k=1).tocsr()
    B = A.copy()
    B.data[after.data.astype(int) - 1] = 1e6
    f.factorize(B.data)
    np.testing.assert_allclose(f.solve(b), x1, rtol=1e-12)


def test_bad_input_is_one_clear_error():
    A = random_symmetric(20, 2)
    with pytest.raises(ShapeError, match="indptr must have n \\+ 1 = 22"):
        core.SymmetricFactor(A.indptr, A.indices, 21)
    with pytest.raises(ShapeError, match="no diagonal entry in row 1"):
        core.SymmetricFactor([0, 1, 1], [0], 2)
    f = core.SymmetricFactor(A.indptr, A.indices, 20)
    with pytest.raises(SolverError, match="no factorization"):
        f.solve(np.ones(20))
    with pytest.raises(ShapeError, match="19 values for a pattern of"):
        f.factorize(A.data[:19])
    with pytest.raises(SolverError, match="singular"):
        f.factorize(np.zeros(A.nnz))
    with pytest.raises(SolverError, match="no factorization"):
        f.solve(np.ones(20))  # a failed factorization leaves none behind
    bad = A.data.copy()
    bad[A.indptr[5] + np.flatnonzero(A.indices[A.indptr[5] : A.indptr[6]] == 5)[0]] = np.nan  # a diagonal entry
    with pytest.raises(SolverError, match="not finite"):
        f.factorize(bad)
    f.factorize(A.data)
    with pytest.raises(ShapeError, match="b must have shape"):
        f.solve(np.ones(19))


def _beam(pressures: dict[str, float]) -> Solid:
    mat = materials.make("neo_hookean", 3, mu=1.0, lmbda=20.0)
    return Solid(meshes.box((0, 0, 0), (4, 1, 1), (4, 1, 1)), mat, pressures=pressures, clamped=["x-"])


def test_the_solid_solves_a_symmetric_tangent_by_the_factorization_and_an_unsymmetric_one_by_superlu():
    # A dead load's tangent is symmetric; a follower pressure on the open face z+ is not.
    for pressures, symmetric in (({}, True), ({"z+": 0.02}, False)):
        s = _beam(pressures)
        rng = np.random.default_rng(3)
        u = 0.02 * rng.standard_normal(s.X.size)
        A = s.assembler
        x = A.newton_start(u)
        loads = s.pressure_values(1.0)
        r = A.free_force(x, loads, "")
        du = A.solve_tangent(x, loads, "", r)
        K = A.tangent(x, loads)[A._free][:, A._free]
        np.testing.assert_allclose(K @ du, r, rtol=1e-9, atol=1e-9 * np.abs(r).max())
        assert A.linear_stats["superlu"] == (0 if symmetric else 1)
        assert A.linear_stats["factor_failed"] == 0
