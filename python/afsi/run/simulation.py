"""A simulation of a scene: its parts (built through :mod:`afsi.run.build`), its state, the time
loop with its guards, checkpoints (:meth:`Simulation.save`, :meth:`Simulation.restore`), the plan
and the run summary. Only what the scene's effects call for is built and run.

A library user drives it without the command line::

    sim = Simulation.from_scene("valve2d", {"fluid.cells": [64, 16]})
    summary = sim.run()

and gets a run's files with :class:`afsi.run.Run` (what ``afsi run`` does).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from afsi import scene as scenes
from afsi.backends import base as backends
from afsi.bodies import Bodies
from afsi.errors import SceneError, SimulationError, SolidError
from afsi.run import build, guards
from afsi.run.forces import BodyForces
from afsi.run.memory import keep_freed_memory, single_threaded_blas

__all__ = ["PHASES", "Simulation", "SimulationError"]

PHASES = ("fluid solve", "force", "spreading", "interpolation", "solid solve", "output")


class Simulation:
    """A simulation of a resolved scene; :meth:`from_scene` is the usual way in."""

    def __init__(self, scene: dict[str, Any]) -> None:
        keep_freed_memory()  # each step reuses the previous one's pages (afsi.run.memory)
        self.scene = scene
        self.effects = build.effects(scene)
        self.backend = scene.get("backend", backends.DEFAULT)
        backend = backends.get(self.backend)
        self.comm = backend.communicator()  # an mpi4py communicator, or None (serial)
        self.rank = 0 if self.comm is None else self.comm.rank
        self.size = 1 if self.comm is None else self.comm.size
        auto = scene["time"].get("dt") == "auto"
        if auto:
            if "fluid" not in self.effects:
                raise SceneError('time.dt = "auto" takes the step from the fluid\'s limits, and this scene has no fluid: set time.dt')
            # built at a provisional step (the fluid's momentum operator is rebuilt at the chosen one)
            scene["time"]["dt"] = float(scene["time"]["end"]) or 1.0
        ctx = build.Context(scene, self.effects, backend, self.comm)
        self.built = ctx.built  # what was built, for the plan
        # (Any: present exactly when the scene's effects call for them, which the methods check)
        self.fluid: Any = build.fluid(ctx) if "fluid" in self.effects else None
        self._body_force = build.body_force(ctx, self.fluid) if self.fluid is not None and "body_force" in self.effects else None
        self.solid: Any
        self.solid, load_in_time = build.solid(ctx) if "solid" in self.effects else (None, False)
        self.fsi = build.fsi(ctx, self.fluid, self.solid, load_in_time) if self.fluid is not None and self.solid is not None else None
        #: why the step is what it is, for ``time.dt = "auto"`` (None: the scene's own step)
        self.auto_step: str | None = None
        if auto:
            dt, self.auto_step = guards.auto_step(self)
            assert self.fluid is not None  # (time.dt = "auto" needs one: checked above)
            self.fluid.set_time_step(dt)
            scene["time"]["dt"] = dt
        self.probes, self._unbuilt_probes = build.probes(ctx, self.fluid, self.solid)
        self.forces = BodyForces(scene, self.solid) if self.fsi is not None else None  # the forces on bodies that report them
        if self.forces:
            self.built["forces"] = ", ".join(self.forces.columns) + " (every step)"
        self.step_count = 0
        self.wall_time = 0.0
        self.timers: dict[str, float] = self.fsi.timers if self.fsi is not None else {}
        for phase in PHASES:
            self.timers.setdefault(phase, 0.0)
        self.newton_iterations: list = []  # per load step, quasi-static runs
        self.last_good: dict[str, Any] | None = None  # the state before a step that failed
        self.max_velocity = 0.0  # max |u| over the box after the last step (all ranks)
        self._checked: list | None = None  # the guards' warnings, once checked

    @classmethod
    def from_scene(cls, name_or_path: str, overrides: Mapping[str, Any] | None = None) -> Simulation:
        return cls(scenes.resolve(name_or_path, overrides))

    @property
    def probe_columns(self) -> list:
        names = []
        for name, (kind, pt, _) in self.probes.items():
            if kind in ("pressure", "cavity"):
                names.append(f"{name}_{'p' if kind == 'pressure' else 'volume'}")
                continue
            names += [f"{name}_{c}" for c in (("dx", "dy", "dz") if kind == "point" else ("u", "v", "w"))[: pt.shape[1]]]
        if self.forces:
            names += self.forces.columns
        return names

    def probe_values(self) -> list:
        """The probes now, in the order of :attr:`probe_columns`."""
        vals: list = []
        for kind, pt, owner in self.probes.values():
            if kind == "point":
                vals += list(owner.position_at(pt)[0] - pt[0])
            elif kind == "velocity":
                vals += list(self.fluid.velocity_at(pt)[0])
            elif kind == "pressure":  # at a point, or at a cavity's centroid now
                vals.append(self.fluid.pressure_at(pt.point() if hasattr(pt, "point") else pt)[0])
            else:  # a cavity's volume
                vals.append(pt.volume(owner.positions()))
        if self.forces:
            vals += self.forces.last()
        return [float(v) for v in vals]

    @property
    def time(self) -> float:
        return self.fluid.t if self.fluid is not None else self.step_count * self.scene["time"]["dt"]

    @property
    def total_steps(self) -> int:
        """The step count at ``time.end`` (for a resumed run: its steps so far plus those from
        its time to the end with the scene's dt)."""
        end, dt = self.scene["time"]["end"], self.scene["time"]["dt"]
        if self.fluid is None:
            return max(int(round(end / dt)), 1)
        return self.step_count + max(int(round((end - self.fluid.t) / dt)), 0)

    def plan(self) -> list:
        """What will run, one line each: the operators built from the scene's effects (and what
        the scene's tables hold that its effects leave unbuilt)."""
        lines = [f"scene: {self.scene.get('description', '(no description)')}", f"effects: {', '.join(self.effects)}"]
        mode = "FSI (immersed solid)" if self.fsi else ("fluid only" if self.fluid else "solid only, quasi-static (loads ramp over the steps)")
        lines.append(f"kind: {mode}; {self.total_steps} steps of dt {self.scene['time']['dt']:g} to t = {self.scene['time']['end']:g}")
        lines += [f"{k}: {v}" for k, v in self.built.items()]
        if self.fluid is not None:
            limits = guards.estimated_limits(self)
            if limits:
                lines.append("time step: " + "; ".join(f"estimated {kind} limit {lim:.3g} ({why})" for kind, lim, why in limits))
            if self.fsi is not None:  # what the other kind of integrator would allow
                other = "semi_implicit" if "elastic" in self.fsi.stepper.limits else "euler"
                alt = guards.estimated_limits(self, other)
                alt_text = "; ".join(f"{kind} {lim:.3g}" for kind, lim, _ in alt) if alt else "none estimated"
                lines.append(f"time step under coupling.integrator = {other!r}: estimated limits {alt_text}")
            if self.auto_step:
                lines.append(self.auto_step)
        if self.probes or self.forces:
            lines.append(f"probes: {', '.join(self.probe_columns)}")
        unbuilt = []
        for effect, key in build.EFFECT_KEYS.items():
            sect, name = key.split(".")
            if effect in self.effects:
                continue
            if sect == "solid":  # each body's table
                unbuilt += [f"{k}.{name}" for k, t in scenes.body_tables(self.scene) if isinstance(t, dict) and t.get(name)]
            elif self.scene.get(sect, {}).get(name):
                unbuilt.append(key)
        if self.fluid is not None and "convection" not in self.effects:
            unbuilt.append("convection")
        if self.fluid is not None and "viscosity" not in self.effects:
            unbuilt.append("viscosity")
        unbuilt += self._unbuilt_probes
        if unbuilt:
            lines.append(f"not built (effect not listed): {', '.join(unbuilt)}")
        return lines

    def state(self) -> dict[str, Any]:
        """The state a run resumes from, in the back end's own layout (arrays are not copied:
        steps replace them); :meth:`save` writes it in lattice order, which both back ends read."""
        st: dict[str, Any] = {"step": self.step_count}
        if self.fluid is not None:
            st.update(t=self.fluid.t, u=self.fluid.u, p=self.fluid.p)
            for k, u in enumerate(self.fluid.history()):  # the ab3 convection's previous velocities
                st[f"u_previous{k}"] = u
        if self.fsi is not None:
            st["X"] = self.fsi.X
            if self.fsi.held is not None:  # the exact holds' multipliers: the next step's first guess
                st["held_multiplier"] = self.fsi.held.multiplier().copy()
            if self.fsi.implicit is not None and self.fsi.implicit.massive.size:  # the excess inertia's state
                st["node_velocity"], st["node_inertia"] = self.fsi.velocity, self.fsi.inertia.copy()
            if self.fsi.penalty is not None:  # the sprung copies carrying the excess mass
                st["penalty_Y"], st["penalty_V"], st["node_velocity"] = self.fsi.penalty.Y, self.fsi.penalty.V, self.fsi.velocity
            if self.fsi.implicit is not None and self.fsi.implicit.trend is not None:  # its first guess's
                st["implicit_trend"], st["implicit_ahead"] = self.fsi.implicit.trend.copy(), self.fsi.implicit.ahead.copy()
            if self.fsi.implicit is not None:  # the responses its solves spent, and whether on the exact mobility
                at, spent = self.fsi.implicit.spent
                st["implicit_exact"], st["implicit_spent"] = self.fsi.implicit.uses_exact(), spent
                if at is not None:
                    st["implicit_spent_at"] = at.copy()
        elif self.solid is not None:
            st["solid_u"] = self.solid.u
        if self.forces:
            st["forces_count"] = len(self.forces.rows)  # (the rows themselves only when saved)
        return st

    def restore(self, st: Mapping[str, Any]) -> None:
        """Restores :meth:`state` (or a checkpoint read from :meth:`save`'s file: lattice order)."""
        self.step_count = int(st["step"])
        if self.fluid is not None:
            sp = self.fluid.spaces
            self.fluid.t = float(st["t"])
            u, p = np.array(st["u"], dtype=float), np.array(st["p"], dtype=float)
            # (scikit-fem's own layout is lattice order: its checkpoints from before the key was
            # written are lattice order too)
            previous = [np.array(st[k], dtype=float) for k in ("u_previous0", "u_previous1") if k in st]
            if bool(st.get("lattice", False)) or sp.comm is None:
                if u.shape != (sp.dim, sp.velocity_grid.num_nodes) or p.shape != (sp.pressure_grid.num_nodes,):
                    raise SimulationError(
                        f"checkpoint: its velocity has shape {u.shape}, this scene's fluid "
                        f"{(sp.dim, sp.velocity_grid.num_nodes)}; resume with the same fluid.cells"
                    )
                u, p = sp.from_lattice(u), sp.from_lattice(p, "pressure")
                previous = [sp.from_lattice(v) for v in previous]
            self.fluid.u, self.fluid.p = u, p
            self.fluid.set_history(previous)
        if self.fsi is not None:
            self.fsi.set_positions(np.array(st["X"], dtype=float))
            if self.fsi.held is not None and "held_multiplier" in st:
                rows = self.fsi.held
                rows.add_multiplier(np.array(st["held_multiplier"], dtype=float) - rows.multiplier())
            if "node_velocity" in st:
                self.fsi.velocity = np.array(st["node_velocity"], dtype=float)
            if "node_inertia" in st:
                self.fsi.inertia = np.array(st["node_inertia"], dtype=float)
            if self.fsi.penalty is not None and "penalty_Y" in st:
                self.fsi.penalty.Y = np.array(st["penalty_Y"], dtype=float)
                self.fsi.penalty.V = np.array(st["penalty_V"], dtype=float)
            if self.fsi.implicit is not None:  # (a checkpoint from before the guess was kept: none)
                trend, ahead = st.get("implicit_trend"), st.get("implicit_ahead")
                self.fsi.implicit.trend = None if trend is None else np.array(trend, dtype=float)
                self.fsi.implicit.ahead = None if ahead is None else np.array(ahead, dtype=float)
                at = st.get("implicit_spent_at")
                self.fsi.implicit.spent = (None if at is None else np.array(at, dtype=float), int(st.get("implicit_spent", 0)))
                self.fsi.implicit.resume_exact = bool(st.get("implicit_exact", False)) and not self.fsi.implicit.uses_exact()
        elif self.solid is not None and "solid_u" in st:
            self.solid.u = np.array(st["solid_u"], dtype=float)
        if self.forces and "forces_rows" in st:  # a checkpoint's record of the forces
            self.forces.load(st["forces_times"], st["forces_rows"])
        elif self.forces and "forces_count" in st:  # a state of this run: the record up to it
            n = int(st["forces_count"])
            del self.forces.times[n:], self.forces.rows[n:]

    def save(self, path: str, st: Mapping[str, Any] | None = None) -> None:
        """Writes a checkpoint (``.npz``) of ``st`` (default: the current state), fluid fields in
        lattice order. Every rank calls it (the fields are gathered to rank 0, which writes)."""
        st = dict(self.state() if st is None else st)
        if self.forces:
            st["forces_times"], st["forces_rows"] = self.forces.series(st.pop("forces_count", None))
        if self.fluid is not None:
            sp = self.fluid.spaces
            st.update(u=sp.to_lattice(st["u"], root=0), p=sp.to_lattice(st["p"], "pressure", root=0), lattice=True)
            st.update({k: sp.to_lattice(v, root=0) for k, v in st.items() if k.startswith("u_previous")})
        if self.rank == 0:
            tmp = path + ".tmp.npz"
            np.savez(tmp, **st)
            os.replace(tmp, path)

    def run(self, progress: Any | None = None) -> dict[str, Any]:
        """Steps to ``time.end``; returns the run summary. ``progress(sim)`` is called every step.

        A solid-only scene is quasi-static: its loads ramp over ``time.end / time.dt`` load steps.
        A step that cannot go on (non-finite velocity, an inverted element) raises
        :class:`SimulationError` and leaves the state before it in :attr:`last_good`."""
        if self.fluid is None:
            return self._run_static(progress)
        with single_threaded_blas():
            return self._run_in_time(progress)

    def _run_in_time(self, progress: Any | None) -> dict[str, Any]:
        self.check()
        f = self.fluid
        steps = self.total_steps
        t0 = time.perf_counter()
        # The state before the previous step, too: an inverted element shows when the forces of
        # the configuration the previous step made are computed, so that state is the last good one.
        previous = good = self.state()
        outside = 0.0  # the progress callback's time (a run's outputs, timed by them as "output")
        try:
            while self.step_count < steps:
                previous, good = good, self.state()
                ts = time.perf_counter()
                external = self._body_force(f.t + f.dt) if self._body_force is not None else None
                try:
                    if self.fsi is not None:
                        self.fsi.step(external)
                    else:
                        f.step(body_force=external)
                except SolidError as e:
                    message = f"{e} (step {self.step_count + 1}); reduce time.dt (now {f.dt:g}) or check the solid's material"
                    self.last_good = previous
                    self.restore(previous)
                    message += self._limit_now(f.dt)
                    raise SimulationError(message) from None
                if self.fsi is None:
                    self.timers["fluid solve"] += time.perf_counter() - ts
                self.step_count += 1
                sp = f.spaces
                bad = [name for name, x in (("velocity", f.u), ("pressure", f.p)) if not sp.all_finite(x)]
                if bad:
                    self.last_good = good
                    self.restore(good)
                    raise SimulationError(
                        f"non-finite fluid {' and '.join(bad)} at t = {f.t + f.dt:.6g} (step {self.step_count + 1}); "
                        f"reduce time.dt (now {f.dt:g}) or refine fluid.cells"
                    )
                self.max_velocity = sp.max_abs(f.u)
                if self.forces:
                    self.forces.record(f.t, self.fsi)
                if progress is not None:
                    tp = time.perf_counter()
                    progress(self)
                    outside += time.perf_counter() - tp
        finally:
            self.wall_time += time.perf_counter() - t0 - outside
        return self.summary()

    def _limit_now(self, dt: float) -> str:
        """What an inverted element's message adds under an explicit integrator: the elastic limit
        estimated at the (restored) last good state, where the solid may be stiffer than at rest."""
        try:
            limits = guards.loaded_elastic_limits(self)
        except (SolidError, ValueError):  # the state itself is degenerate
            return ""
        if not limits:
            return ""
        limit, why = min(limits)
        return f"; the estimated elastic limit at the last good state is {limit:.3g} ({why}), dt is {dt / limit:.2g}x it"

    def check(self) -> list:
        """The guards before a run (:func:`afsi.run.guards.check_time_step`): returns the warnings
        (also kept in :attr:`warnings`), raises :class:`SimulationError` when ``time.dt`` is
        refused. Done once; :meth:`run` calls it."""
        if self._checked is None:
            warnings, refusal = guards.check_time_step(self)
            if refusal is not None:
                raise SimulationError(refusal)
            self._checked = warnings
        return self._checked

    @property
    def warnings(self) -> list:
        return list(self._checked or [])

    def _run_static(self, progress: Any | None) -> dict[str, Any]:
        steps = self.total_steps
        t0 = time.perf_counter()
        outside = 0.0  # the progress callback's time, as in a run in time

        good = self.state()

        def report(step: int, iterations: int, residual: float) -> None:
            nonlocal good, outside
            self.step_count = step
            self.newton_iterations.append(iterations)
            good = self.state()  # the solid holds this load step's equilibrium
            if progress is not None:
                tp = time.perf_counter()
                progress(self)
                outside += time.perf_counter() - tp

        try:
            self.solid.solve_static(load_steps=steps, progress=report)
        except SolidError as e:
            self.last_good = good
            raise SimulationError(str(e)) from None
        finally:
            dt = time.perf_counter() - t0 - outside
            self.wall_time += dt
            self.timers["solid solve"] += dt
        return self.summary()

    def cost(self) -> dict[str, dict[str, float]]:
        """Seconds, milliseconds per step and share of the wall time of each phase that ran.
        :attr:`wall_time` is the stepping alone: the progress callback (where a run writes its
        outputs, timed as ``"output"``) is not in it, so the whole is the two together."""
        n = max(self.step_count, 1)
        total = max(self.wall_time + self.timers.get("output", 0.0), 1e-12)
        out = {k: {"s": v, "ms_per_step": 1e3 * v / n, "share": v / total} for k, v in self.timers.items() if v > 0}
        rest = total - sum(self.timers.values())
        if rest > 0:
            out["other"] = {"s": rest, "ms_per_step": 1e3 * rest / n, "share": rest / total}
        return out

    def summary(self) -> dict[str, Any]:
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
                "cost": self.cost(),
            }
        f = self.fluid
        out = {
            "time": f.t,
            "steps": self.step_count,
            "wall_time_s": self.wall_time,
            "ms_per_step": 1e3 * self.wall_time / max(self.step_count, 1),
            "max_velocity": f.spaces.max_abs(f.u),
            "divergence": f.divergence(),
            "roughness": f.roughness(),
        }
        if self.solid is not None:
            key = "solid_area" if self.solid.dim == 2 else "solid_volume"
            try:
                out[key] = self.solid.volume()
            except SolidError:
                out[key] = None
            if isinstance(self.solid, Bodies):
                out["bodies"] = {name: {key.split("_")[1]: v} for name, v in self.solid.volumes().items()}
        if self.probes or self.forces:
            out["probes"] = dict(zip(self.probe_columns, self.probe_values()))
        if self.forces:
            out["forces"] = self.forces.summary()
        imp = None if self.fsi is None else self.fsi.implicit
        if imp is not None:  # what the exact holds' and the excess inertia's solves took
            out["implicit_forces"] = {
                "steps": imp.steps,
                "fluid_responses": imp.iterations,
                "largest": imp.largest,
                "forming_exact_mobility": imp.formed,
            }
        out["cost"] = self.cost()
        return out

    def cfl(self) -> float:
        """``max |u| dt / h`` after the last step, ``h`` the smallest velocity-lattice spacing."""
        f = self.fluid
        return float(self.max_velocity * f.dt / min(f.spaces.velocity_grid.spacing))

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
