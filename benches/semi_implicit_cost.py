#!/usr/bin/env python3
"""The cost of a semi-implicit step against a forward-Euler one, side by side in one run.

    .venv/bin/python benches/semi_implicit_cost.py [--steps 100] [--case NAME ...] [--paper]

Each case is one scene run twice from rest in this process, for the same number of steps:
forward Euler at its explicit step and ``semi_implicit`` at one or two larger steps. Per step:
the wall time of the stepping, its phases (``force`` holds the semi-implicit step's tangent
assembly too, ``implicit solve`` the Lagrangian solve), the GMRES iterations and whether the
solve went over to the formed product (2D only). ``--paper`` adds ventricle3d at the AFSI paper's
resolution (64^3 cells, solid.mesh.h 0.1; about 2 s a semi-implicit step here, so use few steps).

Note the window: the first steps of a run from rest (the load ramp's start) are not the loaded
wall; a window of 100 steps at two step sizes ends at two different times.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi.run.simulation import Simulation

CASES = {
    "ventricle3d": ({}, [("euler", 5e-5), ("semi_implicit", 2e-4), ("semi_implicit", 5e-4)]),
    "valve2d": ({"fluid.cells": [256, 64]}, [("euler", 4e-5), ("semi_implicit", 5e-4), ("semi_implicit", 1e-3)]),
    "stiff_disc": (
        {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0},
        [("euler", 5e-4), ("semi_implicit", 6e-3)],
    ),
}
SCENES = {"stiff_disc": "ellipse_relaxation"}
PAPER = ({"fluid.cells": [64, 64, 64], "solid.mesh.h": 0.1}, [("euler", 5e-5), ("semi_implicit", 2e-4)])


def measure(scene: str, overrides: dict, integrator: str, dt: float, steps: int) -> str:
    sim = Simulation.from_scene(scene, {**overrides, "coupling.integrator": integrator, "time.dt": dt})
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.fsi.step()
    wall = time.perf_counter() - t0
    stepper = sim.fsi.stepper
    phases = ", ".join(f"{k} {1e3 * v / steps:.1f}" for k, v in sim.fsi.timers.items() if v > 0)
    line = f"  {integrator:13s} dt {dt:<7g} {1e3 * wall / steps:8.1f} ms a step (to t = {sim.fluid.t:.4g}, max |u| {np.abs(sim.fluid.u).max():.3g}): {phases}"
    if getattr(stepper, "solves", 0):
        line += f"; GMRES {stepper.iterations / stepper.solves:.1f} iterations a step"
        if stepper.direct:
            line += ", then the formed product"
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--case", action="append", choices=sorted(CASES), help="default: all")
    ap.add_argument("--paper", action="store_true", help="also ventricle3d at the paper's resolution")
    args = ap.parse_args()
    cases = {name: CASES[name] for name in args.case or CASES}
    if args.paper:
        cases["ventricle3d (paper scale)"] = PAPER
    for name, (overrides, runs) in cases.items():
        print(f"{name} {overrides or ''}", flush=True)
        scene = SCENES.get(name, name.split()[0])
        for integrator, dt in runs:
            print(measure(scene, overrides, integrator, dt, args.steps), flush=True)


if __name__ == "__main__":
    main()
