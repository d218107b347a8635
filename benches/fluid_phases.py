#!/usr/bin/env python3
"""Where a 3D fluid step's time goes: the phases of one scikit-fem fluid step at ventricle3d's
fluid settings, without the solid.

    RAYON_NUM_THREADS=2 .venv/bin/python benches/fluid_phases.py [--cells 64] [--steps 4]

The box of ventricle3d (4 x 4 x 4.4 cm, no slip on every face), Q2/Q1 on ``--cells``^3 cells, rho
1, mu 0.04, dt 5e-5, Chorin projection, skew-symmetric convection extrapolated by Adams-Bashforth
3 (the scene's settings), from a random velocity field. After two warm-up steps, ``--steps``
steps are timed with timers around the spaces' operators and the fluid's three solvers (as
benches/fluid_step.py's ``--backends`` does); ``rest`` is the step's remainder (the array
arithmetic of the right-hand side, the AB3 combination and the correction). NumPy's BLAS runs on
one thread and freed memory is kept, as in a run (afsi.run.memory).
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
from fluid_step import _timed

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid
from afsi.run.memory import keep_freed_memory, single_threaded_blas


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--steps", type=int, default=4)
    args = ap.parse_args()
    keep_freed_memory()
    t0 = time.perf_counter()
    spaces = BoxFluidSpaces((-2.0, -2.0, -3.6), (2.0, 2.0, 0.8), (args.cells,) * 3, 2)
    bcs = {f: ("noslip",) for f in ("x-", "x+", "y-", "y+", "z-", "z+")}
    f = ProjectionFluid(spaces, scheme="chorin", rho=1.0, mu=0.04, dt=5e-5, bcs=bcs, convection_form="skew", convection_scheme="ab3")
    print(f"{args.cells}^3 Q2/Q1 cells, {f.u.size:,} velocity values: set-up {time.perf_counter() - t0:.1f} s", flush=True)
    f.u = 0.1 * np.random.default_rng(0).standard_normal(f.u.shape)
    phases: dict[str, float] = collections.defaultdict(float)
    with single_threaded_blas():
        for _ in range(2):
            f.step()
        _timed(f, phases, time.perf_counter)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            f.step()
        step = (time.perf_counter() - t0) / args.steps
    print("| phase | ms a step |\n|---|---:|")
    for name, t in sorted(phases.items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {1000 * t / args.steps:.0f} |")
    print(f"| rest | {1000 * (step - sum(phases.values()) / args.steps):.0f} |\n| step | {1000 * step:.0f} |")


if __name__ == "__main__":
    main()
