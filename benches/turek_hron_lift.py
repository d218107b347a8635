#!/usr/bin/env python3
"""How FSI1's lift answers the flag's shape: the flag held straight (Turek and Hron's rigid CFD1),
held turned about its root so that its tip stands as high as the elastic flag's, and elastic.

    .venv/bin/python benches/turek_hron_lift.py [--end 6] [--tip 1.2285e-3] [--set KEY=VALUE ...]

Each variant is ``turek_hron_fsi1`` (250 x 41 cells) with the flag meshed from the cylinder's
surface by 70 x 4 P2 cells (its nodes half a lattice spacing apart, the root its first column: the
mesh whose elastic flag takes the extra lift), run from rest to ``--end``: the flag held whole
(``held`` over the whole body), driven to its reference turned by ``tip / 0.351`` about the root's
centre (the turn ramped over the first second: ``driven``, the exact constraint), and elastic.
Printed: the drag and lift on cylinder and flag together and the tip's uy at the end. About ten
minutes a variant on one thread.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

from afsi.run.simulation import Simulation
from afsi.scene import builtin_text, parse_overrides

ROOT = (0.24899, 0.2)
LENGTH = 0.6 - ROOT[0]
HELD = 'held = {method = "constraint", tolerance = 1.0e-3, subdomains = ["root"]}'
FINE_MESH = {"solids.flag.mesh.lower": [ROOT[0], 0.19], "solids.flag.mesh.cells": [70, 4], "solids.flag.mesh.subdomains.root": "x < 0.254"}


def variant(name: str, tip: float) -> str:
    text = builtin_text("turek_hron_fsi1")
    if HELD not in text:
        raise SystemExit(f"turek_hron_lift: the scene's flag is no longer held by {HELD!r}: update the bench")
    if name == "straight":
        return text.replace(HELD, 'held = {method = "constraint", tolerance = 1.0e-3}')
    if name == "turned":
        a = f"{tip / LENGTH!r} * minimum(t, 1.0)"
        x0, y0 = ROOT
        position = [f"{x0} + (x - {x0}) * cos({a}) - (y - {y0}) * sin({a})", f"{y0} + (x - {x0}) * sin({a}) + (y - {y0}) * cos({a})"]
        text = text.replace(HELD, f'driven = {{method = "constraint", tolerance = 1.0e-3, position = {json.dumps(position)}}}')
        return text.replace('"held"]', '"held", "driven"]')
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--end", type=float, default=6.0)
    ap.add_argument("--tip", type=float, default=1.2285e-3, help="the turned flag's tip height (the elastic flag's at t = 6)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    overrides = {"time.end": args.end, "output.frames": 0, **FINE_MESH, **parse_overrides(args.set)}
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("straight", "turned", "elastic"):
            path = pathlib.Path(tmp) / f"{name}.toml"
            path.write_text(variant(name, args.tip))
            sim = Simulation.from_scene(str(path), overrides)
            t0 = time.perf_counter()
            sim.run()
            v = dict(zip(sim.probe_columns, sim.probe_values()))
            print(
                f"{name:8s} t = {sim.time:.3g}: drag {v['cylinder_drag_coefficient']:.4f}, lift {v['cylinder_lift_coefficient']:.4f}, "
                f"tip uy {v['tip_dy']:.4e} ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )


if __name__ == "__main__":
    main()
