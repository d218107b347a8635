#!/usr/bin/env python3
"""Benchmark: afsi "ib4" spreading / interpolation against FINUFFT's
spread/interpolate-only mode, on the same points and the same lattice.

What is compared
----------------
* afsi: ``core.spread`` / ``core.interpolate`` (through ``core.Plan``) of
  2-component real vectors with the "ib4" kernel (Peskin 4-point, width 4).
* FINUFFT (pip ``finufft`` >= 2.4): type 1 (= spread) and type 2
  (= interpolate) plans with ``spreadinterponly=1``, ``eps=1e-3`` and
  ``upsampfac=2``, which select a kernel of width 4 (checked at run time).
  One complex strength per point = two reals per point, i.e. the same number
  of values as afsi's 2 components.  The complex arrays handed to FINUFFT are
  *views* of the very same float64 buffers handed to afsi.

Matching the lattices
---------------------
afsi's ``Grid(lower, upper, cells, order)`` has ``n = order*cells + 1``
lattice nodes per axis at ``lower + i*h``, ``i = 0..n-1``,
``h = (upper - lower)/(order*cells)``.

In ``spreadinterponly=1`` mode FINUFFT does *not* upsample: the upsampling
factor only chooses the kernel, and the grid it spreads onto / interpolates
from is exactly the user-given ``n_modes`` (N1, N2, N3), with nodes at
``-pi + j*2*pi/N`` (j = 0..N-1), periodic (FINUFFT options docs,
"spreadinterponly").  So we pass ``n_modes = g.shape``: both codes use exactly
``n`` grid points per axis (513 x 513 in 2D, 129^3 in 3D by default) and the
same number of grid values.  Points are mapped node-to-node,
``x_finufft = -pi + (x - lower)/h * (2*pi/n)``, so afsi node i is FINUFFT
node i.  FINUFFT's periodic wrap (node n-1 next to node 0) is never exercised
because every point is at least 2 lattice spacings from the walls, i.e. the
width-4 stencils never reach past the ends of the lattice (afsi truncates at
walls, FINUFFT wraps; neither happens here).  The script checks the output
shapes and that the two spread fields are strongly correlated (which they are
only if the axes and node mapping agree).

Timings (best of N repeats, time.perf_counter, after one warm-up call)
------------------------------------------------------------------------
(a) "execute only": afsi Plan built once outside the timing (points sorted
    once), ``plan.spread`` / ``plan.interpolate`` timed; FINUFFT plan made and
    ``setpts`` done outside the timing, ``execute`` timed.
(b) "including point sort": afsi ``plan.set_points(X)`` + one execute timed;
    FINUFFT ``setpts`` + one execute timed (FINUFFT's ``makeplan`` is outside,
    as afsi's ``Grid`` construction is).
Both codes write into output arrays allocated once (``out=``); spreading
zeroes its output in every call.  Threads: afsi ``threads=t`` keyword, FINUFFT ``nthreads=t`` option.

Usage
-----
    python benches/coupling_vs_finufft.py                 # full default run
    python benches/coupling_vs_finufft.py --points 1e5    # quick run
    python benches/coupling_vs_finufft.py --finufft-only  # no afsi needed
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time

import numpy as np

KERNEL = "ib4"
FINUFFT_OPTS = dict(eps=1e-3, upsampfac=2.0, spreadinterponly=1, modeord=0)
TARGET_RATIO = 1.0  # afsi / FINUFFT single-thread throughput
TARGET_SPEEDUP = 1.7  # afsi 1 -> 2 threads


def import_finufft():
    try:
        import finufft  # noqa: F401
    except ImportError:
        sys.stderr.write(
            "error: the Python package 'finufft' (>= 2.4) is not installed in this "
            f"interpreter ({sys.executable}).\n"
            "       Install it with:  pip install 'finufft>=2.4'\n"
        )
        sys.exit(2)
    import finufft

    ver = getattr(finufft, "__version__", "unknown")
    try:
        major, minor = (int(v) for v in ver.split(".")[:2])
        if (major, minor) < (2, 4):
            sys.stderr.write(f"error: finufft {ver} is too old; spreadinterponly needs >= 2.4 (pip install -U 'finufft>=2.4')\n")
            sys.exit(2)
    except ValueError:
        pass
    return finufft


def import_afsi():
    try:
        from afsi import core
    except ImportError as exc:
        sys.stderr.write(f"error: cannot import afsi ({exc}).\n       Build/install afsi into this interpreter, or use --finufft-only.\n")
        sys.exit(3)
    return core


# --------------------------------------------------------------------------
# Problem set-up (shared by both codes)
# --------------------------------------------------------------------------


class Problem:
    """Box, lattice and points; everything both codes need, as plain numpy."""

    def __init__(self, dim, cells, order, npts, seed):
        self.dim = dim
        self.cells = (cells,) * dim
        self.order = order
        self.lower = (0.0,) * dim
        self.upper = (1.0,) * dim
        self.shape = tuple(order * c + 1 for c in self.cells)  # lattice nodes
        self.h = np.array([(u - lo) / (order * c) for lo, u, c in zip(self.lower, self.upper, self.cells)])
        self.nnodes = int(np.prod(self.shape))
        self.npts = npts
        rng = np.random.default_rng(seed)
        lo = np.array(self.lower) + 2.0 * self.h  # >= 2 spacings from the walls
        hi = np.array(self.upper) - 2.0 * self.h
        self.X = np.ascontiguousarray(lo + rng.random((npts, dim)) * (hi - lo))
        # 2-component real vectors; FINUFFT sees the same memory as complex.
        self.F = np.ascontiguousarray(rng.standard_normal((npts, 2)))
        # A smooth lattice field to interpolate (2 components).
        nodes = np.meshgrid(
            *[lo_ + self.h[a] * np.arange(n) for a, (lo_, n) in enumerate(zip(self.lower, self.shape))],
            indexing="ij",
        )
        u0 = np.ones(self.shape)
        u1 = np.ones(self.shape)
        for a, xa in enumerate(nodes):
            u0 = u0 * np.cos(2 * np.pi * (a + 1) * xa)
            u1 = u1 * np.sin(2 * np.pi * xa + 0.3 * a)
        self.U = np.ascontiguousarray(np.stack([u0.ravel(), u1.ravel()], axis=1))
        # FINUFFT coordinates: node-to-node map of [lower, lower+(n-1)h] onto
        # [-pi, -pi + (n-1)*2pi/n]; FINUFFT grid is n nodes with spacing 2pi/n.
        self.xf = [np.ascontiguousarray(-np.pi + (self.X[:, a] - self.lower[a]) / self.h[a] * (2 * np.pi / self.shape[a])) for a in range(dim)]
        # Complex views of the same buffers (no copies).
        self.c = self.F.view(np.complex128).reshape(npts)
        self.Uc = self.U.view(np.complex128).reshape(self.shape)

    @property
    def cell_volume(self):
        return float(np.prod(self.h))

    def describe(self):
        return (
            f"{self.dim}D: {self.npts:.3g} points, lattice "
            + " x ".join(str(n) for n in self.shape)
            + f" nodes (cells={self.cells[0]}, order={self.order}, h={self.h[0]:.4g})"
        )


class ForeignLoad:
    """CPU time used by *other* processes while we measure (Linux /proc/stat).

    The benchmark is meant for a quiet machine; this makes a busy one visible.
    """

    def __init__(self):
        self.t0 = self._snap()

    @staticmethod
    def _snap():
        try:
            with open("/proc/stat") as fh:
                f = [int(v) for v in fh.readline().split()[1:]]
            busy = sum(f) - f[3] - (f[4] if len(f) > 4 else 0)  # minus idle, iowait
            t = os.times()
            return busy / os.sysconf("SC_CLK_TCK"), t.user + t.system, time.perf_counter()
        except (OSError, ValueError, IndexError, AttributeError):
            return None

    def cores(self):
        """Average number of cores busy with other processes since construction."""
        t1 = self._snap()
        if self.t0 is None or t1 is None or t1[2] <= self.t0[2]:
            return float("nan")
        return max(0.0, ((t1[0] - self.t0[0]) - (t1[1] - self.t0[1])) / (t1[2] - self.t0[2]))


def best_of(fn, repeats):
    fn()  # warm-up (first touch of pools / pages), not counted
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


# --------------------------------------------------------------------------
# FINUFFT half
# --------------------------------------------------------------------------


def finufft_kernel_width(finufft):
    """Measure the kernel width FINUFFT picked for our options (1 point, 1D)."""
    n = 64
    p = finufft.Plan(1, (n,), nthreads=1, **FINUFFT_OPTS)
    p.setpts(np.array([0.123]))
    f = p.execute(np.array([1.0 + 0.0j]))
    return int(np.count_nonzero(np.abs(f) > 0))


def finufft_plans(finufft, prob, nthreads):
    spread = finufft.Plan(1, prob.shape, n_trans=1, nthreads=nthreads, **FINUFFT_OPTS)
    interp = finufft.Plan(2, prob.shape, n_trans=1, nthreads=nthreads, **FINUFFT_OPTS)
    return spread, interp


def bench_finufft(finufft, prob, nthreads, repeats):
    ps, pi = finufft_plans(finufft, prob, nthreads)
    # Outputs preallocated once and reused, as a time loop would (large fresh arrays cost page
    # faults on every call, which would be timed instead of the spreading).
    grid = np.empty(prob.shape, dtype=np.complex128)
    vals = np.empty(prob.npts, dtype=np.complex128)
    res = {}
    # (b) including point sort: setpts + execute (the plan and its buffers are reused)
    res[("spread", "sort")] = best_of(lambda: (ps.setpts(*prob.xf), ps.execute(prob.c, out=grid)), repeats)
    res[("interp", "sort")] = best_of(lambda: (pi.setpts(*prob.xf), pi.execute(prob.Uc, out=vals)), repeats)
    # (a) execute only (points set above, plans reused)
    ps.setpts(*prob.xf)
    pi.setpts(*prob.xf)
    res[("spread", "exec")] = best_of(lambda: ps.execute(prob.c, out=grid), repeats)
    res[("interp", "exec")] = best_of(lambda: pi.execute(prob.Uc, out=vals), repeats)
    return res


def finufft_outputs(finufft, prob):
    ps, pi = finufft_plans(finufft, prob, 1)
    ps.setpts(*prob.xf)
    pi.setpts(*prob.xf)
    grid = ps.execute(prob.c)
    assert grid.shape == prob.shape, (grid.shape, prob.shape)
    vals = pi.execute(prob.Uc)
    ones = pi.execute(np.ones(prob.shape, dtype=np.complex128))
    return (
        np.ascontiguousarray(grid).view(np.float64).reshape(prob.nnodes, 2),
        np.ascontiguousarray(vals).view(np.float64).reshape(prob.npts, 2),
        np.ascontiguousarray(ones).view(np.float64).reshape(prob.npts, 2),
    )


# --------------------------------------------------------------------------
# afsi half
# --------------------------------------------------------------------------


def afsi_grid(core, prob):
    g = core.Grid(lower=prob.lower, upper=prob.upper, cells=prob.cells, order=prob.order)
    if tuple(g.shape) != prob.shape:
        raise RuntimeError(f"afsi Grid.shape {tuple(g.shape)} != expected {prob.shape}")
    if not np.allclose(np.asarray(g.spacing, dtype=float), prob.h):
        raise RuntimeError(f"afsi Grid.spacing {g.spacing} != expected {prob.h}")
    return g


def bench_afsi(core, g, prob, threads, repeats):
    plan = core.Plan(g, KERNEL, prob.X, threads=threads)
    # Outputs preallocated once and reused, as for FINUFFT.
    grid = np.empty((prob.nnodes, 2))
    vals = np.empty((prob.npts, 2))
    res = {}
    # (b) including point sort: set_points (re-sort, the plan's buffers reused) + execute
    res[("spread", "sort")] = best_of(
        lambda: (plan.set_points(prob.X, threads=threads), plan.spread(prob.F, threads=threads, out=grid)),
        repeats,
    )
    res[("interp", "sort")] = best_of(
        lambda: (plan.set_points(prob.X, threads=threads), plan.interpolate(prob.U, threads=threads, out=vals)),
        repeats,
    )
    res[("spread", "exec")] = best_of(lambda: plan.spread(prob.F, threads=threads, out=grid), repeats)
    res[("interp", "exec")] = best_of(lambda: plan.interpolate(prob.U, threads=threads, out=vals), repeats)
    return res


def afsi_outputs(core, g, prob):
    plan = core.Plan(g, KERNEL, prob.X, threads=1)
    grid = np.asarray(plan.spread(prob.F, threads=1))
    if grid.shape != (prob.nnodes, 2):
        raise RuntimeError(f"afsi spread returned shape {grid.shape}, expected {(prob.nnodes, 2)}")
    vals = np.asarray(plan.interpolate(prob.U, threads=1))
    if vals.shape != (prob.npts, 2):
        raise RuntimeError(f"afsi interpolate returned shape {vals.shape}, expected {(prob.npts, 2)}")
    ones = np.asarray(plan.interpolate(np.ones((prob.nnodes, 2)), threads=1))
    # one-shot API must agree with the plan
    one_shot = np.asarray(core.spread(g, KERNEL, prob.F, prob.X, threads=1))
    plan_err = float(np.max(np.abs(one_shot - grid)) / max(np.max(np.abs(grid)), 1e-300))
    return grid, vals, ones, plan_err


# --------------------------------------------------------------------------
# Reporting
# --------------------------------------------------------------------------


def corr(a, b):
    a = a.ravel() - a.mean()
    b = b.ravel() - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else float("nan")


def sanity(prob, fin, afs):
    fgrid, fvals, fones = fin
    print(f"  sanity ({prob.dim}D), component-wise [re/comp0, im/comp1]:")
    sF = prob.F.sum(axis=0)
    print(f"    sum of strengths                        : {sF[0]: .6e} {sF[1]: .6e}")
    fs = fgrid.sum(axis=0)
    print(
        f"    FINUFFT  sum(grid)                      : {fs[0]: .6e} {fs[1]: .6e}"
        f"   (ratio to strengths {fs[0] / sF[0]:.4f} {fs[1] / sF[1]:.4f};"
        f" mean interp of 1 = {fones[:, 0].mean():.4f}, kernel mass, not 1)"
    )
    if afs is not None:
        agrid, avals, aones, plan_err = afs
        as_ = agrid.sum(axis=0) * prob.cell_volume
        print(
            f"    afsi     sum(grid)*cell volume          : {as_[0]: .6e} {as_[1]: .6e}"
            f"   (ratio to strengths {as_[0] / sF[0]:.6f} {as_[1] / sF[1]:.6f};"
            f" interp of 1 in [{aones.min():.6f}, {aones.max():.6f}])"
        )
        print(
            "    corr(afsi grid, FINUFFT grid)           : "
            f"{corr(agrid[:, 0], fgrid[:, 0]):.4f} {corr(agrid[:, 1], fgrid[:, 1]):.4f}"
            "   (near 1 <=> same points on the same nodes; kernels differ)"
        )
        print(f"    corr(afsi interp, FINUFFT interp)       : {corr(avals[:, 0], fvals[:, 0]):.4f} {corr(avals[:, 1], fvals[:, 1]):.4f}")
        lhs = float((agrid * prob.U).sum() * prob.cell_volume)
        rhs = float((prob.F * avals).sum())
        print(
            f"    afsi adjointness rel. error             : {abs(lhs - rhs) / max(abs(rhs), 1e-300):.2e}"
            f"   (plan vs one-shot spread rel. diff {plan_err:.1e})"
        )
        ra = np.abs(avals).mean(axis=0)
        rf = np.abs(fvals).mean(axis=0) / fones[:, 0].mean()
        print(f"    mean |interp|: afsi {ra[0]:.4f} {ra[1]:.4f}; FINUFFT / kernel mass {rf[0]:.4f} {rf[1]:.4f}")


def mpts(prob, t):
    return prob.npts / t / 1e6


def fmt_ratio(x):
    return f"{x:.2f}x" if np.isfinite(x) else "n/a"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=float, default=1e6, help="number of points (default 1e6)")
    ap.add_argument(
        "--cells-2d",
        type=int,
        default=256,
        help="afsi cells per axis in 2D; lattice nodes = order*cells+1 (default 256 -> 513)",
    )
    ap.add_argument(
        "--cells-3d",
        type=int,
        default=64,
        help="afsi cells per axis in 3D; lattice nodes = order*cells+1 (default 64 -> 129)",
    )
    ap.add_argument("--order", type=int, default=2, help="afsi Grid order (default 2)")
    ap.add_argument("--dims", default="2,3", help="comma-separated dimensions (default 2,3)")
    ap.add_argument("--repeats", "-N", type=int, default=5, help="best-of-N repeats (default 5)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds alternating the two codes (default 3)")
    ap.add_argument("--threads", type=int, default=2, help="multi-thread count (default 2)")
    ap.add_argument(
        "--finufft-sort",
        type=int,
        default=2,
        choices=(0, 1, 2),
        help="FINUFFT spread_sort option: 0 never sort, 1 always, 2 its heuristic (default 2 = FINUFFT default)",
    )
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--finufft-only", action="store_true", help="skip afsi (check the FINUFFT half alone)")
    args = ap.parse_args(argv)

    finufft = import_finufft()
    FINUFFT_OPTS["spread_sort"] = args.finufft_sort
    core = None if args.finufft_only else import_afsi()
    npts = int(args.points)
    dims = [int(d) for d in args.dims.split(",") if d.strip()]
    thread_counts = [1] if args.threads == 1 else [1, args.threads]

    width = finufft_kernel_width(finufft)
    print("afsi vs FINUFFT spread/interpolate benchmark")
    print(
        f"  python {platform.python_version()}, numpy {np.__version__}, finufft {getattr(finufft, '__version__', 'unknown')}, cpus {os.cpu_count()}"
    )
    print(
        f"  FINUFFT options {FINUFFT_OPTS}; measured FINUFFT kernel width = {width}"
        + ("" if width == 4 else "  (WARNING: not 4, comparison is not like-for-like)")
    )
    print(f"  afsi kernel '{KERNEL}' (width 4), 2 real components; FINUFFT complex128, n_trans=1")
    print(f"  threads: {thread_counts} for both codes; best of {args.rounds} alternating rounds x {args.repeats} repeats")
    if core is None:
        print("  afsi: skipped (--finufft-only)")
    try:
        load = os.getloadavg()
        print(f"  load average before start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    print()

    whole_run = ForeignLoad()
    foreign = {}
    results = {}  # (dim, code, threads) -> {(dir, mode): seconds}
    probs = {}
    for dim in dims:
        cells = args.cells_2d if dim == 2 else args.cells_3d
        prob = Problem(dim, cells, args.order, npts, args.seed + dim)
        probs[dim] = prob
        print(prob.describe())
        print(f"  FINUFFT n_modes = fine grid = {prob.shape} (spreadinterponly: no upsampling)")
        g = None
        afs = None
        if core is not None:
            g = afsi_grid(core, prob)
            print(f"  afsi Grid.shape = {tuple(g.shape)}, spacing = {tuple(np.asarray(g.spacing))}")
            afs = afsi_outputs(core, g, prob)
        sanity(prob, finufft_outputs(finufft, prob), afs)
        load = ForeignLoad()
        # Rounds alternate the two codes, so that slow phases of this shared machine (its speed
        # drifts by tens of percent) hit both; each figure is the best over all rounds.
        for t in thread_counts:
            for _round in range(args.rounds):
                rf = bench_finufft(finufft, prob, t, args.repeats)
                ra = bench_afsi(core, g, prob, t, args.repeats) if core is not None else None
                for code, r in (("finufft", rf), ("afsi", ra)):
                    if r is not None:
                        best = results.setdefault((dim, code, t), {})
                        for key, v in r.items():
                            best[key] = min(best.get(key, math.inf), v)
            for code, label in (("finufft", f"FINUFFT nthreads={t}:"), ("afsi", f"afsi    threads={t}: ")):
                if (dim, code, t) not in results:
                    continue
                r = results[(dim, code, t)]
                line = f"  {label}"
                for key in [("spread", "exec"), ("interp", "exec"), ("spread", "sort"), ("interp", "sort")]:
                    line += f" {key[0]}/{key[1]} {r[key] * 1e3:.2f} ms"
                print(line, flush=True)
        foreign[dim] = load.cores()
        print(f"  CPU used by other processes while timing {dim}D: {foreign[dim]:.2f} cores")
        print()

    # ---------------- tables ----------------
    modes = [("exec", "execute only"), ("sort", "incl. point sort")]
    dirs = [("spread", "spread"), ("interp", "interpolate")]
    print(f"## Throughput (Mpoints/s, best of {args.rounds} rounds x {args.repeats} repeats; higher is better)")
    print()
    print("| dim | lattice | direction | timing | threads | afsi | FINUFFT | afsi/FINUFFT | target |")
    print("|---|---|---|---|---|---|---|---|---|")
    for dim in dims:
        prob = probs[dim]
        lat = "x".join(str(n) for n in prob.shape)
        for t in thread_counts:
            for mk, mlabel in modes:
                for dk, dlabel in dirs:
                    tf = results[(dim, "finufft", t)][(dk, mk)]
                    fcol = f"{mpts(prob, tf):.2f}"
                    if core is not None:
                        ta = results[(dim, "afsi", t)][(dk, mk)]
                        acol = f"{mpts(prob, ta):.2f}"
                        ratio = fmt_ratio(tf / ta)
                    else:
                        acol, ratio = "-", "-"
                    target = f">= {TARGET_RATIO:.1f}x" if t == 1 else "(info)"
                    print(f"| {dim}D | {lat} | {dlabel} | {mlabel} | {t} | {acol} | {fcol} | {ratio} | {target} |")
    if len(thread_counts) > 1:
        t2 = thread_counts[1]
        print()
        print(f"## Speed-up 1 -> {t2} threads")
        print()
        print(f"| dim | direction | timing | afsi 1->{t2} | target | FINUFFT 1->{t2} (info) |")
        print("|---|---|---|---|---|---|")
        for dim in dims:
            for mk, mlabel in modes:
                for dk, dlabel in dirs:
                    f1 = results[(dim, "finufft", 1)][(dk, mk)]
                    f2 = results[(dim, "finufft", t2)][(dk, mk)]
                    if core is not None:
                        a1 = results[(dim, "afsi", 1)][(dk, mk)]
                        a2 = results[(dim, "afsi", t2)][(dk, mk)]
                        acol = fmt_ratio(a1 / a2)
                    else:
                        acol = "-"
                    print(f"| {dim}D | {dlabel} | {mlabel} | {acol} | >= {TARGET_SPEEDUP:.1f}x | {fmt_ratio(f1 / f2)} |")
    print()
    busy = whole_run.cores()
    print(
        f"CPU used by other processes during the run: {busy:.2f} cores (of {os.cpu_count()})"
        + ("  -- WARNING: machine not quiet, timings (especially 2-thread) are unreliable" if busy > 0.15 else "")
    )
    print(
        f"finufft {getattr(finufft, '__version__', 'unknown')} (eps={FINUFFT_OPTS['eps']}, "
        f"upsampfac={FINUFFT_OPTS['upsampfac']}, spreadinterponly=1, spread_sort={FINUFFT_OPTS['spread_sort']}, "
        f"kernel width {width}); "
        f"threads compared: {', '.join(map(str, thread_counts))}; "
        f"{npts:.3g} points; targets are printed, not asserted."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
