"""The valve's time error: runs of ``benches/valve2d.py`` at several steps against a reference run.

Each ``--runs`` folder and the ``--reference`` folder are outputs of ``benches/valve2d.py``
(``tip.csv``, ``comparison.json``) or of ``afsi run valve2d --out`` on the same fluid and solid
meshes. For each run: the last
cycle's four tip extrema (x max, x min, y max, y min), their differences from the reference run's
(relative), the largest pointwise difference of the tip curves over the last cycle, and the
observed order between successive steps, ``log(e1 / e2) / log(dt1 / dt2)`` of the largest
pointwise difference. Prints a Markdown table.

    for dt in 1e-3 5e-4 2.5e-4 1e-4; do
      .venv/bin/python benches/valve2d.py --set coupling.integrator='"semi_implicit"' --set time.dt=$dt \\
          --set time.stability_check='"off"' --out /tmp/si_$dt
    done
    .venv/bin/afsi run valve2d --set time.dt=2e-5 --set output.frames=2 --out /tmp/euler_2e-5   # the reference, about 50 minutes
    .venv/bin/python benches/valve_time_error.py --reference /tmp/euler_2e-5 --runs /tmp/si_*
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tomllib

import numpy as np


def load(folder: str) -> tuple[dict, np.ndarray]:
    """A run's scene, wall time and tip curve: a ``benches/valve2d.py`` folder, or an
    ``afsi run valve2d --out`` folder (``scene.toml``, ``summary.json``, ``probes.csv``)."""
    if os.path.exists(os.path.join(folder, "comparison.json")):
        with open(os.path.join(folder, "comparison.json")) as fh:
            info = json.load(fh)
        return info, np.loadtxt(os.path.join(folder, "tip.csv"), delimiter=",", skiprows=1)
    with open(os.path.join(folder, "scene.toml"), "rb") as fh:
        scene = tomllib.load(fh)
    with open(os.path.join(folder, "summary.json")) as fh:
        summary = json.load(fh)
    info = {"scene": scene, "wall_time_s": summary["summary"]["wall_time_s"], "failed": None}
    return info, np.loadtxt(os.path.join(folder, "probes.csv"), delimiter=",", skiprows=1)


def last_cycle(data: np.ndarray, end: float) -> tuple[np.ndarray, list[float]]:
    sel = data[:, 0] >= end - 1.0 - 1e-12
    d = data[sel]
    return d, [d[:, 1].max(), d[:, 1].min(), d[:, 2].max(), d[:, 2].min()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", required=True)
    ap.add_argument("--runs", nargs="+", required=True)
    args = ap.parse_args(argv)
    rinfo, rdata = load(args.reference)
    end = rinfo["scene"]["time"]["end"]
    rlast, rex = last_cycle(rdata, end)
    scale = np.abs(rlast[:, 1:]).max(axis=0)
    rows = []
    for folder in args.runs:
        info, data = load(folder)
        if info.get("failed"):
            rows.append((info["scene"]["time"]["dt"], info["scene"]["coupling"]["integrator"], None, None, info["failed"], info["wall_time_s"]))
            continue
        last, ex = last_cycle(data, end)
        rel = [(a - b) / abs(b) for a, b in zip(ex, rex)]
        pointwise = max(float(np.abs(np.interp(rlast[:, 0], last[:, 0], last[:, 1 + c]) - rlast[:, 1 + c]).max() / scale[c]) for c in (0, 1))
        rows.append((info["scene"]["time"]["dt"], info["scene"]["coupling"]["integrator"], rel, pointwise, "", info["wall_time_s"]))
    rows.sort(key=lambda r: -r[0])
    ref_dt = rinfo["scene"]["time"]["dt"]
    print(f"reference: {rinfo['scene']['coupling']['integrator']} at dt {ref_dt:g} ({args.reference}); last cycle t in [{end - 1:g}, {end:g}]")
    print(f"reference extrema: x max {rex[0]:.4f}, x min {rex[1]:.4f}, y max {rex[2]:.4f}, y min {rex[3]:.4f}\n")
    print("| integrator | dt | x max | x min | y max | y min | largest pointwise difference | observed order | wall time s |")
    print("|---|---|---|---|---|---|---|---|---|")
    prev = None
    for dt, integ, rel, pw, failed, wall in rows:
        if rel is None:
            print(f"| {integ} | {dt:g} | - | - | - | - | {failed[:60]} | - | {wall:.0f} |")
            prev = None
            continue
        order = f"{np.log(prev[1] / pw) / np.log(prev[0] / dt):.2f}" if prev is not None and pw > 0 else "-"
        cells = " | ".join(f"{100 * v:+.2f}%" for v in rel)
        print(f"| {integ} | {dt:g} | {cells} | {100 * pw:.2f}% | {order} | {wall:.0f} |")
        prev = (dt, pw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
