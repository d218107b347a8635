#!/usr/bin/env python3
"""Wall time per fluid step, for each applicable linear-solver strategy, side by side in one run.

Cases (Chorin projection, Q2 velocity / Q1 pressure, convection and viscosity on):

* ``valve``: the 2D valve channel of the AFSI paper, 8 x 1.61 cm, 256 x 64 cells, rho 100, mu 10,
  dt 1e-4, inlet ``5 (sin(2 pi t) + 1.1) y (1.61 - y)`` on x-, traction free on x+, no slip on y-/y+;
* ``box3d``: a 3D channel on the unit cube, 32^3 cells, rho 1, mu 0.01, dt 0.01, parabolic inflow
  on x-, traction free on x+, no slip elsewhere.

Strategies: ``fastdiag`` (the core's fast diagonalization), ``direct`` (afsi.solvers.SparseDirect:
CHOLMOD through cholespy when installed, else SuperLU), ``amg`` (pyamg-preconditioned CG). The 3D
sparse direct factorization of the 250 000-unknown Q2 systems takes minutes and gigabytes on this
machine, so it is left out of ``box3d`` unless ``--direct-3d`` is given.

Each strategy is set up, stepped ``--warmup`` times, then timed over ``--steps`` steps; the table
gives set-up time, best and median step time, and the ratio of the median to fastdiag's. All
strategies start from the same state; the velocity difference to fastdiag after the timed steps
shows they solve the same problem. Usage: ``python benches/fluid_step.py [--cases valve box3d]``.

``--backends`` (in the dolfinx environment, ``.venv-dolfinx/bin/python``) compares the back ends
instead, on one process: scikit-fem (fastdiag), the dolfinx back end's ``lattice`` fluid (the
default: the core's convection and fast diagonalization on the slab-split lattice,
afsi.backends.lattice.SlabFluidSpaces) and its ``assembled`` one (UFL convection, PETSc Krylov
solves). The fluids are stepped in turn,
one step each, so that a noisy machine slows them alike; the table gives the median step and each
phase's median (the spaces' operators and the three solves), and the step's ratio to scikit-fem's.
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import time

import numpy as np

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid


def valve_case():
    H = 1.61
    spaces = BoxFluidSpaces((0.0, 0.0), (8.0, H), (256, 64), 2)
    inlet = lambda x, t: np.array([5 * (np.sin(2 * np.pi * t) + 1.1) * x[1] * (H - x[1]), 0 * x[1]])  # noqa: E731
    bcs = {"x-": ("velocity", inlet), "x+": ("traction",), "y-": ("noslip",), "y+": ("noslip",)}
    return spaces, dict(rho=100.0, mu=10.0, dt=1e-4, bcs=bcs)


def box_case(cells):
    spaces = BoxFluidSpaces((0.0,) * 3, (1.0,) * 3, (cells,) * 3, 2)
    inflow = lambda x, t: np.array([16 * x[1] * (1 - x[1]) * x[2] * (1 - x[2]), 0 * x[1], 0 * x[1]])  # noqa: E731
    bcs = {"x-": ("velocity", inflow), "x+": ("traction",), **{f: ("noslip",) for f in ("y-", "y+", "z-", "z+")}}
    return spaces, dict(rho=1.0, mu=0.01, dt=0.01, bcs=bcs)


def run(spaces, params, solver, warmup, steps):
    t0 = time.perf_counter()
    f = ProjectionFluid(spaces, scheme="chorin", solver=solver, **params)
    setup = time.perf_counter() - t0
    for _ in range(warmup):
        f.step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        f.step()
        times.append(time.perf_counter() - t0)
    return f, setup, np.array(times)


PHASES = {
    "mass": ("spaces", "mass"),
    "convection": ("spaces", "convection"),
    "momentum solve": ("fluid", "_momentum"),
    "divergence": ("spaces", "divergence"),
    "Poisson solve": ("fluid", "_poisson"),
    "gradient": ("spaces", "gradient"),
    "mass solve": ("fluid", "_mass"),
}


def _timed(fluid, phase_times, clock):
    """Wraps the spaces' operators and the fluid's solvers to add their time to ``phase_times``."""

    def wrap(fn, name):
        def timed(*a, **k):
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                phase_times[name] += clock() - t0

        return timed

    for name, (where, attr) in PHASES.items():
        if where == "spaces":
            setattr(fluid.spaces, attr, wrap(getattr(fluid.spaces, attr), name))
            if attr == "convection":
                fluid.spaces.skew_convection = wrap(fluid.spaces.skew_convection, name)
        else:
            h = getattr(fluid, attr)
            h.solve = wrap(h.solve, name)
            if attr == "_mass" and hasattr(h, "solve_gradient"):
                # the gradient and the mass solve in one operator (fast diagonalization; otherwise
                # it calls the two timed ones)
                one_operator = getattr(h, "_fd", None) is not None or hasattr(h, "fd")  # else it calls the timed two
                h.solve_gradient = wrap(h.solve_gradient, "gradient + mass solve") if one_operator else h.solve_gradient


def backends(args) -> None:
    from afsi.backends.dolfinx import DolfinxFluidSpaces
    from afsi.backends.lattice import SlabFluidSpaces

    clock = time.perf_counter if args.clock == "wall" else time.process_time
    print(
        f"# fluid step, scikit-fem and dolfinx on one process ({platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"RAYON_NUM_THREADS={os.environ.get('RAYON_NUM_THREADS', 'unset')}); {args.clock} time, ms, medians over {args.steps} steps (3D: {args.steps_3d})"
    )
    print("| case | back end | set-up s | step | " + " | ".join(PHASES) + " | other | step / scikit-fem | max abs(u - u_skfem) |")
    print("|---|---|---:|---:|" + "---:|" * (len(PHASES) + 3))
    for case in args.cases:
        ref_spaces, params = valve_case() if case == "valve" else box_case(args.box_cells)
        box = (ref_spaces.lower, ref_spaces.upper, ref_spaces.cells)
        makers = {
            "scikit-fem": lambda: ref_spaces,
            "dolfinx lattice": lambda: SlabFluidSpaces(*box, 2),
            "dolfinx assembled": lambda: DolfinxFluidSpaces(*box, 2),
        }
        runs = {}
        for label, make in makers.items():
            t0 = time.perf_counter()
            f = ProjectionFluid(make(), scheme="chorin", solver="auto", convection_form=args.convection_form, **params)
            runs[label] = {"fluid": f, "setup": time.perf_counter() - t0, "steps": [], "phases": collections.defaultdict(list)}
        for _ in range(args.warmup):
            for r in runs.values():
                r["fluid"].step()
        acc = {label: collections.defaultdict(float) for label in runs}
        for r, label in zip(runs.values(), runs):
            _timed(r["fluid"], acc[label], clock)
        for _ in range(args.steps if case == "valve" else args.steps_3d):
            for label, r in runs.items():
                acc[label].clear()
                t0 = clock()
                r["fluid"].step()
                r["steps"].append(clock() - t0)
                for name in PHASES:
                    r["phases"][name].append(acc[label][name])
        ref = runs["scikit-fem"]
        base = np.median(ref["steps"])
        u_ref = ref["fluid"].u
        for label, r in runs.items():
            f = r["fluid"]
            u = f.spaces.to_lattice(f.u) if label != "scikit-fem" else f.u
            med = np.median(r["steps"])
            ph = [np.median(r["phases"][n]) for n in PHASES]
            other = med - sum(ph)
            cells = "x".join(map(str, box[2]))
            print(
                f"| {case} {cells} | {label} | {r['setup']:.2f} | {1e3 * med:.2f} | "
                + " | ".join(f"{1e3 * v:.2f}" for v in ph)
                + f" | {1e3 * other:.2f} | {med / base:.2f} | {np.abs(u - u_ref).max():.1e} |",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="+", default=["valve", "box3d"], choices=["valve", "box3d"])
    ap.add_argument("--box-cells", type=int, default=32)
    ap.add_argument("--steps", type=int, default=30, help="timed steps (2D); 3D uses --steps-3d")
    ap.add_argument("--steps-3d", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--direct-3d", action="store_true", help="also time the sparse direct solver in 3D (minutes, GBs)")
    ap.add_argument("--backends", action="store_true", help="compare scikit-fem and dolfinx (run in the dolfinx environment)")
    ap.add_argument("--convection-form", default="convective", choices=["convective", "skew"], help="with --backends")
    ap.add_argument(
        "--clock",
        default="wall",
        choices=["wall", "cpu"],
        help="with --backends: wall time, or the process's CPU time (all its threads; on a busy machine)",
    )
    args = ap.parse_args()
    if args.backends:
        backends(args)
        return

    print(
        f"# fluid step benchmark  ({platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"RAYON_NUM_THREADS={os.environ.get('RAYON_NUM_THREADS', 'unset')})"
    )
    print("| case | unknowns (u, p) | solver | set-up s | step ms best | step ms median | median / fastdiag | max abs(u - u_fastdiag) |")
    print("|---|---|---|---|---|---|---|---|")
    for case in args.cases:
        if case == "valve":
            spaces, params = valve_case()
            solvers, steps = ["fastdiag", "direct", "amg"], args.steps
        else:
            spaces, params = box_case(args.box_cells)
            solvers, steps = ["fastdiag", "amg"] + (["direct"] if args.direct_3d else []), args.steps_3d
        # A common, developed start state: a few fastdiag steps from rest.
        ref, setup, times = run(spaces, params, "fastdiag", args.warmup, steps)
        base = np.median(times)
        unknowns = f"{spaces.dim} x {spaces.n_velocity}, {spaces.n_pressure}"
        results = [("fastdiag", setup, times, 0.0)]
        for solver in solvers[1:]:
            try:
                f, setup_s, times_s = run(spaces, params, solver, args.warmup, steps)
            except ImportError as e:
                print(f"| {case} | {unknowns} | {solver} | skipped: {e} | | | | |")
                continue
            results.append((solver, setup_s, times_s, float(np.abs(f.u - ref.u).max())))
        for solver, setup_s, times_s, diff in results:
            med = np.median(times_s)
            print(
                f"| {case} | {unknowns} | {solver} | {setup_s:.2f} | {1e3 * times_s.min():.2f} | {1e3 * med:.2f} | {med / base:.1f} | {diff:.1e} |",
                flush=True,
            )
        if case == "box3d" and not args.direct_3d:
            print(f"| {case} | {unknowns} | direct | not run (pass --direct-3d) | | | | |")


if __name__ == "__main__":
    main()
