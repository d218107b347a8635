"""The 2D idealized heart valve against the published tip curves: the verification run.

Runs the built-in ``valve2d`` scene (or ``valve2d_fibres``) with ``--set`` overrides, records the
top-leaflet tip displacement every ``--every`` steps, and compares the extrema over the last
cycle (t in [end - 1, end]) with the Kamensky et al. 2015 and Black & Park 2025 curves of
``afsi.references`` (``valve2d/*``). Writes ``tip.csv`` and ``comparison.json`` to ``--out``; prints a table.

    .venv/bin/python benches/valve2d.py --out /tmp/valve2d                  # paper resolution, 3 s
    .venv/bin/python benches/valve2d.py --set fluid.cells=[128,32] --out /tmp/v128
    .venv/bin/python benches/valve2d.py --scene valve2d_fibres --set solid.fibre_angle=60 --out /tmp/f60
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from afsi import references
from afsi.run import Simulation
from afsi.scene import parse_overrides as _overrides


def last_cycle_extrema(t: np.ndarray, v: np.ndarray, end: float) -> tuple:
    sel = t >= end - 1.0 - 1e-12
    return float(v[sel].max()), float(v[sel].min())


def plot(out: str, scene: dict) -> str:
    """``tip.png``: our tip curves over the scene's reference curves."""
    from afsi import output

    refs = {col: [(os.path.basename(src), references.load(src)) for src in srcs] for col, srcs in scene.get("reference", {}).items()}
    title = f"{scene['fluid']['cells'][0]} x {scene['fluid']['cells'][1]} cells, dt {scene['time']['dt']:g}"
    return output.plot_probes(os.path.join(out, "tip.csv"), os.path.join(out, "tip.png"), references=refs, title=title)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="valve2d")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", required=True)
    ap.add_argument("--every", type=int, default=10, help="probe every N steps")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sim = Simulation.from_scene(args.scene, _overrides(args.set))
    tip_ref = np.array([sim.scene["probes"]["tip"]["point"]], dtype=float)
    end = sim.scene["time"]["end"]
    rows = [(0.0, 0.0, 0.0)]
    t0 = time.perf_counter()

    def probe(s: Simulation) -> None:
        if s.step_count % args.every == 0:
            d = s.position_at(tip_ref)[0] - tip_ref[0]
            rows.append((s.fluid.t, d[0], d[1]))
            if s.step_count % (args.every * 500) == 0:
                el = time.perf_counter() - t0
                print(f"t = {s.fluid.t:.4f}  tip = ({d[0]:+.4f}, {d[1]:+.4f})  wall {el:.0f} s", flush=True)

    try:
        summary = sim.run(progress=probe)
        failed = None
    except Exception as e:  # noqa: BLE001 - recorded with the partial curve
        summary, failed = sim.summary(), f"{type(e).__name__}: {e}"
    wall = time.perf_counter() - t0
    data = np.array(rows)
    np.savetxt(os.path.join(args.out, "tip.csv"), data, delimiter=",", header="time,tip_dx,tip_dy", comments="")
    plot(args.out, sim.scene)
    result = {"scene": sim.scene, "wall_time_s": wall, "steps": sim.step_count, "failed": failed, "summary": summary}
    if failed is None and end >= 1.0:
        ours = {"x": last_cycle_extrema(data[:, 0], data[:, 1], end), "y": last_cycle_extrema(data[:, 0], data[:, 2], end)}
        result["last_cycle"] = {"ours": ours, "reference": {}}
        print(f"\nlast cycle (t in [{end - 1:g}, {end:g}] s), wall time {wall:.0f} s ({1e3 * wall / max(sim.step_count, 1):.1f} ms/step)")
        print(f"{'curve':32s} {'x max':>8s} {'x min':>8s} {'y max':>8s} {'y min':>8s}")
        print(f"{'afsi':32s} {ours['x'][0]:8.3f} {ours['x'][1]:8.3f} {ours['y'][0]:8.3f} {ours['y'][1]:8.3f}")
        for src in references.VALVE2D_SOURCES:
            ex = {c: last_cycle_extrema(*references.valve2d_curve(c, src).T, 3.0) for c in ("x", "y")}
            rel = [(o - r) / r for c in ("x", "y") for o, r in zip(ours[c], ex[c])]
            result["last_cycle"]["reference"][src] = {"extrema": ex, "relative_difference": rel}
            print(
                f"{src:32s} {ex['x'][0]:8.3f} {ex['x'][1]:8.3f} {ex['y'][0]:8.3f} {ex['y'][1]:8.3f}   "
                f"ours vs it: {', '.join(f'{100 * r:+.1f}%' for r in rel)}"
            )
    elif failed:
        print(f"run failed: {failed}", file=sys.stderr)
    with open(os.path.join(args.out, "comparison.json"), "w") as fh:
        json.dump(result, fh, indent=2, default=float)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
