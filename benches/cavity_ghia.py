#!/usr/bin/env python3
"""Lid-driven cavity against Ghia, Ghia & Shin (1982): centreline deviation, steadiness, cost.

Usage: ``python benches/cavity_ghia.py --re 1000 --cells 48 --dt 0.005 --end 40 [--scheme ipcs]``.
Re 100 and Re 1000 (48^2, dt 0.005, t = 40) run in the test suite (tests/test_cavity.py).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import afsi
from afsi.references import ghia1982 as ghia


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--re", type=int, default=1000, choices=sorted(ghia.U))
    ap.add_argument("--cells", type=int, default=48)
    ap.add_argument("--dt", type=float, default=0.005)
    ap.add_argument("--end", type=float, default=40.0)
    ap.add_argument("--scheme", default="chorin", choices=("chorin", "ipcs"))
    args = ap.parse_args()
    sim = afsi.Simulation.from_scene(
        "lid_driven_cavity",
        overrides={
            "fluid.cells": [args.cells, args.cells],
            "fluid.viscosity": 1.0 / args.re,
            "fluid.scheme": args.scheme,
            "time.dt": args.dt,
            "time.end": args.end,
        },
    )
    t0 = time.perf_counter()
    summary = sim.run()
    prev = sim.fluid.u[0].copy()
    sim.fluid.step()
    rate = np.abs(sim.fluid.u[0] - prev).max() / args.dt
    u = sim.velocity_at(np.column_stack([np.full_like(ghia.Y, 0.5), ghia.Y]))[:, 0]
    v = sim.velocity_at(np.column_stack([ghia.X, np.full_like(ghia.X, 0.5)]))[:, 1]
    print(f"Re {args.re}, {args.cells}x{args.cells} Q2/Q1 cells, {args.scheme}, dt {args.dt}, t = {args.end}:")
    print(
        f"  max |u - Ghia| on x = 0.5: {np.abs(u - ghia.U[args.re]).max():.4f}   max |v - Ghia| on y = 0.5: {np.abs(v - ghia.V[args.re]).max():.4f}"
    )
    print(f"  max |du/dt| at the end: {rate:.2e}   wall time {time.perf_counter() - t0:.1f} s ({summary['ms_per_step']:.2f} ms/step)")


if __name__ == "__main__":
    main()
