"""Coupling demo: spread a Lagrangian force and interpolate a velocity on the valve channel's lattice.

The background grid is the 2D idealized heart valve's channel (8 x 1.61 cm, 256 x 64 Q2 cells,
a 513 x 129 lattice); the Lagrangian points sample two leaflet-like segments and a disc. For every
kernel the script prints what one coupling step costs (sort, spread, interpolate) and checks the
properties the FSI solver relies on: a Poiseuille profile is interpolated exactly (the kernels
reproduce linear fields, and the profile is quadratic only across y, so the error is the kernel's
second moment times u''), spreading conserves the total force, and spread/interpolate are adjoint.

Run: `make demo` (or `.venv/bin/python examples/coupling_demo.py [--points N] [--threads T]`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi import core


def lagrangian_points(n: int) -> np.ndarray:
    """Two leaflet-like segments at x = 2 (from the walls, 0.8 cm long) and a disc at (5, 0.8)."""
    rng = np.random.default_rng(42)
    k = n // 3
    t = np.linspace(0.0, 0.8, k)
    lower = np.column_stack([np.full(k, 2.0), t])
    upper = np.column_stack([np.full(k, 2.0), 1.61 - t])
    r = 0.3 * np.sqrt(rng.uniform(size=n - 2 * k))
    a = rng.uniform(0, 2 * np.pi, size=n - 2 * k)
    disc = np.column_stack([5.0 + r * np.cos(a), 0.8 + r * np.sin(a)])
    return np.vstack([lower, upper, disc])


def best_of(f, repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200_000, help="number of Lagrangian points")
    ap.add_argument("--threads", type=int, default=None, help="threads (default: RAYON_NUM_THREADS or all cores)")
    args = ap.parse_args()

    g = core.Grid(lower=(0.0, 0.0), upper=(8.0, 1.61), cells=(256, 64), order=2)
    X = lagrangian_points(args.points)
    nodes = g.node_coordinates()
    y = nodes[:, 1]
    # Poiseuille profile of the valve inlet (peak 5 * 1.1 * (1.61/2)^2 cm/s), as a lattice field.
    u = np.zeros((g.num_nodes, 2))
    u[:, 0] = 5.5 * y * (1.61 - y)
    F = np.column_stack([np.sin(X[:, 1]), np.cos(X[:, 0])])

    print(
        f"lattice {g.shape[0]} x {g.shape[1]} nodes (Q{g.order} on {g.cells[0]} x {g.cells[1]} cells), "
        f"{len(X):,} Lagrangian points, threads: {args.threads or 'default'}"
    )
    header = (
        f"{'kernel':<9} {'width':>5} {'sort ms':>8} {'spread ms':>9} {'interp ms':>9} "
        f"{'Mpts/s':>7} {'|u err|max':>10} {'force sum err':>13} {'adjoint err':>11}"
    )
    print(header)
    print("-" * len(header))
    lattice = np.empty((g.num_nodes, 2))
    at_points = np.empty((len(X), 2))
    for kernel in core.KERNELS:
        t_sort = best_of(lambda: core.Plan(g, kernel, X, threads=args.threads))
        plan = core.Plan(g, kernel, X, threads=args.threads)
        t_spread = best_of(lambda: plan.spread(F, threads=args.threads, out=lattice))
        t_interp = best_of(lambda: plan.interpolate(u, threads=args.threads, out=at_points))
        U = plan.interpolate(u)
        exact = 5.5 * X[:, 1] * (1.61 - X[:, 1])
        # Points within width/2 lattice spacings of a wall see truncated stencils: leave them out.
        margin = core.kernel_width(kernel) / 2 * g.spacing[1]
        inside = (X[:, 1] > margin) & (X[:, 1] < 1.61 - margin)
        u_err = np.abs(U[inside, 0] - exact[inside]).max()
        f = plan.spread(F)
        force_err = np.abs(f[:, :].sum(axis=0) * g.lattice_cell_volume - F.sum(axis=0)).max() / np.abs(F).sum()
        lhs = (f * u).sum() * g.lattice_cell_volume
        rhs = (F * U).sum()
        adj = abs(lhs - rhs) / abs(rhs)
        print(
            f"{kernel:<9} {core.kernel_width(kernel):>5} {t_sort * 1e3:>8.2f} {t_spread * 1e3:>9.2f} {t_interp * 1e3:>9.2f} "
            f"{len(X) / max(t_spread, t_interp) / 1e6:>7.1f} {u_err:>10.2e} {force_err:>13.2e} {adj:>11.1e}"
        )
    print(
        "\n|u err|max: interpolated Poiseuille profile vs exact at points away from the walls "
        "(second-moment error h^2 u''/2 * m2 for kernels whose second moment is not zero);"
    )
    print("force sum err: relative loss of total force (nonzero only from stencils truncated at the walls);")
    print("adjoint err: |<spread F, u> |h| - <F, interpolate u>| / |<F, interpolate u>|.")


if __name__ == "__main__":
    main()
