#!/usr/bin/env python3
"""Linear solvers for the fluid's per-step systems, side by side in one run.

For the systems a projection step solves every time step, on the valve channel (8 x 1.61 cm,
256 x 64 cells; rho 100, mu 10, dt 1e-4) and on a 3D box:

* velocity Helmholtz ``(rho/dt M + mu K) u = b`` on the Q2 lattice,
* pressure Poisson ``K p = b`` on the Q1 lattice,

it times the set-up (factorization, eigendecompositions, hierarchy) and one solve of:

* ``fastdiag``: afsi's fast-diagonalization solver (crates/afsi-core/src/fastdiag.rs),
* ``superlu``: SciPy's sparse LU (``splu``), factorized once (skipped above ``--max-direct``
  unknowns: 3D fill-in makes its factorization take minutes and gigabytes),
* ``amg-cg``: pyamg smoothed aggregation as a CG preconditioner, relative tolerance 1e-10,

on matrices assembled by scikit-fem, and checks that every solver's answer agrees with the
sparse direct one. Usage: ``python benches/linear_solvers.py [--quick]`` (needs pyamg).
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.sparse.linalg as spla
import skfem
from timing import best

from afsi import core
from afsi.backends.skfem import box_mesh, lagrange_element
from afsi.backends.skfem import laplace_form as laplace
from afsi.backends.skfem import mass_form as mass

try:
    import pyamg
except ImportError:  # pragma: no cover - a benchmark dependency
    raise SystemExit("error: pyamg is not installed; pip install pyamg") from None


def system(name, lower, upper, cells, order, bcs, alpha, beta):
    mesh = box_mesh(lower, upper, cells)
    basis = skfem.Basis(mesh, lagrange_element(len(cells), order))
    A = (alpha * mass.assemble(basis) + beta * laplace.assemble(basis)).tocsr()
    faces = []
    for a, (lo, hi) in enumerate(bcs):
        for side, val in ((lo, lower[a]), (hi, upper[a])):
            if side == "dirichlet":
                faces.append(mesh.facets_satisfying(lambda x, a=a, val=val: np.isclose(x[a], val)))
    D = basis.get_dofs(np.concatenate(faces)).all()
    interior = np.setdiff1d(np.arange(basis.N), D)
    g = core.Grid(lower, upper, cells, order)
    dmap = core.DofMap.from_dofs(g, basis.doflocs.T, np.zeros(basis.N, dtype=np.int64), 1)
    return dict(name=name, g=g, A=A, interior=interior, dmap=dmap, bcs=bcs, alpha=alpha, beta=beta, n=basis.N)


def run(sys_, repeats, max_direct):
    A, I, dmap, g = sys_["A"], sys_["interior"], sys_["dmap"], sys_["g"]
    AI = A[I][:, I].tocsc()
    b = np.random.default_rng(0).standard_normal(sys_["n"])
    rows = []

    fd, t_set = best(lambda: core.FastDiagSolver(g, sys_["bcs"], sys_["alpha"], sys_["beta"]), 1)
    bl = dmap.to_lattice(b)[:, 0].copy()
    out = np.empty(g.num_nodes)
    _, t_solve = best(lambda: fd.solve(bl, out=out), repeats)
    x = dmap.from_lattice(out[:, None])
    ref = x
    if len(I) <= max_direct:
        lu, t_lu = best(lambda: spla.splu(AI), 1)
        xI, t_lu_solve = best(lambda: lu.solve(b[I]), repeats)
        ref = np.zeros(sys_["n"])
        ref[I] = xI
        rows.append(("superlu", t_lu, t_lu_solve, 0.0))
    else:
        rows.append(("superlu", np.nan, np.nan, np.nan))  # not run: factorization too costly here
    rows.append(("fastdiag", t_set, t_solve, np.abs(x - ref).max() / np.abs(ref).max()))

    ml, t_set = best(lambda: pyamg.smoothed_aggregation_solver(AI.tocsr(), symmetry="symmetric"), 1)
    M = ml.aspreconditioner(cycle="V")

    def amg():
        return spla.cg(AI, b[I], rtol=1e-10, M=M, maxiter=500)[0]

    xI, t_solve = best(amg, repeats)
    rows.append(("amg-cg", t_set, t_solve, np.abs(xI - ref[I]).max() / np.abs(ref).max()))
    if np.isnan(rows[0][1]):
        print(f"  ({sys_['name']}: superlu not run, {len(I)} unknowns > --max-direct {max_direct}; differences are to fastdiag)", flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller 3D box (16^3 cells)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--max-direct", type=int, default=70_000, help="largest system given to superlu (3D fill-in grows fast)")
    args = ap.parse_args()
    rho, mu, dt = 100.0, 10.0, 1e-4
    valve = dict(lower=(0.0, 0.0), upper=(8.0, 1.61), cells=(256, 64))
    n3 = 16 if args.quick else 32
    box = dict(lower=(0.0,) * 3, upper=(1.0,) * 3, cells=(n3,) * 3)
    systems = [
        system("valve velocity Helmholtz, Q2", order=2, bcs=[("dirichlet", "neumann"), ("dirichlet", "dirichlet")], alpha=rho / dt, beta=mu, **valve),
        system("valve pressure Poisson, Q1", order=1, bcs=[("neumann", "dirichlet"), ("neumann", "neumann")], alpha=0.0, beta=1.0, **valve),
        system(f"box {n3}^3 velocity Helmholtz, Q2", order=2, bcs=[("dirichlet", "dirichlet")] * 3, alpha=rho / dt, beta=mu, **box),
        system(f"box {n3}^3 pressure Poisson, Q1", order=1, bcs=[("dirichlet", "dirichlet")] * 3, alpha=0.0, beta=1.0, **box),
    ]
    print("| system | unknowns | solver | set-up ms | solve ms | rel. diff to superlu | solve speed-up vs superlu | vs amg-cg |")
    print("|---|---|---|---|---|---|---|---|")
    for s in systems:
        rows = run(s, args.repeats, args.max_direct)
        t = {r[0]: r[2] for r in rows}
        for name, t_set, t_solve, diff in rows:
            print(
                f"| {s['name']} | {len(s['interior'])} | {name} | {t_set * 1e3:.1f} | {t_solve * 1e3:.2f} | {diff:.1e} | "
                f"{t['superlu'] / t_solve:.1f}x | {t['amg-cg'] / t_solve:.1f}x |".replace("nanx", "not run").replace("nan", "-"),
                flush=True,
            )


if __name__ == "__main__":
    main()
