#!/usr/bin/env python3
"""The fluid on a lattice split over MPI ranks: 1 rank against 2 ranks, side by side in one run.

    .venv-dolfinx/bin/python benches/mpi_scaling.py [--cells 64] [--steps 10] [--ventricle-steps 5] [--skip-ventricle]

1. **The fluid step** at ventricle3d's fluid settings (the box 4 x 4 x 4.4 cm, no slip on every
   face, Q2/Q1 on ``--cells``^3 cells, rho 1, mu 0.04, dt 5e-5, Chorin, skew-symmetric AB3
   convection; no solid), from a random velocity field, on
   :class:`afsi.backends.lattice.SlabFluidSpaces` under ``mpirun -n 1`` and ``mpirun -n 2`` (one
   thread per rank), and for reference the scikit-fem spaces in one process on 1 and on 2 threads.
   After two warm-up steps, ``--steps`` steps are timed (the slowest rank's mean). Each rank's
   memory: the growth of its resident set from before the spaces are built to its peak after the
   steps (``ru_maxrss``), and the lattice vectors it holds (velocity and pressure, one copy each).
   The bytes each rank sent per step, counted in the spaces' transposes and halo exchanges, beside
   :func:`afsi.backends.lattice.communication_bytes`'s model.
2. **The paper-scale ventricle step** (``afsi run ventricle3d --backend dolfinx`` with
   ``fluid.cells=[64,64,64]`` and ``solid.mesh.h=0.1``, the scene's other settings, through
   benches/backends.py's runner: no time-series output, rank 0's phase costs, the time-stepping
   loop only) on 1 and on 2 ranks.

Prints markdown tables and the 2-rank / 1-rank ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ENV = {
    "OMPI_ALLOW_RUN_AS_ROOT": "1",
    "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "OMPI_MCA_rmaps_base_oversubscribe": "1",
}
BOX = ((-2.0, -2.0, -3.6), (2.0, 2.0, 0.8))


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _fluid(spaces):
    from afsi.fluid import ProjectionFluid

    bcs = {f: ("noslip",) for f in spaces.faces}
    return ProjectionFluid(spaces, scheme="chorin", rho=1.0, mu=0.04, dt=5e-5, bcs=bcs, convection_form="skew", convection_scheme="ab3")


def _random_start(f, spaces) -> None:
    import numpy as np

    u = 0.1 * np.random.default_rng(0).standard_normal((spaces.dim, spaces.velocity_grid.num_nodes))
    f.u = spaces.from_lattice(u)
    for dofs in (spaces.face_dofs(face) for face in spaces.faces):
        f.u[:, dofs] = 0.0


def worker(cells: int, steps: int, out: str, serial: bool) -> None:
    """One case, in this process (under mpirun unless ``serial``): writes a JSON of its figures."""
    import numpy as np

    from afsi.run.memory import keep_freed_memory, single_threaded_blas

    keep_freed_memory()
    comm = None
    if not serial:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    base = _rss_bytes()
    if serial:
        from afsi.backends.skfem import BoxFluidSpaces

        spaces = BoxFluidSpaces(*BOX, (cells,) * 3, 2)
    else:
        from afsi.backends.lattice import SlabFluidSpaces

        spaces = SlabFluidSpaces(*BOX, (cells,) * 3, 2, comm=comm)
    f = _fluid(spaces)
    _random_start(f, spaces)
    with single_threaded_blas():
        for _ in range(2):
            f.step()
        sent0 = dict(getattr(spaces, "bytes_sent", {}))
        if comm is not None:
            comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            f.step()
        if comm is not None:
            comm.Barrier()
        step = (time.perf_counter() - t0) / steps
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sent = {k: (v - sent0.get(k, 0)) / steps for k, v in getattr(spaces, "bytes_sent", {}).items()}
    held = 8 * (f.u.size + f.p.size)
    mine = {"step_ms": 1e3 * step, "growth": peak - base, "held": held, "sent": sent, "n_velocity": int(spaces.n_velocity)}
    every = [mine] if comm is None else comm.gather(mine, root=0)
    if comm is None or comm.rank == 0:
        with open(out, "w") as fh:
            json.dump(every, fh)
    del np


def _case(command: list, args: list, threads: int, work: str, label: str) -> list:
    out = os.path.join(work, label.replace(" ", "_") + ".json")
    env = dict(os.environ, **ENV, RAYON_NUM_THREADS=str(threads))
    proc = subprocess.run(command + [__file__, "--worker", out, *args], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{label} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    with open(out) as fh:
        return json.load(fh)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=64)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--ventricle-steps", type=int, default=5)
    ap.add_argument("--skip-ventricle", action="store_true")
    ap.add_argument("--skip-serial", action="store_true", help="leave out the scikit-fem reference cases")
    ap.add_argument("--worker", metavar="OUT", help=argparse.SUPPRESS)
    ap.add_argument("--serial", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.cells, args.steps, args.worker, args.serial)
        return
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        raise SystemExit("mpirun is missing (install mpi-default-bin)")
    from afsi.backends.lattice import communication_bytes

    work = tempfile.mkdtemp(prefix="afsi-mpi-")
    py = sys.executable
    common = ["--cells", str(args.cells), "--steps", str(args.steps)]
    cases = [("lattice, 1 rank", [mpirun, "-n", "1", py], common, 1), ("lattice, 2 ranks", [mpirun, "-n", "2", py], common, 1)]
    if not args.skip_serial:
        cases += [("scikit-fem, 1 thread", [py], common + ["--serial"], 1), ("scikit-fem, 2 threads", [py], common + ["--serial"], 2)]
    rows = {}
    for label, command, extra, threads in cases:
        rows[label] = _case(command, extra, threads, work, label)
        print(f"  {label}: {max(r['step_ms'] for r in rows[label]):.0f} ms a step", file=sys.stderr, flush=True)
    mib = 2.0**20
    print(f"fluid step, {args.cells}^3 Q2/Q1 cells, ventricle3d's fluid, {args.steps} steps (slowest rank):\n")
    print(
        "| case | ms a step | memory growth per rank (MiB) | lattice vectors held per rank (MiB) | bytes sent per step and rank (MiB) | model (MiB) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for label, rs in rows.items():
        step = max(r["step_ms"] for r in rs)
        growth = " / ".join(f"{r['growth'] / mib:.0f}" for r in rs)
        held = " / ".join(f"{r['held'] / mib:.0f}" for r in rs)
        sent = " / ".join(f"{sum(r['sent'].values()) / mib:.1f}" for r in rs) if rs[0]["sent"] else "-"
        ranks = len(rs) if label.startswith("lattice") else 1
        model = " / ".join(f"{b / mib:.1f}" for b in communication_bytes((args.cells,) * 3, 2, ranks)["per_rank"]) if ranks > 1 else "-"
        print(f"| {label} | {step:.0f} | {growth} | {held} | {sent} | {model} |")
    one, two = rows["lattice, 1 rank"], rows["lattice, 2 ranks"]
    print(f"\n2 ranks: {max(r['step_ms'] for r in one) / max(r['step_ms'] for r in two):.2f}x faster than 1 rank (the fluid step)")
    for r, rank in zip(two, range(len(two))):
        print(f"rank {rank} sent per step: " + ", ".join(f"{k} {v / mib:.2f} MiB" for k, v in r["sent"].items()))
    model = communication_bytes((args.cells,) * 3, 2, 2)
    print(f"model, the busiest rank per step: transposes {model['transposes'] / mib:.2f} MiB, halos {model['halos'] / mib:.2f} MiB")
    if args.skip_ventricle:
        shutil.rmtree(work, ignore_errors=True)
        return
    sys.path.insert(0, HERE)
    from backends import DOLFINX_AFSI, PHASES, run_case

    sets = ["fluid.cells=[64,64,64]", "solid.mesh.h=0.1", 'backend="dolfinx"']
    vrows = []
    for label, n in (("dolfinx lattice, 1 rank", 1), ("dolfinx lattice, 2 ranks", 2)):
        vrows.append(run_case(label, [mpirun, "-n", str(n), DOLFINX_AFSI], "ventricle3d", sets, args.ventricle_steps, 5e-5, work, 1))
        print(f"  {label}: {vrows[-1]['total_ms']:.0f} ms a step", file=sys.stderr, flush=True)
    cols = ("total_ms",) + PHASES
    print(f"\nventricle3d at the paper's scale (64^3, h 0.1), {args.ventricle_steps} steps of dt 5e-5, ms per step (rank 0):\n")
    print("| case | " + " | ".join("total" if c == "total_ms" else c for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for r in vrows:
        print(f"| {r['case']} | " + " | ".join(f"{r[c]:.0f}" for c in cols) + " |")
    a, b = vrows
    print(
        f"\n2 ranks: {a['total_ms'] / b['total_ms']:.2f}x faster than 1 rank (the ventricle step; fluid {a['fluid solve'] / b['fluid solve']:.2f}x)"
    )
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
