"""KronOperator (Kronecker products of banded 1D operators) against SciPy's sparse Kronecker product,
and batched fast-diagonalization solves."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from afsi import core


def banded(rows, cols, band, rng):
    centre = np.arange(rows) * cols // rows
    a = np.zeros((rows, cols))
    for i in range(rows):
        lo, hi = max(0, centre[i] - band), min(cols, centre[i] + band + 1)
        a[i, lo:hi] = rng.standard_normal(hi - lo)
    return a


@pytest.mark.parametrize("shapes", [[(7, 5), (4, 6)], [(3, 3), (5, 4), (6, 2)], [(9, 9)], [(1, 4), (4, 1)]])
def test_matches_scipy_kron(shapes):
    rng = np.random.default_rng(len(shapes))
    mats = [banded(r, c, 1, rng) for r, c in shapes]
    op = core.KronOperator([sp.csr_matrix(m) for m in mats])
    full = mats[0]
    for m in mats[1:]:
        full = np.kron(full, m)
    assert op.shape == full.shape
    x = rng.standard_normal((3, full.shape[1]))
    np.testing.assert_allclose(op.apply(x), x @ full.T, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(op @ x[0], full @ x[0], rtol=1e-13, atol=1e-13)
    out = np.empty(full.shape[0])
    assert op.apply(x[1], out=out) is not None
    np.testing.assert_allclose(out, full @ x[1], rtol=1e-13, atol=1e-13)


def test_shape_errors():
    op = core.KronOperator([np.eye(3), np.eye(2)])
    with pytest.raises(ValueError, match=r"shape \(6,\) or \(m, 6\)"):
        op.apply(np.zeros(5))
    with pytest.raises(ValueError, match="out must have shape"):
        op.apply(np.zeros((2, 6)), out=np.zeros((2, 5)))


def test_fastdiag_batches_rows():
    g = core.Grid((0.0, 0.0), (2.0, 1.0), (6, 4), 2)
    fd = core.FastDiagSolver(g, [("dirichlet", "neumann"), ("dirichlet", "dirichlet")], 3.0, 0.5)
    assert fd.banded_axis == 0
    b = np.random.default_rng(0).standard_normal((3, g.num_nodes))
    x = fd.solve(b)
    for i in range(3):
        np.testing.assert_allclose(x[i], fd.solve(b[i]), rtol=0, atol=1e-13 * np.abs(x[i]).max())
    with pytest.raises(ValueError, match="b must have shape"):
        fd.solve(np.zeros((2, g.num_nodes + 1)))
