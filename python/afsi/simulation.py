"""Simulations built from scenes: only what the scene's effects call for is built and run."""

from __future__ import annotations

import time
from typing import Any, Dict, Mapping, Optional

import numpy as np
import numpy.typing as npt

from afsi import scene as scenes
from afsi.scene import SceneError

__all__ = ["Simulation", "SimulationError"]

KNOWN_EFFECTS = ("fluid", "viscosity", "convection")


class SimulationError(RuntimeError):
    """A run that cannot go on (non-finite state); the message names the time and step."""


class Simulation:
    """A simulation of a resolved scene; :meth:`from_scene` is the usual way in."""

    def __init__(self, scene: Dict[str, Any]) -> None:
        self.scene = scene
        effects = scene.get("effects", ["fluid", "viscosity", "convection"])
        unknown = [e for e in effects if e not in KNOWN_EFFECTS]
        if unknown:
            raise SceneError(f"effects: unknown effect(s) {', '.join(map(repr, unknown))}; known: {', '.join(KNOWN_EFFECTS)}")
        if "fluid" not in effects:
            raise SceneError("effects: this version simulates fluid scenes only; add 'fluid'")
        self.effects = tuple(effects)
        self.fluid = self._build_fluid(scene["fluid"], scene["time"]["dt"])
        self.step_count = 0
        self.wall_time = 0.0

    @classmethod
    def from_scene(cls, name_or_path: str, overrides: Optional[Mapping[str, Any]] = None) -> "Simulation":
        return cls(scenes.resolve(name_or_path, overrides))

    def _build_fluid(self, fl: Dict[str, Any], dt: float):
        from afsi.backends.skfem import BoxFluidSpaces
        from afsi.fluid import ProjectionFluid

        dim = len(fl["cells"])
        spaces = BoxFluidSpaces(fl["lower"], fl["upper"], fl["cells"], fl.get("order", 2))
        bcs = {}
        for face, spec in fl.get("boundary", {}).items():
            key = f"fluid.boundary.{face}"
            if spec in ("noslip", "traction"):
                bcs[face] = (spec,)
            elif isinstance(spec, dict) and set(spec) == {"velocity"}:
                bcs[face] = ("velocity", scenes.velocity_expression(spec["velocity"], dim, key + ".velocity"))
            else:
                raise SceneError(f"{key}: expected \"noslip\", \"traction\" or {{velocity = [...]}}, got {spec!r}")
        try:
            return ProjectionFluid(
                spaces,
                rho=fl["density"],
                mu=fl["viscosity"],
                dt=dt,
                bcs=bcs,
                scheme=fl.get("scheme", "chorin"),
                convection="convection" in self.effects,
                viscosity="viscosity" in self.effects,
                solver=fl.get("solver", "auto"),
            )
        except ValueError as e:
            raise SceneError(str(e)) from None

    def run(self, progress: Optional[Any] = None) -> Dict[str, Any]:
        """Steps to ``time.end``; returns the run summary. ``progress(sim)`` is called every step."""
        f = self.fluid
        steps = int(round(self.scene["time"]["end"] / f.dt))
        t0 = time.perf_counter()
        while self.step_count < steps:
            f.step()
            self.step_count += 1
            if not (np.isfinite(f.u).all() and np.isfinite(f.p).all()):
                raise SimulationError(f"non-finite fluid velocity or pressure at t = {f.t:.6g} (step {self.step_count}); "
                                      f"reduce time.dt (now {f.dt}) or refine fluid.cells")
            if progress is not None:
                progress(self)
        self.wall_time += time.perf_counter() - t0
        return self.summary()

    def summary(self) -> Dict[str, Any]:
        f = self.fluid
        return {
            "time": f.t,
            "steps": self.step_count,
            "wall_time_s": self.wall_time,
            "ms_per_step": 1e3 * self.wall_time / max(self.step_count, 1),
            "max_velocity": float(np.abs(f.u).max()),
            "divergence": f.divergence(),
        }

    def velocity_at(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The fluid velocity at points ``(n, d)``: ``(n, d)``."""
        pts = np.asarray(points, dtype=float)
        d = self.fluid.spaces.dim
        if pts.ndim != 2 or pts.shape[1] != d:
            raise ValueError(f"points must have shape (n, {d}), got {pts.shape}")
        return self.fluid.velocity_at(pts)
