"""What a scene saves by leaving effects out: the cost of a step (and of setting up) of the same
scene with fewer effects, side by side in one run.

    .venv/bin/python benches/effects.py [--steps 200]

Each case builds ``Simulation.from_scene(scene, overrides)`` (set-up time), then times
``--steps`` steps (after 5 warm-up steps); best of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import time

import afsi

VALVE = {"fluid.cells": [128, 32], "time.dt": 1e-4, "time.end": 1.0}
CASES = [
    ("valve2d 128x32: FSI, all effects", "valve2d", {}),
    ("valve2d: no tethers", "valve2d", {"effects": ["fluid", "viscosity", "convection", "solid", "elasticity"]}),
    ("valve2d: fluid only (solid left out)", "valve2d", {"effects": ["fluid", "viscosity", "convection"]}),
    ("valve2d: Stokes (no convection, no solid)", "valve2d", {"effects": ["fluid", "viscosity"]}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rows = []
    for label, name, extra in CASES:
        best_setup, best_step = float("inf"), float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            sim = afsi.Simulation.from_scene(name, {**VALVE, **extra})
            setup = time.perf_counter() - t0
            step = sim.fsi.step if sim.fsi is not None else sim.fluid.step
            for _ in range(5):
                step()
            t0 = time.perf_counter()
            for _ in range(args.steps):
                step()
            best_step = min(best_step, (time.perf_counter() - t0) / args.steps)
            best_setup = min(best_setup, setup)
        rows.append((label, best_setup, best_step))
    base = rows[0][2]
    print(f"{'case':44s} {'set-up [s]':>10s} {'ms/step':>9s} {'vs all':>7s}")
    for label, setup, step in rows:
        print(f"{label:44s} {setup:10.2f} {1e3 * step:9.2f} {step / base:7.2f}")


if __name__ == "__main__":
    main()
