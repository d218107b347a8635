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
``afsi scenes [--show NAME]``
    lists the built-in scenes, or prints one as a complete TOML file to copy and edit.

Outputs in ``--out DIR``: ``scene.toml`` (the resolved scene), ``fluid.xdmf``/``.h5`` and
``solid.xdmf``/``.h5`` (ParaView time series), ``probes.csv`` and ``probes.png`` (with the
scene's reference curves), ``checkpoint.npz`` (every ``output.checkpoint_every`` steps, and the
last good state when a run cannot go on), ``summary.json`` (with the per-phase cost, also printed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
from typing import Any, Dict, List, Optional

import numpy as np

from afsi.scene import BUILTIN, SceneError
from afsi.simulation import Simulation, SimulationError

CHECKPOINT = "checkpoint.npz"


def _value(text: str) -> Any:
    """A --set value as TOML (numbers, booleans, arrays, quoted strings), else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _overrides(pairs: List[str]) -> Dict[str, Any]:
    out = {}
    for p in pairs:
        key, sep, text = p.partition("=")
        if not sep or not key:
            raise SceneError(f"--set needs key=value, got {p!r}")
        out[key.strip()] = _value(text.strip())
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return ("-" if v < 0 else "") + ("nan" if math.isnan(v) else "inf")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(a) for a in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(a)}" for k, a in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} to TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and "-" not in k[-1:] else json.dumps(k)


def scene_toml(scene: Dict[str, Any], name: Optional[str] = None) -> str:
    """A scene as a TOML file (the input format of ``afsi run FILE``): values first, tables as
    ``[a.b]`` sections, tables of values only one level down as inline tables."""
    lines = [f"# afsi scene{f' {name!r}' if name else ''}: {scene.get('description', '')}", "# run: afsi run FILE.toml --out DIR", ""]

    def table(d: Dict[str, Any], path: List[str]) -> None:
        inline = {k: v for k, v in d.items() if not isinstance(v, dict) or (path and not any(isinstance(a, dict) for a in v.values()) and len(path) >= 2)}
        if path and inline:
            lines.append(f"[{'.'.join(_toml_key(p) for p in path)}]")
        for k, v in inline.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        if inline:
            lines.append("")
        for k, v in d.items():
            if k not in inline:
                table(v, path + [k])

    table(scene, [])
    return "\n".join(lines)


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """One status line on stderr, redrawn at most every ``interval`` seconds: simulated time,
    step, ETA, cost per step, maximum velocity and CFL number (fluid runs). Silent on MPI ranks
    other than 0."""

    def __init__(self, sim: Simulation, stream=sys.stderr, interval: float = 0.5) -> None:
        if sim.rank != 0:
            stream = None
        self.sim, self.stream, self.interval = sim, stream, interval
        self.t0 = time.perf_counter()
        self.step0 = sim.step_count
        self.last = -1e9
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, sim: Simulation, force: bool = False) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        if not force and now - self.last < (self.interval if self.tty else 30.0):
            return
        self.last = now
        n, total = sim.step_count, sim.total_steps
        done = n - self.step0
        per = (now - self.t0) / done if done else float("nan")
        eta = per * (total - n)
        frac = n / total
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        end = sim.scene["time"]["end"]
        if sim.fluid is not None:
            umax = sim.max_velocity
            line = (f"t {sim.time:.5g}/{end:g}  step {n}/{total} [{bar}] {100 * frac:5.1f}%  ETA {_duration(eta)}  "
                    f"{1e3 * per:.1f} ms/step  max|u| {umax:.3g}  CFL {sim.cfl():.3f}")
        else:
            line = f"load step {n}/{total} [{bar}] {100 * frac:5.1f}%  ETA {_duration(eta)}  {per:.2f} s/step"
        print(("\r" if self.tty else "") + line + ("" if self.tty else "\n"), end="", file=self.stream, flush=True)

    def close(self) -> None:
        self(self.sim, force=True)
        if self.tty and self.stream is not None:
            print(file=self.stream)


class Outputs:
    """The files of a run in ``out``: time series, probes, checkpoints; costs go to ``output``.

    Every MPI rank calls it alike (the fluid fields and fluid probes are gathered for the files);
    rank 0 writes."""

    def __init__(self, sim: Simulation, out: str, resumed_from: Optional[int] = None, title: Optional[str] = None) -> None:
        from afsi import output  # noqa: PLC0415

        self.sim, self.out, self.title = sim, out, title
        root = sim.rank == 0
        o = sim.scene.get("output", {})
        total = sim.total_steps
        frames = o.get("frames", 20)
        self.every = o.get("every") or (max(total // frames, 1) if frames else 0)
        self.probe_every = o.get("probe_every", 1) if sim.probes else 0
        self.checkpoint_every = o.get("checkpoint_every") or max(total // 10, 1)
        suffix = "" if resumed_from is None else f"_from_{resumed_from}"
        self.fluid = output.FluidWriter(os.path.join(out, f"fluid{suffix}.xdmf"), sim.fluid.spaces) if root and sim.fluid is not None and self.every else None
        self.solid = output.SolidWriter(os.path.join(out, f"solid{suffix}.xdmf"), sim.solid.mesh) if root and sim.solid is not None and self.every else None
        self.probes = None
        if self.probe_every and root:
            path = os.path.join(out, "probes.csv")
            self.probes = output.ProbeCSV(path, sim.probe_columns, append=resumed_from is not None)
            if resumed_from is not None:
                self.probes.truncate_after(sim.time)
        if resumed_from is None:
            self.write(sim)

    def __call__(self, sim: Simulation) -> None:
        t0 = time.perf_counter()
        n = sim.step_count
        if self.every and (n % self.every == 0 or n == sim.total_steps):
            self.write(sim, probes=False)
        if self.probe_every and n % self.probe_every == 0:
            values = sim.probe_values()
            if self.probes is not None:
                self.probes.write(sim.time, values)
        if n % self.checkpoint_every == 0 or n == sim.total_steps:
            sim.save(os.path.join(self.out, CHECKPOINT))
        sim.timers["output"] += time.perf_counter() - t0

    def write(self, sim: Simulation, probes: bool = True) -> None:
        if sim.fluid is not None and self.every:
            sp = sim.fluid.spaces
            u, p = sp.to_lattice(sim.fluid.u), sp.to_lattice(sim.fluid.p, "pressure")
            if self.fluid is not None:
                self.fluid.write(sim.time, u, p)
        if self.solid is not None:
            self.solid.write(sim.time, sim.solid.u.reshape(-1, sim.solid.dim))
        if probes and self.probe_every:
            values = sim.probe_values()
            if self.probes is not None:
                self.probes.write(sim.time, values)

    def close(self) -> None:
        for w in (self.fluid, self.solid, self.probes):
            if w is not None:
                w.close()
        if self.probes is not None:  # rank 0
            self.plot()

    def plot(self) -> Optional[str]:
        from afsi import output, reference  # noqa: PLC0415

        refs: Dict[str, list] = {}
        for column, sources in self.sim.scene.get("reference", {}).items():
            for src in sources:
                path = src if os.path.exists(src) else os.path.join(reference.DATA, src + ".csv")
                if os.path.exists(path):
                    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
                    refs.setdefault(column, []).append((os.path.basename(src), data))
        return output.plot_probes(os.path.join(self.out, "probes.csv"), os.path.join(self.out, "probes.png"),
                                  references=refs, title=self.title)


def _cost_table(summary: Dict[str, Any]) -> str:
    rows = [f"{'phase':16s} {'total [s]':>10s} {'ms/step':>9s} {'share':>7s}"]
    for k, v in summary.get("cost", {}).items():
        rows.append(f"{k:16s} {v['s']:10.2f} {v['ms_per_step']:9.3f} {100 * v['share']:6.1f}%")
    return "\n".join(rows)


def _simulation(scene: str, overrides: Dict[str, Any]) -> Simulation:
    """The simulation of a scene; what its builders refuse (a ValueError) is a scene error, one line."""
    try:
        return Simulation.from_scene(scene, overrides)
    except SceneError:
        raise
    except ValueError as e:
        raise SceneError(f"{scene}: {e}") from None


def _run(args: argparse.Namespace) -> int:
    overrides = _overrides(args.set or [])
    if args.backend:
        overrides["backend"] = args.backend
    resumed_from = None
    if args.resume:
        out = args.resume
        if args.scene or args.out:
            raise SceneError("--resume DIR continues the run in DIR: give no SCENE and no --out")
        scene_file = os.path.join(out, "scene.toml")
        ckpt = os.path.join(out, CHECKPOINT)
        if not (os.path.exists(scene_file) and os.path.exists(ckpt)):
            raise SceneError(f"--resume {out}: no scene.toml and {CHECKPOINT} there (is it the --out of an afsi run?)")
        sim = _simulation(scene_file, overrides)
        try:
            with np.load(ckpt) as data:
                sim.restore({k: data[k] for k in data.files})
        except (OSError, ValueError, KeyError) as e:  # not an .npz, truncated, or keys missing
            raise SceneError(f"--resume {out}: cannot read {ckpt}: {e}") from None
        resumed_from = sim.step_count
        if sim.rank == 0:
            print(f"afsi: resuming {out} at step {sim.step_count} (t = {sim.time:.6g})", file=sys.stderr)
    else:
        if not args.scene:
            raise SceneError("afsi run needs a SCENE (a built-in name or a TOML file) or --resume DIR")
        out = args.out
        # before anything is built or printed: an earlier result is never overwritten unasked
        if out and not args.plan and os.path.exists(out) and not os.path.isdir(out):
            raise SceneError(f"--out {out} is a file, not a folder; name a new folder")
        if out and not args.plan and os.path.isdir(out) and os.listdir(out) and not args.force:
            raise SceneError(f"output folder {out} exists and is not empty; use --force to overwrite it")
        sim = _simulation(args.scene, overrides)
    root = sim.rank == 0
    if args.plan:
        lines = sim.plan()  # every rank: the time-step estimate reduces over the ranks
        if root:
            print("\n".join(lines))
        return 0
    for line in sim.check():  # the time-step guards, before anything is written (a refusal raises)
        if root:
            print(f"afsi: {line}", file=sys.stderr)
    if out and not args.resume:
        if sim.comm is not None:
            sim.comm.barrier()  # every rank has looked before rank 0 writes
        if root:
            os.makedirs(out, exist_ok=True)
    if out and root:
        with open(os.path.join(out, "scene.toml"), "w") as fh:
            fh.write(scene_toml(sim.scene))
    if out and sim.comm is not None:
        sim.comm.barrier()
    title = os.path.basename(args.scene or out.rstrip("/")).removesuffix(".toml")
    outputs = Outputs(sim, out, resumed_from, title) if out else None
    bar = Progress(sim)

    def progress(s: Simulation) -> None:
        if outputs is not None:
            outputs(s)
        bar(s)

    try:
        sim.run(progress=progress)
    except SimulationError as e:
        bar.close()
        if outputs is not None:
            outputs.close()
            if sim.last_good is not None:
                sim.save(os.path.join(out, CHECKPOINT), sim.last_good)
                e = SimulationError(f"{e}. The last good state (step {sim.last_good['step']}) is in {os.path.join(out, CHECKPOINT)}: "
                                    f"afsi run --resume {out} --set time.dt=...")
        raise e from None
    bar.close()
    t0 = time.perf_counter()
    if outputs is not None:
        outputs.close()
    sim.timers["output"] += time.perf_counter() - t0
    summary = sim.summary()
    if not root:
        return 0
    print(json.dumps({k: v for k, v in summary.items() if k != "cost"}, indent=2))
    print(_cost_table(summary), file=sys.stderr)
    if out:
        with open(os.path.join(out, "summary.json"), "w") as fh:
            json.dump({"scene": sim.scene, "summary": summary}, fh, indent=2)
    return 0


def _accuracy(args: argparse.Namespace) -> int:
    """``afsi accuracy``: a sweep of a scene, or a built-in study (afsi.accuracy)."""
    from afsi import accuracy  # noqa: PLC0415

    overrides = _overrides(args.set or [])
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


def _rank() -> int:
    """This process's MPI rank (0 without MPI; mpi4py only where it is already imported)."""
    mpi = sys.modules.get("mpi4py.MPI")
    return mpi.COMM_WORLD.rank if mpi is not None else 0


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="afsi", description="immersed-boundary fluid-structure interaction")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene")
    r.add_argument("scene", nargs="?", help="built-in scene name or TOML file")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key (value as TOML)")
    r.add_argument("--out", metavar="DIR", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    r.add_argument("--plan", action="store_true", help="print the operators that will run, and stop")
    r.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint")
    r.add_argument("--backend", choices=("skfem", "dolfinx"), help="finite-element back end (default: the scene's, else skfem)")
    ac = sub.add_parser("accuracy", help="error against the scene's reference and run time over a grid of settings")
    ac.add_argument("scene", nargs="?", help="built-in scene name, TOML file, or built-in study name")
    ac.add_argument("--sweep", action="append", metavar="KEY=V1,V2,...", help="values of a scene key to run (each as TOML; repeat for a grid)")
    ac.add_argument("--study", metavar="NAME", help="a built-in study (taylor_green, land_ventricle, ellipse_relaxation, valve_tip)")
    ac.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key in every run (value as TOML)")
    ac.add_argument("--out", metavar="DIR", help="output folder (default accuracy-SCENE)")
    ac.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    sc = sub.add_parser("scenes", help="list the built-in scenes")
    sc.add_argument("--show", metavar="NAME", help="print a built-in scene as a TOML file")
    args = ap.parse_args(argv)
    try:
        if args.command == "scenes":
            if args.show:
                if args.show not in BUILTIN:
                    raise SceneError(f"unknown built-in scene {args.show!r}; built-in scenes: {', '.join(sorted(BUILTIN))}")
                print(scene_toml(BUILTIN[args.show], args.show), end="")
                return 0
            for name, sc_ in sorted(BUILTIN.items()):
                print(f"{name}: {sc_.get('description', '')}")
            return 0
        if args.command == "accuracy":
            return _accuracy(args)
        return _run(args)
    except (SceneError, SimulationError) as e:
        if _rank() == 0:
            print(f"afsi: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
