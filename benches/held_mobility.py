#!/usr/bin/env python3
"""What the held markers' exact mobility saves: cylinder_2d2 (the cylinder held exactly, markers
over the disc) stepped with the hold preconditioned by the lattice's local mobility alone and by
the markers' exact mobility once it has paid for itself (the default), side by side in one run.

    .venv/bin/python benches/held_mobility.py [--cells 220] [--end 8] [--set KEY=VALUE ...]

Printed per variant: the fluid responses a step over the whole run and over its second half (the
exact mobility is formed early on, the flow sheds from about t = 2), the most one step took, the
responses spent forming, the milliseconds a step of the hold and of the fluid over the second
half, the stepping time and the largest drag and lift coefficients of the second half; and the
two runs' largest differences of the drag and lift coefficients over the second half (the
hold's force is solved to 1e-4 of its size; the exact mobility's steps differ from the local
one's within that). The default, the scene as shipped (220 x 41 cells to t = 8, 16000 steps):
about six minutes on two threads; the two runs one after the other, so that the machine's speed
may differ between them (the fluid's milliseconds a step show by how much). ``--cells 440`` uses
440 x 82 cells, five refinements of the disc and dt 2.5e-4 (about 25 minutes).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi.run.simulation import Simulation
from afsi.scene import parse_overrides


def run(cells: int, end: float, exact: bool, extra: dict) -> dict:
    overrides = {"time.end": end, "output.frames": 0, **extra}
    if cells != 220:
        overrides.update(
            {"fluid.cells": [cells, round(cells * 41 / 220)], "solid.mesh.refinements": 5 if cells >= 440 else 4, "time.dt": 5e-4 * 220 / cells}
        )
    sim = Simulation.from_scene("cylinder_2d2", overrides)
    imp = sim.fsi.implicit
    if not exact:
        imp.exact_unknowns = 0  # (never formed)
    half = sim.total_steps // 2
    marks: dict = {}

    def progress(s) -> None:
        if s.step_count == half:
            marks.update(responses=imp.iterations, timers=dict(s.fsi.timers))

    t0 = time.perf_counter()
    sim.run(progress=progress)
    wall = time.perf_counter() - t0
    steps = sim.step_count - half
    timers = sim.fsi.timers
    rows = np.array(sim.forces.rows)
    drag = rows[:, sim.forces.columns.index("solid_drag_coefficient")]
    lift = rows[:, sim.forces.columns.index("solid_lift_coefficient")]
    return {
        "responses": imp.iterations / imp.steps,
        "late": (imp.iterations - marks["responses"]) / steps,
        "largest": imp.largest,
        "formed": imp.formed,
        "hold_ms": 1e3 * (timers["implicit forces"] - marks["timers"]["implicit forces"]) / steps,
        "fluid_ms": 1e3 * (timers["fluid solve"] - marks["timers"]["fluid solve"]) / steps,
        "wall": wall,
        "max_drag": float(drag[half:].max()),
        "max_lift": float(lift[half:].max()),
        "drag": drag,
        "lift": lift,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=220, help="cells along the channel (41/220 of it across)")
    ap.add_argument("--end", type=float, default=8.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    extra = parse_overrides(args.set)
    print("preconditioner,responses_a_step,second_half,largest,formed,hold_ms,fluid_ms,stepping_s,max_drag,max_lift")
    runs = {}
    for exact in (False, True):
        r = runs[exact] = run(args.cells, args.end, exact, extra)
        name = "exact" if exact else "local"
        print(
            f"{name},{r['responses']:.3f},{r['late']:.3f},{r['largest']},{r['formed']},{r['hold_ms']:.2f},{r['fluid_ms']:.2f},{r['wall']:.1f},"
            f"{r['max_drag']:.5f},{r['max_lift']:.5f}",
            flush=True,
        )
    for name in ("drag", "lift"):
        a, b = runs[False][name], runs[True][name]
        late = slice(a.size // 2, None)
        difference = np.abs(b[late] - a[late]).max()
        print(f"largest {name} coefficient difference over the second half: {difference:.2e} (its largest magnitude: {np.abs(a[late]).max():.4f})")


if __name__ == "__main__":
    main()
