#!/usr/bin/env python3
"""Land et al. (2015) cardiac-mechanics benchmarks, problems 1 and 2, with mesh refinement.

Runs the built-in quasi-static scenes ``land_beam`` and ``land_ventricle`` (Guccione material,
P2 tetrahedra, mean-dilatation volumetric penalty kappa = 1000 kPa, follower pressure, 10 load
steps, Newton with the automatic tangent) and prints the deformed z of the reference points
against the band of the published codes, with mesh sizes and wall times.

Usage: ``python benches/land.py [--beam-cells 20,2,2 40,4,4] [--ventricle-h 1.5 1] [--layers 2]`` (the scenes' defaults:
beam 20,2,2; ventricle h = 1.5 mm, which puts both apices in the published band, h = 2 does not;
``--layers N``: the ventricle meshed with N layers of tetrahedra through the wall, see
``afsi.meshes.ventricle``). The "Newton solves / failed" column counts the load increments Newton
solved and those it failed (and that were cut), ``Solid.static_stats``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import afsi

BANDS = {"beam (10, 0.5, 1)": (4.14, 4.20), "endocardial apex": (-26.9, -26.4), "epicardial apex": (-28.5, -28.1)}


def run(scene, overrides, points):
    sim = afsi.Simulation.from_scene(scene, overrides=overrides)
    t0 = time.perf_counter()
    summary = sim.run()
    wall = time.perf_counter() - t0
    z = sim.position_at(np.array(points, dtype=float))[:, 2]
    return sim, summary, wall, z


def solves(sim) -> str:
    st = sim.solid.static_stats
    return f"{st['solves']} / {st['failures']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beam-cells", nargs="*", default=["20,2,2", "40,4,4"])
    ap.add_argument("--ventricle-h", nargs="*", type=float, default=[1.5])
    ap.add_argument("--layers", type=int, default=None, help="layers of tetrahedra through the ventricle wall (default: gmsh's tetrahedra)")
    args = ap.parse_args()
    print("| problem | mesh | elements | nodes | Newton iterations | Newton solves / failed | wall s | point | z | band | in band |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for cells in args.beam_cells:
        c = [int(v) for v in cells.split(",")]
        sim, s, wall, z = run("land_beam", {"solid.mesh.cells": c}, [[10.0, 0.5, 1.0]])
        lo, hi = BANDS["beam (10, 0.5, 1)"]
        print(
            f"| 1 beam | {cells} P2 | {s['elements']} | {s['nodes']} | {sum(s['newton_iterations'])} | {solves(sim)} | {wall:.1f} | (10, 0.5, 1) | {z[0]:.3f} | [{lo}, {hi}] | {lo <= z[0] <= hi} |",
            flush=True,
        )
    for h in args.ventricle_h:
        overrides = {"solid.mesh.h": h} | ({} if args.layers is None else {"solid.mesh.layers": args.layers})
        sim, s, wall, z = run("land_ventricle", overrides, [[0.0, 0.0, -17.0], [0.0, 0.0, -20.0]])
        mesh = f"h = {h} P2" + ("" if args.layers is None else f", {args.layers} layers")
        for name, zz in zip(("endocardial apex", "epicardial apex"), z):
            lo, hi = BANDS[name]
            print(
                f"| 2 ventricle | {mesh} | {s['elements']} | {s['nodes']} | {sum(s['newton_iterations'])} | {solves(sim)} | {wall:.1f} | {name} | {zz:.3f} | [{lo}, {hi}] | {lo <= zz <= hi} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
