"""The ``afsi`` command.

``afsi run SCENE [--set key=value ...] [--backend skfem|dolfinx] [--out DIR] [--plan] [--force]``
    runs a built-in scene or a TOML file; ``--plan`` prints the operators that will run and stops.
    ``--backend`` picks the finite-element back end (the scene's ``backend`` key; default skfem).
    On dolfinx the run may be distributed: ``mpirun -n 2 afsi run SCENE --backend dolfinx``
    (rank 0 prints and writes the files; the outputs are the same as a serial run's).
``afsi run --resume DIR [--set key=value ...]``
    continues the run in DIR from its last checkpoint (``--set`` may change e.g. ``time.end`` or,
    after a failure, ``time.dt``).
``afsi accuracy SCENE --sweep key=v1,v2,... [--sweep ...] [--set ...] [--out DIR] [--force]``, ``afsi accuracy --study NAME``
    runs a grid of settings and writes the error against the scene's reference and the run time
    (accuracy.csv, accuracy.json, accuracy.png: see afsi.accuracy and docs/accuracy.md).
``afsi plot DIR [--field F] [--time T ...] [--frame N ...] [--slice z=0.2] [--mesh] [--animate [--format gif|mp4]] [--out DEST]``
    draws the run in DIR from its outputs (finished or still running): the field on the box with
    the deformed solid on top, one PNG per frame (default: the last), or all frames as an
    animation with the probe curves beside it (see afsi.pictures).
``afsi scenes [--show NAME | --keys]``
    lists the built-in scenes, prints one as a complete TOML file to copy and edit, or prints the
    reference of every scene key.

Outputs in ``--out DIR``: ``scene.toml`` (the resolved scene), ``fluid.xdmf``/``.h5`` and
``solid.xdmf``/``.h5`` (ParaView time series), ``probes.csv`` and ``probes.png`` (with the
scene's reference curves), ``checkpoint.npz`` (every ``output.checkpoint_every`` steps, and the
last good state when a run cannot go on), ``summary.json`` (with the per-phase cost, also printed).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from afsi.backends.base import BACKENDS
from afsi.errors import SceneError, SimulationError
from afsi.scene import BUILTIN, parse_overrides

__all__ = ["main"]


def _run(args: argparse.Namespace) -> int:
    from afsi.run import Run, cost_table

    overrides = parse_overrides(args.set or [])
    if args.backend:
        overrides["backend"] = args.backend
    if args.resume:
        if args.scene or args.out:
            raise SceneError("--resume DIR continues the run in DIR: give no SCENE and no --out")
        run = Run.resume(args.resume, overrides)
    else:
        if not args.scene:
            raise SceneError("afsi run needs a SCENE (a built-in name or a TOML file) or --resume DIR")
        # with --plan nothing is written: the output folder is not looked at
        run = Run.start(args.scene, overrides, out=None if args.plan else args.out, force=args.force)
    root = run.sim.rank == 0
    if args.plan:
        lines = run.plan()  # every rank: the time-step estimate reduces over the ranks
        if root:
            print("\n".join(lines))
        return 0
    summary = run.execute()
    if root:
        print(json.dumps({k: v for k, v in summary.items() if k != "cost"}, indent=2))
        print(cost_table(summary), file=sys.stderr)
    return 0


def _accuracy(args: argparse.Namespace) -> int:
    """``afsi accuracy``: a sweep of a scene, or a built-in study (afsi.accuracy)."""
    from afsi import accuracy

    overrides = parse_overrides(args.set or [])
    study = args.study or (args.scene if args.scene in accuracy.STUDIES and not args.sweep else None)
    if study is not None:
        if args.sweep:
            raise SceneError("--study runs the study's own sweeps: give no --sweep (or give a SCENE and --sweep)")
        out = args.out or f"accuracy-{study}"
        result = accuracy.run_study(study, out, force=args.force, extra_overrides=overrides)
    else:
        if not args.scene:
            raise SceneError(f"afsi accuracy needs a SCENE with --sweep key=v1,v2,..., or --study NAME ({', '.join(accuracy.STUDIES)})")
        out = args.out or f"accuracy-{os.path.basename(args.scene).removesuffix('.toml')}"
        result = accuracy.run_sweep(args.scene, accuracy.parse_sweeps(args.sweep or []), out, overrides=overrides, force=args.force)
    failed = sum(r["status"].startswith("failed") for r in result["runs"])
    print(f"afsi accuracy: {len(result['runs'])} runs ({failed} failed) in {out}: accuracy.csv, accuracy.json, accuracy.png", file=sys.stderr)
    return 0


def _plot(args: argparse.Namespace) -> int:
    """``afsi plot``: pictures of a run from its outputs (afsi.pictures)."""
    from afsi import pictures

    paths = pictures.pictures(
        args.dir,
        field=args.field,
        times=args.time,
        frames=args.frame,
        slice=args.slice,
        mesh=args.mesh,
        animate=args.animate,
        fmt=args.format,
        fps=args.fps,
        dest=args.out,
    )
    for p in paths:
        print(p)
    return 0


def _rank() -> int:
    """This process's MPI rank (0 without MPI; mpi4py only where it is already imported)."""
    mpi = sys.modules.get("mpi4py.MPI")
    return mpi.COMM_WORLD.rank if mpi is not None else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="afsi", description="immersed-boundary fluid-structure interaction")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene")
    r.add_argument("scene", nargs="?", help="built-in scene name or TOML file")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key (value as TOML)")
    r.add_argument("--out", metavar="DIR", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    r.add_argument("--plan", action="store_true", help="print the operators that will run, and stop")
    r.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    r.add_argument("--backend", choices=tuple(BACKENDS), help="finite-element back end (default: the scene's, else skfem)")
    ac = sub.add_parser("accuracy", help="error against the scene's reference and run time over a grid of settings")
    ac.add_argument("scene", nargs="?", help="built-in scene name, TOML file, or built-in study name")
    ac.add_argument("--sweep", action="append", metavar="KEY=V1,V2,...", help="values of a scene key to run (each as TOML; repeat for a grid)")
    ac.add_argument("--study", metavar="NAME", help="a built-in study (taylor_green, land_ventricle, ellipse_relaxation, valve_tip)")
    ac.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key in every run (value as TOML)")
    ac.add_argument("--out", metavar="DIR", help="output folder (default accuracy-SCENE)")
    ac.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    pl = sub.add_parser("plot", help="pictures of a run from its outputs: the field with the solid on top, or an animation")
    pl.add_argument("dir", metavar="DIR", help="the --out folder of an afsi run (finished or still running)")
    pl.add_argument("--field", help="speed (default), u, v, w, pressure or vorticity")
    pl.add_argument("--time", type=float, nargs="+", metavar="T", help="the frames nearest these times (default: the last frame)")
    pl.add_argument("--frame", type=int, nargs="+", metavar="N", help="frames by index (negative from the end)")
    pl.add_argument(
        "--slice", metavar="AXIS=VALUE", help="3D: the plane to draw, e.g. z=0.2 (default: the middle one normal to the box's shortest side)"
    )
    pl.add_argument("--mesh", action="store_true", help="draw the solid's element edges, not only its outline")
    pl.add_argument("--animate", action="store_true", help="all frames as an animation, the probe curves beside them")
    pl.add_argument("--format", default="gif", choices=("gif", "mp4"), help="the animation's format (mp4 needs imageio-ffmpeg)")
    pl.add_argument("--fps", type=int, default=8, help="the animation's frames a second")
    pl.add_argument("--out", metavar="DEST", help="the folder for the pictures (default: DIR)")
    sc = sub.add_parser("scenes", help="list the built-in scenes")
    sc.add_argument("--show", metavar="NAME", help="print a built-in scene as a TOML file")
    sc.add_argument("--keys", action="store_true", help="print the reference of every scene key (Markdown)")
    args = ap.parse_args(argv)
    try:
        if args.command == "scenes":
            if args.keys:
                from afsi.scene import key_reference

                print(key_reference(), end="")
                return 0
            if args.show:
                if args.show not in BUILTIN:
                    raise SceneError(f"unknown built-in scene {args.show!r}; built-in scenes: {', '.join(sorted(BUILTIN))}")
                from afsi.scene import builtin_text

                print(builtin_text(args.show), end="")
                return 0
            for name, sc_ in sorted(BUILTIN.items()):
                print(f"{name}: {sc_.get('description', '')}")
            return 0
        if args.command == "accuracy":
            return _accuracy(args)
        if args.command == "plot":
            return _plot(args)
        return _run(args)
    except (SceneError, SimulationError) as e:
        if _rank() == 0:
            print(f"afsi: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
