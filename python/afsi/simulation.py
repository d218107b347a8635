"""Simulations built from scenes: only what the scene's effects call for is built and run."""

from __future__ import annotations

import time
from typing import Any, Dict, Mapping, Optional

import numpy as np
import numpy.typing as npt

from afsi import scene as scenes
from afsi.scene import SceneError

__all__ = ["Simulation", "SimulationError"]

KNOWN_EFFECTS = ("fluid", "viscosity", "convection", "solid", "elasticity", "pressure", "tethers")
# "fluid" and "solid" together: the solid is immersed in the fluid (FSI).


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
        if "fluid" not in effects and "solid" not in effects:
            raise SceneError("effects: name 'fluid' (a flow), 'solid' (a quasi-static solid) or both (FSI)")
        if "solid" in effects and "elasticity" not in effects:
            raise SceneError("effects: a 'solid' needs 'elasticity' (its material's stress); add it")
        self.effects = tuple(effects)
        self.fluid = self._build_fluid(scene["fluid"], scene["time"]["dt"]) if "fluid" in effects else None
        self.solid = self._build_solid(scene["solid"]) if "solid" in effects else None
        self.fsi = self._build_fsi(scene) if self.fluid is not None and self.solid is not None else None
        self.step_count = 0
        self.wall_time = 0.0
        self.newton_iterations: list = []  # per load step, quasi-static runs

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

    def _build_solid(self, sd: Dict[str, Any]):
        from afsi import materials, meshes
        from afsi.solid import Solid

        m = dict(sd["mesh"])
        kind = m.pop("kind", None)
        builders = {"land_beam": meshes.land_beam, "ventricle": meshes.ventricle, "box": meshes.box, "rectangle": meshes.rectangle,
                    "disc": meshes.disc, "valve_leaflets": meshes.valve_leaflets, "file": meshes.read}
        if kind not in builders:
            raise SceneError(f"solid.mesh.kind: unknown mesh {kind!r}; valid: {', '.join(builders)}")
        try:
            mesh = builders[kind](**m)
        except TypeError as e:
            raise SceneError(f"solid.mesh: {e}") from None
        except ValueError as e:
            raise SceneError(f"solid.mesh: {e}") from None
        params = dict(sd["material"])
        name = params.pop("name")
        try:
            material = materials.make(name, mesh.dim, **params)
        except ValueError as e:
            raise SceneError(f"solid.material: {e}") from None
        fibres = sd.get("fibres") if material.fibre_names else None
        try:
            return Solid(mesh, material, fibres=fibres,
                         tethers=sd.get("tethers") if "tethers" in self.effects else None,
                         pressures=sd.get("pressure") if "pressure" in self.effects else None,
                         clamped=sd.get("clamped", []), volumetric=sd.get("volumetric"))
        except ValueError as e:
            raise SceneError(f"solid: {e}") from None

    def _build_fsi(self, scene: Dict[str, Any]):
        from afsi.fsi import ImmersedSolid

        c = scene.get("coupling", {})
        try:
            fsi = ImmersedSolid(self.fluid, self.solid, kernel=c.get("kernel", "ib4"), integrator=c.get("integrator", "euler"))
        except ValueError as e:
            raise SceneError(f"coupling: {e}") from None
        init = scene["solid"].get("initial")
        if init is not None:
            # An affine start about a centre: x = c + diag(stretch) (X - c).
            try:
                centre = np.asarray(init["center"], dtype=float)
                stretch = np.asarray(init["stretch"], dtype=float)
            except (KeyError, TypeError, ValueError):
                raise SceneError(f"solid.initial: expected {{center = [...], stretch = [...]}}, got {init!r}") from None
            if centre.shape != (self.solid.dim,) or stretch.shape != (self.solid.dim,) or not np.all(stretch > 0):
                raise SceneError(f"solid.initial: center and stretch need {self.solid.dim} numbers (stretch > 0), got {init!r}")
            fsi.set_positions(centre + (self.solid.X - centre) * stretch)
        return fsi

    def run(self, progress: Optional[Any] = None) -> Dict[str, Any]:
        """Steps to ``time.end``; returns the run summary. ``progress(sim)`` is called every step.

        A solid-only scene is quasi-static: its loads ramp over ``time.end / time.dt`` load steps."""
        if self.fluid is None:
            return self._run_static(progress)
        f = self.fluid
        steps = int(round(self.scene["time"]["end"] / f.dt))
        t0 = time.perf_counter()
        stepper = self.fsi if self.fsi is not None else f
        while self.step_count < steps:
            stepper.step()
            self.step_count += 1
            if not (np.isfinite(f.u).all() and np.isfinite(f.p).all()):
                raise SimulationError(f"non-finite fluid velocity or pressure at t = {f.t:.6g} (step {self.step_count}); "
                                      f"reduce time.dt (now {f.dt}) or refine fluid.cells")
            if progress is not None:
                progress(self)
        self.wall_time += time.perf_counter() - t0
        return self.summary()

    def _run_static(self, progress: Optional[Any]) -> Dict[str, Any]:
        steps = max(int(round(self.scene["time"]["end"] / self.scene["time"]["dt"])), 1)
        t0 = time.perf_counter()

        def report(step: int, iterations: int, residual: float) -> None:
            self.step_count = step
            self.newton_iterations.append(iterations)
            if progress is not None:
                progress(self)

        self.solid.solve_static(load_steps=steps, progress=report)
        self.wall_time += time.perf_counter() - t0
        return self.summary()

    def summary(self) -> Dict[str, Any]:
        if self.fluid is None:
            s = self.solid
            return {
                "load_steps": self.step_count,
                "newton_iterations": list(self.newton_iterations),
                "wall_time_s": self.wall_time,
                "nodes": int(s.n_nodes),
                "elements": int(s.mesh.mesh.nelements),
                "element": s.mesh.element.__class__.__name__,
                "max_displacement": float(np.abs(s.u).max()),
            }
        f = self.fluid
        return {
            "time": f.t,
            "steps": self.step_count,
            "wall_time_s": self.wall_time,
            "ms_per_step": 1e3 * self.wall_time / max(self.step_count, 1),
            "max_velocity": float(np.abs(f.u).max()),
            "divergence": f.divergence(),
        }

    def position_at(self, reference_points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Current positions ``(n, d)`` of solid material points given in reference coordinates."""
        if self.solid is None:
            raise SimulationError("position_at: this scene has no solid")
        return self.solid.position_at(reference_points)

    def velocity_at(self, points: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The fluid velocity at points ``(n, d)``: ``(n, d)``."""
        if self.fluid is None:
            raise SimulationError("velocity_at: this scene has no fluid")
        pts = np.asarray(points, dtype=float)
        d = self.fluid.spaces.dim
        if pts.ndim != 2 or pts.shape[1] != d:
            raise ValueError(f"points must have shape (n, {d}), got {pts.shape}")
        return self.fluid.velocity_at(pts)
