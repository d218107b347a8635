#!/usr/bin/env python3
"""The cost of a dense body's step: its excess mass solved with the fluid's response (the
implicit inertia) against carried on sprung copies of its nodes (the penalty inertia), side by
side in one run.

    .venv/bin/python benches/inertia_cost.py [--steps 2000] [--fine] [--set KEY=VALUE ...]

Turek and Hron's FSI2 (``turek_hron_fsi2``: the flag ten times as dense as the fluid) run twice
from rest in this process for the same number of steps, forward Euler at the same step, once with
``coupling.inertia = "implicit"`` and once with ``"penalty"``. Per step: the wall time, its
phases, and the implicit forces' fluid responses (the held markers' and, under the implicit
inertia, the flag's mass rows). ``--fine`` adds the 250 x 41 lattice (dt 1e-4). The window is the
start of the inflow's ramp: in the flutter the implicit inertia takes more responses a step.
"""

from __future__ import annotations

import argparse
import time

from afsi.run.simulation import Simulation
from afsi.scene import parse_overrides

COARSE: dict = {}
FINE = {
    "fluid.cells": [250, 41],
    "solids.cylinder.mesh.refinements": 4,
    "solids.flag.mesh.cells": [70, 4],
    "solids.flag.mesh.subdomains.root": "x < 0.254",
    "time.dt": 1.0e-4,
}


def measure(overrides: dict, inertia: str, steps: int) -> tuple[float, str]:
    sim = Simulation.from_scene("turek_hron_fsi2", {**overrides, "coupling.inertia": inertia})
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.fsi.step()
    wall = time.perf_counter() - t0
    phases = ", ".join(f"{k} {1e3 * v / steps:.2f}" for k, v in sim.fsi.timers.items() if v > 0)
    imp = sim.fsi.implicit
    responses = f"; {imp.iterations / max(imp.steps, 1):.1f} fluid responses a step" if imp is not None else ""
    tip = sim.solid.position_at([[0.6, 0.2]], body="flag")[0] - [0.6, 0.2]
    return wall / steps, f"  {inertia:9s} {1e3 * wall / steps:7.2f} ms a step (to t = {sim.fluid.t:.4g}, tip uy {tip[1]:.3e}): {phases}{responses}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--fine", action="store_true", help="also 250 x 41 cells (dt 1e-4)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    extra = parse_overrides(args.set)
    cases = [("125 x 20 cells, dt 1.5e-4", COARSE)] + ([("250 x 41 cells, dt 1e-4", FINE)] if args.fine else [])
    for label, overrides in cases:
        print(f"turek_hron_fsi2 on {label}, {args.steps} steps from rest:", flush=True)
        implicit, line = measure({**overrides, **extra}, "implicit", args.steps)
        print(line, flush=True)
        penalty, line = measure({**overrides, **extra}, "penalty", args.steps)
        print(line, flush=True)
        print(f"  the penalty inertia's step: {penalty / implicit:.2f}x the implicit one's", flush=True)


if __name__ == "__main__":
    main()
