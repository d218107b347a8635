"""The two back ends side by side: the per-step cost of each phase of the same scene on scikit-fem
and on dolfinx, and the coupling and total cost per step of dolfinx on 1 and 2 MPI ranks.

    .venv-dolfinx/bin/python benches/backends.py [--scene valve2d] [--set KEY=VALUE ...] [--steps 200]
        [--skfem-afsi PATH] [--dolfinx-afsi PATH]

Every case is an ``afsi run`` in a subprocess (``mpirun -n N`` for the dolfinx cases) with no
time-series output (``output.frames=0``, no pictures); the cost per phase is rank 0's, read from the run's
summary.json (the phases that include an MPI reduction also hold the waiting for the slower
rank). The set-up (meshes, assembly, JIT compilation) is excluded: the figures are the run's
time-stepping loop only. Writes the table to stdout and, with ``--json FILE``, as JSON, and the
ratios of the fluid step (the ``fluid solve`` phase) and of the whole step of dolfinx on 1 and 2
ranks to scikit-fem's. The ``afsi`` executables default to the repository's ``.venv`` and
``.venv-dolfinx``; the subprocesses inherit the environment (``PYTHONPATH`` included).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SKFEM_AFSI = os.path.join(ROOT, ".venv", "bin", "afsi")
DOLFINX_AFSI = os.path.join(ROOT, ".venv-dolfinx", "bin", "afsi")
PHASES = ("fluid solve", "force", "spreading", "interpolation", "output", "other")
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1", "OMP_NUM_THREADS": "1"}


def run_case(label: str, command: list, scene: str, sets: list, steps: int, dt: float, work: str, threads: int) -> dict:
    out = os.path.join(work, label.replace(" ", "_"))
    args = command + [
        "run",
        scene,
        "--out",
        out,
        "--force",
        "--set",
        "output.frames=0",
        "--set",
        "output.pictures=false",  # no frames to draw them from
        "--set",
        f"output.checkpoint_every={10**9}",
        "--set",
        f"time.end={steps * dt!r}",
        "--set",
        f"time.dt={dt!r}",
    ]
    for s in sets:
        args += ["--set", s]
    env = dict(os.environ, **MPI_ENV, RAYON_NUM_THREADS=str(threads))
    proc = subprocess.run(args, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{label}: {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    with open(os.path.join(out, "summary.json")) as fh:
        summary = json.load(fh)["summary"]
    cost = summary["cost"]
    row = {"case": label, "steps": summary["steps"], "total_ms": 1e3 * summary["wall_time_s"] / summary["steps"]}
    for p in PHASES:
        row[p] = cost.get(p, {}).get("ms_per_step", 0.0)
    row["coupling"] = row["spreading"] + row["interpolation"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="valve2d")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--dt", type=float, default=4e-5)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--skfem-afsi", default=SKFEM_AFSI, metavar="PATH", help="the afsi executable of the scikit-fem environment")
    ap.add_argument("--dolfinx-afsi", default=DOLFINX_AFSI, metavar="PATH", help="the afsi executable of the dolfinx environment")
    args = ap.parse_args()
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        raise SystemExit("mpirun is missing (install mpi-default-bin)")
    for exe in (args.skfem_afsi, args.dolfinx_afsi):
        if not os.path.exists(exe):
            raise SystemExit(f"{exe} is missing: run `make develop develop-dolfinx`")
    work = tempfile.mkdtemp(prefix="afsi-backends-")
    # One thread per process in every case, so that 2 ranks use the machine's 2 cores as 2
    # threads would: the comparison is of processes, not of a threaded core against MPI.
    cases = [
        ("skfem", [args.skfem_afsi], 1),
        ("dolfinx 1 rank", [mpirun, "-n", "1", args.dolfinx_afsi], 1),
        ("dolfinx 2 ranks", [mpirun, "-n", "2", args.dolfinx_afsi], 1),
    ]
    rows = []
    for label, command, threads in cases:
        sets = args.set + (['backend="dolfinx"'] if "dolfinx" in label else [])
        rows.append(run_case(label, command, args.scene, sets, args.steps, args.dt, work, threads))
        print(f"  {label}: {rows[-1]['total_ms']:.2f} ms/step", file=sys.stderr, flush=True)
    cols = ("total_ms",) + PHASES + ("coupling",)
    print(f"{args.scene} {' '.join(args.set)}, {args.steps} steps of dt {args.dt:g}, ms per step (rank 0):")
    print("| case | " + " | ".join("total" if c == "total_ms" else c for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for r in rows:
        print(f"| {r['case']} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " |")
    sk, one, two = rows[0], rows[1], rows[2]
    print(
        f"\ndolfinx / scikit-fem: fluid solve {one['fluid solve'] / max(sk['fluid solve'], 1e-12):.2f}x on 1 rank, "
        f"{two['fluid solve'] / max(sk['fluid solve'], 1e-12):.2f}x on 2 ranks; whole step {one['total_ms'] / sk['total_ms']:.2f}x on 1 rank, "
        f"{two['total_ms'] / sk['total_ms']:.2f}x on 2 ranks"
    )
    print(
        f"2 ranks / 1 rank (dolfinx): total {two['total_ms'] / one['total_ms']:.2f}x, coupling {two['coupling'] / max(one['coupling'], 1e-12):.2f}x, "
        f"fluid solve {two['fluid solve'] / max(one['fluid solve'], 1e-12):.2f}x, force {two['force'] / max(one['force'], 1e-12):.2f}x"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"scene": args.scene, "set": args.set, "steps": args.steps, "dt": args.dt, "rows": rows}, fh, indent=2)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
