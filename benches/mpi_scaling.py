#!/usr/bin/env python3
"""The fluid on a lattice split over MPI ranks: 1 rank against 2 ranks, side by side in one run.

    .venv-dolfinx/bin/python benches/mpi_scaling.py [--cells 64] [--steps 10] [--ventricle-steps 5] [--skip-ventricle]

1. **The fluid step** at ventricle3d's fluid settings (the box 4 x 4 x 4.4 cm, no slip on every
   face, Q2/Q1 on ``--cells``^3 cells, rho 1, mu 0.04, dt 5e-5, Chorin, skew-symmetric AB3
   convection; no solid), from a random velocity field, on
   :class:`afsi.backends.lattice.SlabFluidSpaces` under ``mpirun -n 1`` and ``mpirun -n 2`` (one
   thread per rank), and for reference the scikit-fem spaces in one process on 1 and on 2 threads.
   After two warm-up steps, ``--steps`` steps are timed (the slowest rank's mean); the cases run
   in turn ``--repeat`` times and each case's median run is shown. Each rank's
   memory: the growth of its resident set from before the spaces are built to its peak after the
   steps (``ru_maxrss``), and the lattice vectors it holds (velocity and pressure, one copy each).
   The bytes each rank sent per step, counted in the spaces' transposes and halo exchanges, beside
   :func:`afsi.backends.lattice.communication_bytes`'s model.
2. **The paper-scale ventricle step** (``afsi run ventricle3d --backend dolfinx`` with
   ``fluid.cells=[64,64,64]`` and ``solid.mesh.h=0.1``, the scene's other settings, through
   benches/backends.py's runner: no time-series output, rank 0's phase costs, the time-stepping
   loop only) on 1 and on 2 ranks, in turn ``--repeat`` times, the median run of each.

3. With ``--project``: a projected strong- and weak-scaling table to 64 ranks for 128^3 and 256^3
   cells. The compute per rank is fitted to this run's one-rank fluid steps at ``--cells`` and
   half of it (``t = a V + b V (n_y + n_z)`` for ``V`` velocity nodes on the rank's extended cells:
   the kernels' work per node, and the fast diagonalization's dense contractions across the slab,
   which grow with the lattice's width); the memory per rank from the measured growth per node;
   the communication from :func:`afsi.backends.lattice.communication_bytes` (the busiest rank)
   at ``--bandwidth`` bytes/s, and :func:`messages` at ``--latency`` s each. Assumed: one rank
   per node, the network's injection bandwidth shared by nothing else, no overlap of
   communication and computation, the all-to-all without contention; the solid and the coupling
   are not in it.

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


def messages(ranks: int) -> int:
    """Messages the busiest rank sends in one fluid step: two transposes per solve (three
    solves) of ``P - 1`` messages each, one halo message per neighbour and operator application
    (four a step), one ghost plane per solve."""
    if ranks < 2:
        return 0
    neighbours = 1 if ranks == 2 else 2
    return 3 * 2 * (ranks - 1) + 4 * neighbours + 3


def project(fit: dict, bandwidth: float, latency: float) -> str:
    """The projected table (module notes, item 3) as markdown."""
    import numpy as np

    from afsi.backends.lattice import communication_bytes, extended_cells, split_cells

    def rank_nodes(cells: int, ranks: int) -> tuple[float, int]:
        cuts = split_cells(cells, ranks) if ranks > 1 else [0, cells]
        widest = max(e1 - e0 for e0, e1 in (extended_cells(cuts, r) for r in range(len(cuts) - 1)))
        return float((2 * widest + 1) * (2 * cells + 1) ** 2), 2 * cells + 1

    # t = a V + b V (ny + nz): fitted to the two measured one-rank steps
    (n1, t1), (n2, t2) = sorted(fit["steps"].items())
    v1, v2 = (2 * n1 + 1) ** 3, (2 * n2 + 1) ** 3
    A = np.array([[v1, v1 * 2 * (2 * n1 + 1)], [v2, v2 * 2 * (2 * n2 + 1)]], dtype=float)
    a, b = np.linalg.solve(A, np.array([t1, t2]) / 1e3)
    per_node = fit["bytes_per_node"]
    lines = [
        f"compute fit: {a * 1e9:.1f} ns per velocity node + {b * 1e12:.2f} ps per node and lattice width (this machine's core); "
        f"memory {per_node:.0f} bytes per velocity node; network {bandwidth / 1e9:g} GB/s, {latency * 1e6:g} us a message\n",
        "| cells | ranks | cells per rank | memory per rank | compute (s) | communication (s) | step (s) | speed-up | efficiency |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def row(cells: int, ranks: int, base: float | None) -> tuple[str, float]:
        nodes, width = rank_nodes(cells, ranks)
        compute = a * nodes + b * nodes * 2 * width
        comm = communication_bytes((cells,) * 3, 2, ranks)["total"] / bandwidth + messages(ranks) * latency
        step = compute + comm
        speed = (base / step) if base else 1.0
        mem = per_node * nodes / 2**30
        cells_rank = cells**3 / ranks
        return (
            f"| {cells}^3 | {ranks} | {cells_rank:,.0f} | {mem:.1f} GiB | {compute:.2f} | {comm:.3f} | {step:.2f} | {speed:.1f}x | {speed / ranks:.0%} |",
            step,
        )

    for cells in (128, 256):
        base = None
        for ranks in (1, 2, 4, 8, 16, 32, 64):
            text, step = row(cells, ranks, base)
            base = base or step
            lines.append(text)
    lines += [
        "",
        "weak scaling (64^3 cells per rank; the efficiency is the one-rank step over this one):",
        "",
        "| cells | ranks | cells per rank | memory per rank | compute (s) | communication (s) | step (s) | weak efficiency |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    base = None
    for cells, ranks in ((64, 1), (128, 8), (256, 64)):
        text, step = row(cells, ranks, None)
        base = base or step
        lines.append(text.rsplit("|", 3)[0] + f"| {base / step:.0%} |")
    return "\n".join(lines)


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
    ap.add_argument("--repeat", type=int, default=3, help="runs of each case, in turn; the median one is shown (default 3)")
    ap.add_argument("--skip-serial", action="store_true", help="leave out the scikit-fem reference cases")
    ap.add_argument("--project", action="store_true", help="the projected scaling table (one more one-rank case, at half the cells)")
    ap.add_argument("--bandwidth", type=float, default=12.5e9, help="network bytes/s per rank for --project (default 12.5e9: 100 Gb/s)")
    ap.add_argument("--latency", type=float, default=2e-6, help="seconds a message for --project (default 2e-6)")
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
    # the cases in turn, --repeat times (this machine's speed drifts): each case's median repeat
    tries: dict[str, list] = {label: [] for label, *_ in cases}
    for _ in range(args.repeat):
        for label, command, extra, threads in cases:
            tries[label].append(_case(command, extra, threads, work, label))
            print(f"  {label}: {max(r['step_ms'] for r in tries[label][-1]):.0f} ms a step", file=sys.stderr, flush=True)
    for label, got in tries.items():
        rows[label] = sorted(got, key=lambda rs: max(r["step_ms"] for r in rs))[len(got) // 2]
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
    if args.project:
        half = ["--cells", str(args.cells // 2), "--steps", str(args.steps)]
        small = _case([mpirun, "-n", "1", py], half, 1, work, "lattice, 1 rank, half")
        fit = {
            "steps": {args.cells: max(r["step_ms"] for r in one), args.cells // 2: small[0]["step_ms"]},
            "bytes_per_node": one[0]["growth"] / one[0]["n_velocity"],
        }
        print(
            f"\nprojected (one-rank steps measured: {args.cells}^3 {fit['steps'][args.cells]:.0f} ms, {args.cells // 2}^3 {fit['steps'][args.cells // 2]:.0f} ms):\n"
        )
        print(project(fit, args.bandwidth, args.latency))
    if args.skip_ventricle:
        shutil.rmtree(work, ignore_errors=True)
        return
    sys.path.insert(0, HERE)
    from backends import DOLFINX_AFSI, PHASES, run_case

    sets = ["fluid.cells=[64,64,64]", "solid.mesh.h=0.1", 'backend="dolfinx"']
    vtries: dict[str, list] = {"dolfinx lattice, 1 rank": [], "dolfinx lattice, 2 ranks": []}
    for _ in range(args.repeat):
        for label, n in (("dolfinx lattice, 1 rank", 1), ("dolfinx lattice, 2 ranks", 2)):
            vtries[label].append(run_case(label, [mpirun, "-n", str(n), DOLFINX_AFSI], "ventricle3d", sets, args.ventricle_steps, 5e-5, work, 1))
            print(f"  {label}: {vtries[label][-1]['total_ms']:.0f} ms a step", file=sys.stderr, flush=True)
    vrows = [sorted(got, key=lambda r: r["total_ms"])[len(got) // 2] for got in vtries.values()]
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
