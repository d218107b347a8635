"""The 2D valve at its own resolution with each coupled integrator, side by side in one run.

Runs the ``valve2d`` scene (256 x 64 cells, the full 3 s unless ``--end``) once with the explicit
integrator at its step (forward Euler at 4e-5, the scene's own) and once with ``semi_implicit`` at
``--dt`` (default 5e-4, the recommended step), one after the other on this machine, and prints
for each the wall time, ms per step, the phases' costs and the last cycle's four tip extrema
against Kamensky et al. 2015, then the ratio of the wall times. Writes ``valve_integrators.json``
(and each run's ``tip.csv``) to ``--out``.

    .venv/bin/python benches/valve_integrators.py --out /tmp/vi                 # about 25 minutes
    .venv/bin/python benches/valve_integrators.py --end 0.1 --out /tmp/vi_short  # a quick look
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

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from valve2d import last_cycle_extrema  # noqa: E402


def run(integrator: str, dt: float, end: float, out: str, every_time: float = 2e-4) -> dict:
    sim = Simulation.from_scene(
        "valve2d", {"coupling.integrator": integrator, "time.dt": dt, "time.end": end, "output.frames": 0, "time.stability_check": "off"}
    )
    tip = np.array([sim.scene["probes"]["tip"]["point"]], dtype=float)
    every = max(int(round(every_time / dt)), 1)
    rows = [(0.0, 0.0, 0.0)]

    def probe(s: Simulation) -> None:
        if s.step_count % every == 0:
            d = s.position_at(tip)[0] - tip[0]
            rows.append((s.fluid.t, d[0], d[1]))

    t0 = time.perf_counter()
    summary = sim.run(progress=probe)
    wall = time.perf_counter() - t0
    data = np.array(rows)
    os.makedirs(out, exist_ok=True)
    np.savetxt(os.path.join(out, "tip.csv"), data, delimiter=",", header="time,tip_dx,tip_dy", comments="")
    result = {"integrator": integrator, "dt": dt, "steps": sim.step_count, "wall_time_s": wall, "ms_per_step": 1e3 * wall / sim.step_count}
    result["cost"] = summary.get("cost", {})
    if end >= 1.0:
        ex = [*last_cycle_extrema(data[:, 0], data[:, 1], end), *last_cycle_extrema(data[:, 0], data[:, 2], end)]
        ref = [*last_cycle_extrema(*references.valve2d_curve("x", "kamensky2015_ale").T, 3.0)]
        ref += [*last_cycle_extrema(*references.valve2d_curve("y", "kamensky2015_ale").T, 3.0)]
        result["last_cycle"] = ex
        result["vs_kamensky"] = [(a - b) / b for a, b in zip(ex, ref)]
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--end", type=float, default=3.0)
    ap.add_argument("--dt", type=float, default=5e-4, help="the semi-implicit step")
    ap.add_argument("--explicit-dt", type=float, default=4e-5)
    args = ap.parse_args(argv)
    results = []
    for integrator, dt in (("euler", args.explicit_dt), ("semi_implicit", args.dt)):
        print(f"{integrator} at dt {dt:g} to t = {args.end:g} ...", flush=True)
        r = run(integrator, dt, args.end, os.path.join(args.out, integrator))
        results.append(r)
        phases = ", ".join(f"{k} {v['ms_per_step']:.1f}" for k, v in r["cost"].items())
        print(f"  {r['steps']} steps, {r['wall_time_s']:.0f} s ({r['ms_per_step']:.1f} ms/step: {phases})")
        if "last_cycle" in r:
            x1, x0, y1, y0 = r["last_cycle"]
            rel = ", ".join(f"{100 * v:+.1f}%" for v in r["vs_kamensky"])
            print(f"  last cycle: x max / min {x1:.4f} / {x0:.4f}, y max / min {y1:.4f} / {y0:.4f} (vs Kamensky et al.: {rel})")
    ratio = results[0]["wall_time_s"] / results[1]["wall_time_s"]
    print(f"\nwall time, explicit / semi-implicit: {ratio:.2f}")
    with open(os.path.join(args.out, "valve_integrators.json"), "w") as fh:
        json.dump({"runs": results, "ratio": ratio, "cpus": os.cpu_count()}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
