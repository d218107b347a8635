#!/usr/bin/env python3
"""ventricle3d at the AFSI paper's resolution: the per-phase cost of a short window of steps on
both back ends, and the projected time of the paper's full run.

    .venv-dolfinx/bin/python benches/ventricle_paper.py [--steps 10] [--set KEY=VALUE ...] [--skip-dolfinx]

The paper's resolution: 64^3 fluid cells (Q2/Q1) and the ventricle's P2 mesh at h = 0.1 cm
(17,958 tetrahedra here; the paper has 17,879). Cases, each an ``afsi run ventricle3d`` in a
subprocess (benches/backends.py's runner: no time-series output, rank 0's phase costs from
summary.json, the time-stepping loop only): scikit-fem on 2 threads and on 1 thread, dolfinx on 1
and on 2 MPI ranks of 1 thread each. ``total`` is the stepping, ``output`` apart (here the probes
and the checkpoint a run writes at its end, a one-off in so short a window). ``set-up`` is the
rest of the process' wall time (meshes, operators, factorizations, JIT compilation, the outputs).
The projection multiplies the cost per step by the
steps of the paper's run (3 s at its dt 1e-4: 30,000 steps) and of the scene's own dt (the scene
runs at dt 5e-5: docs/coupling.md says why), and adds the set-up.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

from backends import DOLFINX_AFSI, PHASES, SKFEM_AFSI, run_case

PAPER = ["fluid.cells=[64,64,64]", "solid.mesh.h=0.1"]
PAPER_END, PAPER_DT, SCENE_DT = 3.0, 1.0e-4, 5.0e-5


def duration(s: float) -> str:
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.1f} min"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--skip-dolfinx", action="store_true", help="the scikit-fem cases only")
    args = ap.parse_args()
    mpirun = shutil.which("mpirun")
    cases = [("skfem, 2 threads", [SKFEM_AFSI], 2), ("skfem, 1 thread", [SKFEM_AFSI], 1)]
    if not args.skip_dolfinx:
        if mpirun is None or not os.path.exists(DOLFINX_AFSI):
            raise SystemExit("dolfinx cases need mpirun and .venv-dolfinx (`make develop-dolfinx`), or --skip-dolfinx")
        cases += [("dolfinx, 1 rank", [mpirun, "-n", "1", DOLFINX_AFSI], 1), ("dolfinx, 2 ranks", [mpirun, "-n", "2", DOLFINX_AFSI], 1)]
    work = tempfile.mkdtemp(prefix="afsi-ventricle-paper-")
    rows = []
    for label, command, threads in cases:
        sets = PAPER + args.set + (['backend="dolfinx"'] if "dolfinx" in label else [])
        t0 = time.perf_counter()
        row = run_case(label, command, "ventricle3d", sets, args.steps, SCENE_DT, work, threads)
        row["setup_s"] = time.perf_counter() - t0 - row["total_ms"] * row["steps"] / 1e3
        rows.append(row)
        print(f"  {label}: {row['total_ms']:.0f} ms/step, set-up {row['setup_s']:.0f} s", file=sys.stderr, flush=True)
    shutil.rmtree(work, ignore_errors=True)
    print(f"ventricle3d {' '.join(PAPER + args.set)}, {args.steps} steps of dt {SCENE_DT:g}; ms per step (rank 0), set-up in s:")
    cols = ("total_ms",) + PHASES
    print(
        "| case | "
        + " | ".join("total" if c == "total_ms" else c for c in cols)
        + " | set-up | paper's run (30,000 steps) | at the scene's dt (60,000) |"
    )
    print("|---|" + "---:|" * (len(cols) + 3))
    for r in rows:
        paper = r["setup_s"] + r["total_ms"] / 1e3 * round(PAPER_END / PAPER_DT)
        scene = r["setup_s"] + r["total_ms"] / 1e3 * round(PAPER_END / SCENE_DT)
        cells = " | ".join(f"{r[c]:.0f}" for c in cols)
        print(f"| {r['case']} | {cells} | {r['setup_s']:.0f} | {duration(paper)} | {duration(scene)} |")
    fluid, force = rows[0]["fluid solve"], rows[0]["force"]
    print(f"\n{rows[0]['case']}: solid force / fluid solve = {force / max(fluid, 1e-12):.2f}")


if __name__ == "__main__":
    main()
