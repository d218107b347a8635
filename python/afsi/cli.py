"""The ``afsi`` command: ``afsi run SCENE [--set key=value ...] [--out DIR] [--force]``, ``afsi scenes``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tomllib
from typing import Any, Dict, List, Optional

import numpy as np

from afsi.scene import BUILTIN, SceneError
from afsi.simulation import Simulation, SimulationError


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


def _run(args: argparse.Namespace) -> int:
    sim = Simulation.from_scene(args.scene, _overrides(args.set or []))
    if args.out and os.path.isdir(args.out) and os.listdir(args.out) and not args.force:
        raise SceneError(f"output folder {args.out} exists and is not empty; use --force to overwrite it")
    end, dt = sim.scene["time"]["end"], sim.scene["time"]["dt"]
    steps = max(int(round(end / dt)), 1)
    every = max(steps // 20, 1)

    def progress(s: Simulation) -> None:
        if s.step_count % every == 0 or s.step_count == steps:
            label = "load step" if s.fluid is None else "step"
            print(f"\r  t = {s.step_count * dt:.4g} / {end:.4g}  {label} {s.step_count}/{steps}", end="", file=sys.stderr, flush=True)

    summary = sim.run(progress=progress)
    print(file=sys.stderr)
    print(json.dumps(summary, indent=2))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "summary.json"), "w") as fh:
            json.dump({"scene": sim.scene, "summary": summary}, fh, indent=2)
        if sim.fluid is not None:
            s = sim.fluid.spaces
            np.savez(os.path.join(args.out, "velocity.npz"), nodes=s.velocity_grid.node_coordinates(), velocity=sim.fluid.u.T,
                     shape=np.array(s.velocity_grid.shape), time=sim.fluid.t)
        if sim.solid is not None:
            sol = sim.solid
            np.savez(os.path.join(args.out, "solid.npz"), reference=sol.X, positions=sol.positions())
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="afsi", description="immersed-boundary fluid-structure interaction")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene")
    r.add_argument("scene", help="built-in scene name or TOML file")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key (value as TOML)")
    r.add_argument("--out", metavar="DIR", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    sub.add_parser("scenes", help="list the built-in scenes")
    args = ap.parse_args(argv)
    try:
        if args.command == "scenes":
            for name, sc in sorted(BUILTIN.items()):
                print(f"{name}: {sc.get('description', '')}")
            return 0
        return _run(args)
    except (SceneError, SimulationError) as e:
        print(f"afsi: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
