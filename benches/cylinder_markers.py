#!/usr/bin/env python3
"""Where an exact hold's force acts, against a body-fitted answer: the held cylinder's steady drag
with its markers on the surface alone and over its whole area (``solid.held.markers``), side by
side, against the body-fitted steady drag (afsi.references.cylinder) at the same Reynolds number.

    .venv/bin/python benches/cylinder_markers.py [--re 50] [--cells 220 440] [--end 3] [--set KEY=VALUE ...]

Each run is ``cylinder_2d2``'s channel and cylinder (retracted half a lattice spacing) with the
inflow scaled to the Reynolds number (mean speed ``Re / 100``), from rest to ``--end``, IPCS (no
splitting error in a steady state), dt 1e-3 on 220 x 41 cells and in proportion to the spacing
on others (Re 50 and below: steady). Printed per run: the drag at the end, its error against the
body-fitted value, the largest speed of the fluid inside the cylinder (within 0.03 of its centre)
over the stream's mean, the markers and the stepping time. Re 50 on 220 and 440 cells: about six
minutes on two threads.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi.references import cylinder
from afsi.run.simulation import Simulation
from afsi.scene import parse_overrides


def run(re: float, cells: int, markers: str, end: float, extra: dict) -> dict:
    mean = re / 100.0
    refinements = {110: 3, 220: 4, 440: 5, 660: 6, 880: 6}.get(cells, 5)
    overrides = {
        "fluid.cells": [cells, round(cells * 41 / 220)],
        "solid.mesh.refinements": refinements,
        "fluid.boundary.x-": {"velocity": [f"4 * {1.5 * mean!r} * y * (0.41 - y) / 0.41**2", "0"]},
        "solid.forces.coefficients": {"density": 1.0, "speed": mean, "length": 0.1},
        "fluid.scheme": "ipcs",
        "time.dt": 1e-3 * 220 / cells,
        "time.end": end,
        "solid.held.markers": markers,
        **extra,
    }
    sim = Simulation.from_scene("cylinder_2d2", overrides)
    t0 = time.perf_counter()
    summary = sim.run()
    wall = time.perf_counter() - t0
    x = sim.fluid.spaces.velocity_points
    core = np.hypot(x[0] - 0.2, x[1] - 0.2) < 0.03
    return {
        "drag": summary["forces"]["solid"]["drag_coefficient"]["last"],
        "inside": float(np.hypot(*sim.fluid.u[:, core]).max()) / mean,
        "markers": int(sim.fsi.held.rows.size),
        "wall": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--re", type=float, nargs="+", default=[50.0])
    ap.add_argument("--cells", type=int, nargs="+", default=[220, 440], help="cells along the channel (41/220 of it across)")
    ap.add_argument("--end", type=float, default=3.0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    extra = parse_overrides(args.set)
    print("Re,cells,markers,drag,reference,error,inside_speed,marker_count,stepping_s")
    for re in args.re:
        reference = cylinder.steady(re, near=0.002, far=0.02)["drag_coefficient"]
        for cells in args.cells:
            for markers in ("surface", "volume"):
                r = run(re, cells, markers, args.end, extra)
                print(
                    f"{re:g},{cells},{markers},{r['drag']:.5f},{reference:.5f},{r['drag'] / reference - 1:+.4f},{r['inside']:.3f},{r['markers']},{r['wall']:.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
