#!/usr/bin/env python3
"""Sparse direct solvers for the fluid's symmetric positive definite systems: factorize once, solve many.

A projection step factorizes its matrices once per run and then solves with them thousands of
times, so the solve time counts most. For the systems of the valve channel (8 x 1.61 cm,
256 x 64 cells; rho 100, mu 10, dt 1e-4) and of a 3D box, assembled by scikit-fem:

* velocity Helmholtz ``rho/dt M + mu K`` on Q2, Dirichlet DoFs on the faces x-, y-, y+,
* velocity mass ``M`` on Q2, the same Dirichlet DoFs,
* pressure Poisson ``K`` on Q1, Dirichlet DoFs on the face x+ only,
* a box of N^3 cells (``--box``, 16 by default), Q2 Helmholtz with all faces Dirichlet,

it times, on the free-DoF block ``A_ff``, the factorization (once) and the solve (best of
``--repeats``, one right-hand side, and three right-hand sides at once) of each candidate that
imports here, and prints the relative residual ``|A x - b| / |b|``:

* SciPy's SuperLU (``splu``) with the orderings COLAMD (its default), MMD_AT_PLUS_A and MMD_ATA,
  with and without the symmetric options ``diag_pivot_thresh=0, SymmetricMode=True``,
  and after a reverse Cuthill-McKee ordering (``permc_spec="NATURAL"``);
* ``scipy.sparse.linalg.factorized`` (UMFPACK only where scikit-umfpack is installed, else SuperLU);
* SciPy's banded Cholesky (``cholesky_banded``) after reverse Cuthill-McKee, skipped when the band
  holds more than ``--max-band`` entries;
* pip wheels, where installed: pypardiso (MKL PARDISO; as packaged, real unsymmetric, and as an
  SPD Cholesky, matrix type 2), qdldl (LDL^T with AMD), cholespy (CHOLMOD), sksparse-minimal
  (CHOLMOD; run in a child process, since its extension clashes with cholespy's in one process);
* ``afsi.solvers.SparseDirect`` (what the fluid uses) and, for scale, ``afsi.solvers.AMGCG``
  (pyamg smoothed aggregation + CG to 1e-10; needs pyamg).

Direct solvers are skipped above ``--max-direct`` free DoFs. Usage:
``python benches/sparse_direct.py [--repeats 10] [--box 16] [--only NAME,NAME] [--systems TEXT] [--full]``;
the default run takes about 1.5 minutes on two cores (``--full``: about 4). Candidates that are not
installed print "not importable". Timings on a shared two-core machine vary by up to ~30% between runs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
import scipy
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import skfem
from scipy.sparse.csgraph import reverse_cuthill_mckee

from afsi.backends.skfem import box_mesh, lagrange_element
from afsi.backends.skfem import laplace_form as laplace
from afsi.backends.skfem import mass_form as mass

ISOLATED = ("sksparse-minimal",)  # run in a child process (clashes with cholespy in one process)
# Candidates whose factorization of the 16^3 box took 10-30 s each on two cores (COLAMD and MMD_ATA
# orderings, RCM, qdldl's AMD): skipped in 3D unless --full, to keep the default run short.
SLOW_3D = ("splu COLAMD", "splu COLAMD sym", "splu MMD_ATA", "splu MMD_ATA sym", "splu RCM+NATURAL sym", "factorized", "qdldl")


# --- systems -------------------------------------------------------------------------------------


def system(name, lower, upper, cells, order, dirichlet, alpha, beta):
    mesh = box_mesh(lower, upper, cells)
    basis = skfem.Basis(mesh, lagrange_element(len(cells), order))
    A = sp.csr_matrix((basis.N, basis.N))
    if alpha:
        A = A + alpha * mass.assemble(basis)
    if beta:
        A = A + beta * laplace.assemble(basis)
    faces = []
    for face in dirichlet:
        axis, val = "xyz".index(face[0]), (lower if face[1] == "-" else upper)["xyz".index(face[0])]
        faces.append(mesh.facets_satisfying(lambda x, a=axis, v=val: np.isclose(x[a], v)))
    D = basis.get_dofs(np.concatenate(faces)).all()
    free = np.setdiff1d(np.arange(basis.N), D)
    Aff = A.tocsr()[free][:, free].tocsc()
    Aff.sort_indices()
    return dict(name=name, A=Aff, n=basis.N)


def systems(box):
    """(name, builder) for each system; a builder assembles on call."""
    rho, mu, dt = 100.0, 10.0, 1e-4
    valve = dict(lower=(0.0, 0.0), upper=(8.0, 1.61), cells=(256, 64))
    wall = ("x-", "y-", "y+")
    cube = dict(lower=(0.0,) * 3, upper=(1.0,) * 3, cells=(box,) * 3)
    specs = [
        ("valve Q2 Helmholtz", dict(order=2, dirichlet=wall, alpha=rho / dt, beta=mu, **valve)),
        ("valve Q2 mass", dict(order=2, dirichlet=wall, alpha=1.0, beta=0.0, **valve)),
        ("valve Q1 Poisson", dict(order=1, dirichlet=("x+",), alpha=0.0, beta=1.0, **valve)),
        (f"box {box}^3 Q2 Helmholtz", dict(order=2, dirichlet=("x-", "x+", "y-", "y+", "z-", "z+"), alpha=rho / dt, beta=mu, **cube)),
    ]
    return [(name, lambda name=name, kw=kw: system(name, **kw)) for name, kw in specs]


# --- candidates: each takes A (CSC, sorted) and returns solve(b), b of shape (n,) or (n, k) -------


def superlu(permc_spec, symmetric):
    def make(A):
        kw = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)) if symmetric else {}
        return spla.splu(A, permc_spec=permc_spec, **kw).solve

    return make


def superlu_rcm(A):
    p = reverse_cuthill_mckee(A.tocsr(), symmetric_mode=True)
    lu = spla.splu(A[p][:, p].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))

    def solve(b):
        x = np.empty_like(b)
        x[p] = lu.solve(b[p])
        return x

    return solve


def factorized(A):
    return spla.factorized(A)


def banded(max_band):
    def make(A):
        p = reverse_cuthill_mckee(A.tocsr(), symmetric_mode=True)
        L = sp.tril(A[p][:, p]).tocoo()
        bw = int((L.row - L.col).max())
        if (bw + 1) * A.shape[0] > max_band:
            raise Skip(f"band {bw + 1} x {A.shape[0]} > --max-band {max_band:g}")
        ab = np.zeros((bw + 1, A.shape[0]))
        ab[L.row - L.col, L.col] = L.data
        cb = sla.cholesky_banded(ab, lower=True, overwrite_ab=True, check_finite=False)

        def solve(b):
            x = np.empty_like(b)
            x[p] = sla.cho_solve_banded((cb, True), b[p], check_finite=False)
            return x

        return solve

    return make


def pypardiso_packaged(A):
    import pypardiso

    Ar = A.tocsr()
    ps = pypardiso.PyPardisoSolver()  # matrix type 11: real unsymmetric
    ps.factorize(Ar)
    return lambda b: ps.solve(Ar, b)


def pardiso_spd(A):
    import pypardiso

    U = sp.triu(A).tocsr()
    U.sort_indices()
    ps = pypardiso.PyPardisoSolver(mtype=2)  # real symmetric positive definite: Cholesky
    ps.factorize(U)

    def solve(b):
        ps.set_phase(33)  # solve with the stored factor (skips pypardiso's matrix comparison)
        return ps._call_pardiso(U, np.asfortranarray(b))

    return solve


def qdldl_(A):
    import qdldl

    s = qdldl.Solver(A)

    def solve(b):
        return s.solve(b) if b.ndim == 1 else np.stack([s.solve(c) for c in b.T], axis=1)

    return solve


def cholespy_(A):
    import cholespy

    n = A.shape[0]
    s = cholespy.CholeskySolverD(n, A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data, cholespy.MatrixType.CSC)

    def solve(b):
        b = np.ascontiguousarray(b)
        x = np.empty_like(b)
        s.solve(b, x)
        return x

    return solve


def sksparse_minimal(A):
    from sksparse_minimal import SparseCholesky

    return SparseCholesky(A).solve_A


def afsi_direct(A):
    from afsi.solvers import SparseDirect

    s = SparseDirect(A, None)
    return lambda b: s.solve(b.T).T


def afsi_amg(A):
    from afsi.solvers import AMGCG

    s = AMGCG(A, None, rtol=1e-10)
    return lambda b: s.solve(b) if b.ndim == 1 else np.stack([s.solve(c) for c in b.T], axis=1)


class Skip(Exception):
    """A candidate not run on this system (too large, or not installed)."""


def candidates(max_band):
    c = {}
    for spec in ("COLAMD", "MMD_AT_PLUS_A", "MMD_ATA"):
        c[f"splu {spec}"] = superlu(spec, False)
        c[f"splu {spec} sym"] = superlu(spec, True)
    c["splu RCM+NATURAL sym"] = superlu_rcm
    c["factorized"] = factorized
    c["cholesky_banded RCM"] = banded(max_band)
    c["pypardiso (mtype 11)"] = pypardiso_packaged
    c["pardiso SPD (mtype 2)"] = pardiso_spd
    c["qdldl"] = qdldl_
    c["cholespy"] = cholespy_
    c["sksparse-minimal"] = sksparse_minimal
    c["afsi SparseDirect"] = afsi_direct
    c["afsi AMGCG (iterative)"] = afsi_amg
    return c


# --- measurement ---------------------------------------------------------------------------------


def measure(make, A, repeats):
    rng = np.random.default_rng(0)
    n = A.shape[0]
    b1 = rng.standard_normal(n)
    b3 = rng.standard_normal((n, 3))
    t0 = time.perf_counter()
    solve = make(A)
    t_fact = time.perf_counter() - t0
    t1 = t3 = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        x1 = solve(b1)
        t1 = min(t1, time.perf_counter() - t0)
    for _ in range(max(1, repeats // 2)):
        t0 = time.perf_counter()
        x3 = solve(b3)
        t3 = min(t3, time.perf_counter() - t0)
    res = max(np.linalg.norm(A @ x1 - b1) / np.linalg.norm(b1), np.linalg.norm(A @ x3 - b3) / np.linalg.norm(b3))
    return t_fact, t1, t3, res


def row(sys_name, n, name, out):
    if isinstance(out, str):
        return f"| {sys_name} | {n} | {name} | - | - | - | - | {out} |"
    t_fact, t1, t3, res = out
    return f"| {sys_name} | {n} | {name} | {t_fact * 1e3:.0f} | {t1 * 1e3:.2f} | {t3 * 1e3:.2f} | {res:.1e} | |"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="solves timed per candidate (best is kept)")
    ap.add_argument("--box", type=int, default=16, help="cells per side of the 3D box")
    ap.add_argument("--max-direct", type=int, default=70_000, help="largest system given to a direct solver")
    ap.add_argument("--max-band", type=float, default=3e7, help="most entries in cholesky_banded's band (8 bytes each)")
    ap.add_argument("--only", default="", help="comma-separated candidate names (default: all)")
    ap.add_argument("--systems", default="", help="run only the systems whose name contains this text")
    ap.add_argument("--full", action="store_true", help="also run, in 3D, the candidates whose 3D factorization takes 10-30 s")
    ap.add_argument("--rows-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    cands = candidates(args.max_band)
    names = [s.strip() for s in args.only.split(",") if s.strip()] or list(cands)
    unknown = [n for n in names if n not in cands]
    if unknown:
        raise SystemExit(f"unknown candidate(s) {unknown}; known: {', '.join(cands)}")
    isolate = not args.only and [n for n in names if n in ISOLATED]
    if isolate:
        names = [n for n in names if n not in ISOLATED]
    if not args.rows_only:
        threads = {k: os.environ.get(k, "unset") for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
        print(f"numpy {np.__version__}, scipy {scipy.__version__}, {os.cpu_count()} CPUs, {threads}, repeats {args.repeats}", flush=True)
        print("| system | free DoFs | solver | factorize ms | solve ms (1 rhs) | solve ms (3 rhs) | rel. residual | note |")
        print("|---|---|---|---|---|---|---|---|", flush=True)
    for sys_name, build in systems(args.box):
        if args.systems not in sys_name:
            continue
        s = build()
        A, n = s["A"], s["A"].shape[0]
        for name in names:
            iterative = name.startswith("afsi AMGCG")
            try:
                if n > args.max_direct and not iterative:
                    raise Skip(f"{n} free DoFs > --max-direct {args.max_direct}")
                if s["name"].startswith("box") and name in SLOW_3D and not args.full:
                    raise Skip("3D factorization takes 10-30 s here; --full runs it")
                out = measure(cands[name], A, args.repeats)
            except ImportError as e:
                out = f"not importable: {e}".replace("|", "/")
            except Skip as e:
                out = f"skipped: {e}"
            print(row(s["name"], n, name, out), flush=True)
        del s, A
    if isolate:
        for name in isolate:
            cmd = [
                sys.executable,
                __file__,
                "--only",
                name,
                "--rows-only",
                "--repeats",
                str(args.repeats),
                "--box",
                str(args.box),
                "--max-direct",
                str(args.max_direct),
                "--max-band",
                str(args.max_band),
                "--systems",
                args.systems,
            ] + (["--full"] if args.full else [])
            subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
