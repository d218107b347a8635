#!/usr/bin/env python3
"""Linear solvers for the Newton systems of ``land_ventricle`` (Land et al. 2015 problem 2), side by side.

The quasi-static solid solves ``K du = b`` on the free DoFs at every Newton iteration, ``K`` the
tangent of the Guccione wall with the mean-dilatation penalty (kappa 1000) and the 10 kPa
follower pressure on the endocardium. ``K`` is unsymmetric only through the follower pressure.
This script assembles ``K`` of the scene's default mesh (P2, h = 1.5: 32,178 DoFs) at the
undeformed state under full load (the first Newton matrix) and at the full-load equilibrium
(solved first by ``Solid.solve_static``, or read from ``--state FILE.npy``; ``--save`` writes it),
and times on each:

* ``core L B L^T (faer, AMD)``: the core's :class:`afsi.core.SymmetricFactor` (supernodal
  Bunch-Kaufman inside the supernodes), the pattern analysed once (its time printed apart), the
  set-up column the numerical factorization a Newton iteration pays (what the solid uses),
* ``splu sym MMD_AT_PLUS_A``: SciPy's SuperLU in symmetric mode (what the solid used before),
* ``splu COLAMD``: SuperLU's default general ordering with partial pivoting,
* ``cholmod(S) direct``: CHOLMOD (cholespy) of the symmetric part ``S = (K + K^T) / 2`` used as
  the solve of ``K`` (inexact where ``K`` is unsymmetric: the residual column shows by how much),
* ``cholmod(S) + gmres`` / ``+ bicgstab``: that factor as the preconditioner of a Krylov solve
  of ``K`` to the relative residual 1e-10,
* ``cholmod(S0) reused + gmres``: the factor of the undeformed, unloaded state reused at full load
  (what keeping a factor across Newton iterations and load steps costs in iterations),
* ``pyamg SA + gmres``: smoothed aggregation on ``S`` with the rigid-body modes, GMRES to 1e-10
  (at most 300 iterations).

Columns: set-up (factorization or hierarchy), solve (best of ``--repeats``), Krylov iterations
and ``|K x - b| / |b|``. Usage: ``python benches/land_linear.py [--h 1.5] [--repeats 3]
[--state u.npy] [--save u.npy] [--direct-only]`` (needs cholespy, and pyamg for its row; rows
print as they are measured; a ``--state`` of zeros times the undeformed matrix only;
``--direct-only`` leaves out the Krylov rows, which take up to an hour). Set
``OMP_NUM_THREADS`` etc. to compare at a fixed thread count.

Measured (``--direct-only --repeats 1``, a quiet two-core machine), seconds:

::

    undeformed, full load (symmetric to 8e-17, 46 negative eigenvalues)
    solver                        set-up s   solve s   |K x - b| / |b|
    core L B L^T (faer, AMD)         0.55      0.027     1.3e-12   (pattern analysed once: 0.13 s)
    splu sym MMD_AT_PLUS_A           5.94      0.045     1.9e-11
    splu COLAMD                     15.2       0.082     6.0e-12
    cholmod(S)                       0.69      -         not positive definite

    full-load equilibrium (positive definite)
    core L B L^T (faer, AMD)         0.50      0.025     9.4e-14
    splu sym MMD_AT_PLUS_A           5.77      0.043     9.7e-14
    splu COLAMD                     14.4       0.084     3.4e-13
    cholmod(S) direct                3.23      0.019     1.7e-13

Earlier (the whole list, ``--state`` of zeros, one thread, a shared machine at a load average of
7 to 10: slow absolute times), on the undeformed matrix: ``cholmod(S0) reused + gmres`` 15,000
iterations (the limit) to 6.4e-3 in 2,456 s, ``pyamg SA + gmres`` 15,000 iterations to 3.2e-2 in
1,041 s: neither the unloaded factor (as a reused modified-Newton preconditioner) nor smoothed
aggregation brings GMRES to the tolerance on this nearly incompressible (kappa / C = 100) P2
tangent.

Decision: the core's ``L B L^T`` (``SkfemSolidAssembler._linear_solve``): 11x faster than
SuperLU's symmetric mode, stable on the indefinite matrices of a hard increment where CHOLMOD
stops, and faster than CHOLMOD (as cholespy calls it) where that does factorize. SuperLU stays
for unsymmetric tangents.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from timing import best

import afsi
from afsi import core
from afsi.solvers import rtol_keyword

RTOL = 1e-10


def cholmod(S):
    import cholespy

    S = sp.csc_matrix(S)
    S.sort_indices()
    f = cholespy.CholeskySolverD(
        S.shape[0], S.indptr.astype(np.int32), S.indices.astype(np.int32), np.ascontiguousarray(S.data), cholespy.MatrixType.CSC
    )

    def solve(b):
        x = np.empty((b.shape[0], 1))
        f.solve(np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 1), x)
        return x.ravel()

    return solve


def krylov(method, K, b, M):
    count = [0]

    def cb(*_):
        count[0] += 1

    kw = {rtol_keyword(method): RTOL}
    if method is spla.gmres:
        kw.update(restart=50, callback_type="pr_norm")
    x, info = method(K, b, M=M, atol=0.0, maxiter=300, callback=cb, **kw)
    return x, count[0], info


def show(row) -> None:
    name, ts, tv, its, res = row
    r = res if isinstance(res, str) else f"{res:.1e}"
    print(f"| {name} | {ts:.2f} | {tv:.3f} | {its} | {r} |", flush=True)


def candidates(K, S0, repeats, direct_only=False):
    """(name, set-up s, solve s, iterations, relative residual) of each candidate on ``K``."""
    n = K.shape[0]
    b = np.random.default_rng(0).standard_normal(n)
    S = ((K + K.T) * 0.5).tocsc()
    rows = []

    def add(name, setup, t_setup, solve, iterative):
        try:
            (x, its), t = best(lambda: solve(setup), repeats)
            res = np.linalg.norm(K @ x - b) / np.linalg.norm(b)
            rows.append((name, t_setup, t, its if iterative else "", res))
        except Exception as e:  # noqa: BLE001 - a candidate that breaks down is reported
            rows.append((name, t_setup, float("nan"), "", f"failed: {str(e)[:60]}"))
        show(rows[-1])

    def timed(f):
        t0 = time.perf_counter()
        try:
            return f(), time.perf_counter() - t0
        except Exception as e:  # noqa: BLE001
            return e, time.perf_counter() - t0

    def direct(name, make):
        lu, t = timed(make)
        if isinstance(lu, Exception):
            rows.append((name, t, float("nan"), "", f"failed: {str(lu)[:60]}"))
            show(rows[-1])
            return
        add(name, lu, t, lambda lu: (lu.solve(b), 0), False)

    Kr = sp.csr_matrix(K)
    Kr.sort_indices()
    fac, t_sym = timed(lambda: core.SymmetricFactor(Kr.indptr, Kr.indices, n))
    print(f"(core L B L^T: the pattern's ordering and symbolic factorization, once: {t_sym:.2f} s)", flush=True)
    # the pattern analysed once (t_sym), each Newton matrix a refill: the set-up timed is factorize
    direct("core L B L^T (faer, AMD)", lambda: (fac.factorize(Kr.data), fac)[1])
    direct("splu sym MMD_AT_PLUS_A", lambda: spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)))
    direct("splu COLAMD", lambda: spla.splu(K))
    ch, t_ch = timed(lambda: cholmod(S))
    if isinstance(ch, Exception):
        rows.append(("cholmod(S)", t_ch, float("nan"), "", f"failed: {str(ch)[:60]}"))
        show(rows[-1])
    else:
        M = spla.LinearOperator(K.shape, matvec=ch, dtype=np.float64)
        add("cholmod(S) direct", ch, t_ch, lambda f: (f(b), 0), False)
    if direct_only:
        return rows
    if not isinstance(ch, Exception):
        add("cholmod(S) + gmres", ch, t_ch, lambda f: krylov(spla.gmres, K, b, M)[:2], True)
        add("cholmod(S) + bicgstab", ch, t_ch, lambda f: krylov(spla.bicgstab, K, b, M)[:2], True)
    if S0 is not None:
        ch0, t0 = timed(lambda: cholmod(S0))
        if not isinstance(ch0, Exception):
            M0 = spla.LinearOperator(K.shape, matvec=ch0, dtype=np.float64)
            add("cholmod(S0) reused + gmres", ch0, t0, lambda f: krylov(spla.gmres, K, b, M0)[:2], True)
    try:
        import pyamg

        def amg():
            return pyamg.smoothed_aggregation_solver(S.tocsr(), B=rigid_body_modes, symmetry="symmetric").aspreconditioner(cycle="V")

        ml, t_ml = timed(amg)
        if isinstance(ml, Exception):
            rows.append(("pyamg SA + gmres", t_ml, float("nan"), "", f"failed: {str(ml)[:60]}"))
            show(rows[-1])
        else:
            add("pyamg SA + gmres", ml, t_ml, lambda m: krylov(spla.gmres, K, b, m)[:2], True)
    except ImportError:
        rows.append(("pyamg SA + gmres", float("nan"), float("nan"), "", "pyamg not importable"))
    return rows


rigid_body_modes = None


def main() -> None:
    global rigid_body_modes
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=1.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--state", help="full-load displacement (.npy) instead of solving")
    ap.add_argument("--save", help="write the full-load displacement (.npy)")
    ap.add_argument("--direct-only", action="store_true", help="the direct solvers only (the Krylov rows take up to an hour)")
    args = ap.parse_args()
    sim = afsi.Simulation.from_scene("land_ventricle", overrides={"solid.mesh.h": args.h})
    s = sim.solid
    A = s.assembler
    free = A._free
    P = s.X[free // 3]
    comp = free % 3
    B = np.zeros((free.size, 6))
    for i in range(3):
        B[comp == i, i] = 1.0
    # rotations about the axes: e_i x (x - c)
    c = s.X.mean(axis=0)
    d = P - c
    for j, (i, k) in enumerate(((1, 2), (2, 0), (0, 1))):
        B[comp == i, 3 + j] = -d[comp == i, k]
        B[comp == k, 3 + j] = d[comp == k, i]
    rigid_body_modes = B
    print(f"land_ventricle h = {args.h} P2: {s.mesh.mesh.nelements} tetrahedra, {free.size} free DoFs", flush=True)
    if args.state:
        u = np.load(args.state)
    else:
        t0 = time.perf_counter()
        u = s.solve_static(load_steps=10)
        print(f"full-load equilibrium by Solid.solve_static: {time.perf_counter() - t0:.1f} s", flush=True)
    if args.save:
        np.save(args.save, u)
    p = s.pressure_values(1.0)
    K0 = A.tangent(np.zeros_like(u), p)[free][:, free].tocsc()
    S0 = ((A.tangent(np.zeros_like(u), s.pressure_values(0.0)) + A.tangent(np.zeros_like(u), s.pressure_values(0.0)).T) * 0.5)[free][:, free].tocsc()
    K1 = A.tangent(u, p)[free][:, free].tocsc()
    for label, K in (("undeformed, full load", K0), ("full-load equilibrium", K1)):
        asym = abs(K - K.T).max() / abs(K).max()
        print(f"\n{label}: nnz {K.nnz}, max |K - K^T| / max |K| = {asym:.2e}", flush=True)
        print("| solver | set-up s | solve s | iterations | relative residual |")
        print("|---|---|---|---|---|", flush=True)
        candidates(K, S0, args.repeats, args.direct_only)
        if args.state is not None and not np.any(u):
            break  # a zero state: the two matrices are the same


if __name__ == "__main__":
    main()
