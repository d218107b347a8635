"""Simulations built from scenes: only what the scene's effects call for is built and run."""

from __future__ import annotations

import os
import time
from typing import Any, Dict, Mapping, Optional

import numpy as np
import numpy.typing as npt

from afsi import scene as scenes
from afsi.errors import SceneError, SimulationError

__all__ = ["Simulation", "SimulationError"]

KNOWN_EFFECTS = ("fluid", "viscosity", "convection", "body_force", "solid", "elasticity", "fibres", "pressure", "tethers")
# "fluid" and "solid" together: the solid is immersed in the fluid (FSI).
EFFECT_KEYS = {"body_force": "fluid.body_force", "fibres": "solid.fibres", "pressure": "solid.pressure", "tethers": "solid.tethers"}
PHASES = ("fluid solve", "force", "spreading", "interpolation", "solid solve", "output")
BACKENDS = ("skfem", "dolfinx")


def mpi_size_from_environment() -> int:
    """The number of MPI processes this one was started among (1 without mpirun), read from the
    launcher's environment, so that the scikit-fem back end needs no mpi4py."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 1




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
        self.backend = scene.get("backend", "skfem")
        if self.backend not in BACKENDS:
            raise SceneError(f"backend: unknown back end {self.backend!r}; valid: {', '.join(BACKENDS)}")
        self.comm = None  # an mpi4py communicator on the dolfinx back end
        if self.backend == "dolfinx":
            try:
                from mpi4py import MPI
                import dolfinx  # noqa: F401
            except ImportError as e:
                raise SceneError(f"backend: dolfinx is not importable here ({e}); run with the dolfinx environment "
                                 "(.venv-dolfinx/bin/afsi, built by `make develop-dolfinx`)") from None
            self.comm = MPI.COMM_WORLD
        elif mpi_size_from_environment() > 1:
            raise SceneError(f"backend: this is one of {mpi_size_from_environment()} MPI processes, but the skfem back end "
                             "runs on one; use --backend dolfinx (set backend = \"dolfinx\") for MPI runs")
        self.rank = 0 if self.comm is None else self.comm.rank
        self.size = 1 if self.comm is None else self.comm.size
        for effect, key in EFFECT_KEYS.items():
            sect, name = key.split(".")
            if effect in effects and sect in effects and not scene.get(sect, {}).get(name):
                raise SceneError(f"effects: {effect!r} is listed but {key} is missing or empty")
        self.built: Dict[str, str] = {}  # what was built, for the plan
        self.fluid = self._build_fluid(scene["fluid"], scene["time"]["dt"]) if "fluid" in effects else None
        self._body_force = self._build_body_force(scene["fluid"]) if self.fluid is not None and "body_force" in effects else None
        self.solid = self._build_solid(scene["solid"]) if "solid" in effects else None
        self.fsi = self._build_fsi(scene) if self.fluid is not None and self.solid is not None else None
        self.probes = self._build_probes(scene.get("probes", {}))
        self.step_count = 0
        self.wall_time = 0.0
        self.timers: Dict[str, float] = self.fsi.timers if self.fsi is not None else {}
        for phase in PHASES:
            self.timers.setdefault(phase, 0.0)
        self.newton_iterations: list = []  # per load step, quasi-static runs
        self.last_good: Optional[Dict[str, Any]] = None  # the state before a step that failed
        self.max_velocity = 0.0  # max |u| over the box after the last step (all ranks)
        self._checked: Optional[list] = None  # the guards' warnings, once checked

    @classmethod
    def from_scene(cls, name_or_path: str, overrides: Optional[Mapping[str, Any]] = None) -> "Simulation":
        return cls(scenes.resolve(name_or_path, overrides))

    def _build_fluid(self, fl: Dict[str, Any], dt: float):
        from afsi.fluid import ProjectionFluid

        dim = len(fl["cells"])
        if self.backend == "dolfinx":
            from afsi.backends.dolfinx import DolfinxFluidSpaces

            spaces = DolfinxFluidSpaces(fl["lower"], fl["upper"], fl["cells"], fl.get("order", 2), comm=self.comm)
        else:
            from afsi.backends.skfem import BoxFluidSpaces

            try:
                spaces = BoxFluidSpaces(fl["lower"], fl["upper"], fl["cells"], fl.get("order", 2))
            except ValueError as e:
                raise SceneError(f"fluid: {e}") from None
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
            fluid = ProjectionFluid(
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
        if fl.get("initial") is not None:  # fluid.initial: the velocity at t = 0, expressions in x, y, z
            u0 = scenes.velocity_expression(fl["initial"], dim, "fluid.initial")
            fluid.set_velocity(lambda x: u0(x, 0.0))
            self.built["fluid start"] = f"velocity {fl['initial']}"
        cells = " x ".join(map(str, fl["cells"]))
        ext = " x ".join(f"{hi - lo:g}" for lo, hi in zip(fl["lower"], fl["upper"]))
        k = fl.get("order", 2)
        where = "scikit-fem" if self.comm is None else f"dolfinx on {self.size} MPI process{'es' if self.size > 1 else ''}"
        self.built["fluid"] = (f"Q{k}/Q1 on {cells} cells ({ext}), {spaces.velocity_grid.num_nodes} velocity points per component, "
                               f"{fluid.scheme} projection, {fluid.solver} solver, density {fluid.rho:g}, dt {dt:g} ({where})")
        terms = ["mass"] + (["convection (explicit, sum-factorized)"] if fluid.convection else []) \
            + ([f"viscosity {fluid.mu:g} (implicit)"] if "viscosity" in self.effects else []) + ["pressure Poisson", "velocity correction"]
        self.built["fluid step"] = ", ".join(terms)
        self.built["fluid boundary"] = ", ".join(f"{f} {bc[0]}" for f, bc in fluid.bcs.items())
        return fluid

    def _build_body_force(self, fl: Dict[str, Any]):
        """The load vector of ``fluid.body_force`` (a force density, one expression per
        component in x, y, z, t), evaluated once if it does not depend on t."""
        f = self.fluid
        g = scenes.velocity_expression(fl["body_force"], f.spaces.dim, "fluid.body_force")
        X = f.spaces.velocity_points
        steady = not any("t" in compile(str(c), "body_force", "eval").co_names for c in fl["body_force"])
        self.built["body force"] = f"{fl['body_force']}" + (" (constant)" if steady else " (per step)")
        if steady:
            load = f.spaces.mass(g(X, 0.0))
            return lambda t: load
        return lambda t: f.spaces.mass(g(X, t))

    def _build_solid(self, sd: Dict[str, Any]):
        from afsi import materials, meshes

        if self.backend == "dolfinx":
            from afsi.backends.dolfinx.solid import DolfinxSolid

            def Solid(*a, **kw):  # noqa: N802
                return DolfinxSolid(*a, comm=self.comm, **kw)
        else:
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
        needs = tuple(getattr(material, "fibre_names", ()))
        if needs and "fibres" not in self.effects:
            raise SceneError(f"solid.material: {name} needs fibre direction(s) {', '.join(needs)}: add the 'fibres' effect and solid.fibres")
        if "fibres" in self.effects and not needs:
            raise SceneError(f"effects: 'fibres' is listed but the material {name} uses no fibre directions")
        fibres = self._fibres(mesh, sd.get("fibres", {})) if needs else None
        pressures = dict(sd["pressure"]) if "pressure" in self.effects else None
        # Pressures in t: of time in FSI, of the load factor (0 to 1) in quasi-static scenes.
        self._load_in_time = bool(pressures) and any(isinstance(v, str) for v in pressures.values()) and "fluid" in self.effects
        for part, v in (pressures or {}).items():
            if isinstance(v, str):
                pressures[part] = scenes.scalar_expression(v, f"solid.pressure.{part}")
            elif self._load_in_time:
                pressures[part] = (lambda t, v=float(v): v)
        try:
            solid = Solid(mesh, material, fibres=fibres,
                          tethers=sd.get("tethers") if "tethers" in self.effects else None,
                          pressures=pressures,
                          clamped=sd.get("clamped", []), volumetric=sd.get("volumetric"), intorder=sd.get("intorder"))
        except ValueError as e:
            raise SceneError(str(e) if str(e).startswith("solid") else f"solid: {e}") from None
        self.built["solid"] = (f"{kind} mesh, {mesh.element_name}, {solid.n_nodes} nodes, {mesh.nelements} elements; "
                               f"material {name} ({', '.join(f'{k} {v:g}' for k, v in params.items() if isinstance(v, (int, float)))})")
        forces = ["elastic stress from the strain energy"] + ([f"fibres {', '.join(needs)}"] if needs else [])
        if solid.volumetric:
            forces.append(f"mean-dilatation volumetric penalty ({solid.volumetric['penalty']}, kappa {solid.volumetric['kappa']:g})")
        if "tethers" in self.effects:
            forces.append("tethers " + ", ".join(f"{k} (beta {v:g})" for k, v in sd["tethers"].items()))
        if "pressure" in self.effects:
            forces.append("follower pressure " + ", ".join(f"{k} ({v:g})" if not isinstance(v, str) else f"{k} ({v})" for k, v in sd["pressure"].items()))
        self.built["solid forces"] = "; ".join(forces)
        return solid

    def _fibres(self, mesh, spec: Mapping[str, Any]) -> Dict[str, Any]:
        """Fibre fields from the scene: a vector, ``{subdomain = vector, ...}``, or (2D)
        ``{angle = degrees from the x axis, mirrored = [subdomains with -angle]}``."""
        out: Dict[str, Any] = {}
        nel = mesh.nelements
        for fname, v in spec.items():
            key = f"solid.fibres.{fname}"
            if isinstance(v, dict) and "angle" in v:
                if mesh.dim != 2:
                    raise SceneError(f"{key}: an angle gives fibres in 2D only; give a vector")
                extra = set(v) - {"angle", "mirrored"}
                if extra:
                    raise SceneError(f"{key}: unknown key(s) {', '.join(sorted(extra))} (angle, mirrored)")
                a = np.full(nel, np.deg2rad(float(v["angle"])))
                for part in v.get("mirrored", []):
                    if part not in mesh.subdomains:
                        raise SceneError(f"{key}.mirrored: unknown subdomain {part!r}; the mesh has {', '.join(sorted(mesh.subdomains))}")
                    a[mesh.subdomains[part]] *= -1.0
                out[fname] = np.stack([np.cos(a), np.sin(a)], axis=1)
            elif isinstance(v, dict):
                field = np.full((nel, mesh.dim), np.nan)
                for part, vec in v.items():
                    if part not in mesh.subdomains:
                        raise SceneError(f"{key}: unknown subdomain {part!r}; the mesh has {', '.join(sorted(mesh.subdomains))}")
                    field[mesh.subdomains[part]] = np.asarray(vec, dtype=float)
                if np.isnan(field).any():
                    raise SceneError(f"{key}: the subdomains {', '.join(v)} do not cover every cell")
                out[fname] = field
            else:
                out[fname] = v
        return out

    def _build_fsi(self, scene: Dict[str, Any]):
        from afsi.fsi import ImmersedSolid

        c = scene.get("coupling", {})
        fdim, sdim = len(scene["fluid"]["cells"]), self.solid.dim
        if fdim != sdim:
            raise SceneError(f"solid.mesh: a {sdim}D solid ({scene['solid']['mesh'].get('kind')} mesh) cannot be immersed in the "
                             f"{fdim}D fluid box (fluid.cells {scene['fluid']['cells']}): give both the same dimension")
        try:
            fsi = ImmersedSolid(self.fluid, self.solid, kernel=c.get("kernel", "ib4"), integrator=c.get("integrator", "euler"))
        except ValueError as e:
            raise SceneError(str(e) if str(e).startswith("coupling") else f"coupling: {e}") from None
        if self._load_in_time:
            fsi.load_of_time = lambda t: t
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
            self.built["solid start"] = f"stretched by {stretch.tolist()} about {centre.tolist()}"
        self._check_inside_box(np.asarray(fsi.X), scene["fluid"], "solid.mesh" + (" (placed by solid.initial)" if init is not None else ""))
        self.built["coupling"] = (f"kernel {fsi.ib.kernel} between the velocity lattice and the solid's nodes: spreading and interpolation "
                                  f"every step, {'forward Euler' if fsi.integrator == 'euler' else 'explicit midpoint'}")
        return fsi

    @staticmethod
    def _check_inside_box(X: np.ndarray, fl: Mapping[str, Any], key: str) -> None:
        """An immersed solid's nodes all lie in the fluid box (the first one outside is named)."""
        lo, hi = np.asarray(fl["lower"], dtype=float), np.asarray(fl["upper"], dtype=float)
        tol = 1e-12 * float(np.max(hi - lo))
        outside = np.flatnonzero(np.any((X < lo - tol) | (X > hi + tol), axis=1))
        if outside.size:
            i = int(outside[0])
            box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi))
            raise SceneError(f"{key}: the solid's node {i} at ({', '.join(f'{v:g}' for v in X[i])}) is outside the fluid box {box} "
                             f"({outside.size} of {X.shape[0]} nodes are); move the solid or enlarge fluid.lower/fluid.upper")

    def _build_probes(self, spec: Mapping[str, Any]) -> Dict[str, Any]:
        """``probes``: ``name = {point = [...]}`` (a solid material point, reference coordinates:
        its displacement) or ``name = {velocity = [...]}`` (the fluid velocity at a point)."""
        out: Dict[str, Any] = {}
        self._unbuilt_probes: list = []
        for name, p in spec.items():
            key = f"probes.{name}"
            if not isinstance(p, dict) or len(p) != 1 or next(iter(p)) not in ("point", "velocity"):
                raise SceneError(f"{key}: expected {{point = [...]}} (solid) or {{velocity = [...]}} (fluid), got {p!r}")
            kind, where = next(iter(p.items()))
            owner = self.solid if kind == "point" else self.fluid
            if owner is None:  # the scene leaves out what it probes
                self._unbuilt_probes.append(key)
                continue
            dim = owner.dim if kind == "point" else owner.spaces.dim
            try:
                pt = np.asarray(where, dtype=float).reshape(1, -1)
            except (TypeError, ValueError):
                raise SceneError(f"{key}.{kind}: give {dim} coordinates, got {where!r}") from None
            if pt.shape != (1, dim) or not np.isfinite(pt).all():
                raise SceneError(f"{key}.{kind}: give {dim} coordinates, got {where!r}")
            try:
                (self.solid.position_at if kind == "point" else self.fluid.velocity_at)(pt)
            except ValueError as e:
                raise SceneError(f"{key}: {e}") from None
            out[name] = (kind, pt)
        return out

    @property
    def probe_columns(self) -> list:
        names = []
        for name, (kind, pt) in self.probes.items():
            names += [f"{name}_{c}" for c in (("dx", "dy", "dz") if kind == "point" else ("u", "v", "w"))[: pt.shape[1]]]
        return names

    def probe_values(self) -> list:
        """The probes now, in the order of :attr:`probe_columns`."""
        vals: list = []
        for kind, pt in self.probes.values():
            vals += list(self.solid.position_at(pt)[0] - pt[0]) if kind == "point" else list(self.fluid.velocity_at(pt)[0])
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
            from afsi import guards

            limits = guards.estimated_limits(self)
            if limits:
                lines.append("time step: " + "; ".join(f"estimated {kind} limit {lim:.3g} ({why})" for kind, lim, why in limits))
        if self.probes:
            lines.append(f"probes: {', '.join(self.probe_columns)}")
        unbuilt = [key for effect, key in EFFECT_KEYS.items() if effect not in self.effects and self.scene.get(key.split('.')[0], {}).get(key.split('.')[1])]
        if self.fluid is not None and "convection" not in self.effects:
            unbuilt.append("convection")
        if self.fluid is not None and "viscosity" not in self.effects:
            unbuilt.append("viscosity")
        unbuilt += self._unbuilt_probes
        if unbuilt:
            lines.append(f"not built (effect not listed): {', '.join(unbuilt)}")
        return lines

    def state(self) -> Dict[str, Any]:
        """The state a run resumes from, in the back end's own layout (arrays are not copied:
        steps replace them); :meth:`save` writes it in lattice order, which both back ends read."""
        st: Dict[str, Any] = {"step": self.step_count}
        if self.fluid is not None:
            st.update(t=self.fluid.t, u=self.fluid.u, p=self.fluid.p)
        if self.fsi is not None:
            st["X"] = self.fsi.X
        elif self.solid is not None:
            st["solid_u"] = self.solid.u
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
            if bool(st.get("lattice", False)) or sp.comm is None:
                if u.shape != (sp.dim, sp.velocity_grid.num_nodes) or p.shape != (sp.pressure_grid.num_nodes,):
                    raise SimulationError(f"checkpoint: its velocity has shape {u.shape}, this scene's fluid "
                                          f"{(sp.dim, sp.velocity_grid.num_nodes)}; resume with the same fluid.cells")
                u, p = sp.from_lattice(u), sp.from_lattice(p, "pressure")
            self.fluid.u, self.fluid.p = u, p
        if self.fsi is not None:
            self.fsi.set_positions(np.array(st["X"], dtype=float))
        elif self.solid is not None and "solid_u" in st:
            self.solid.u = np.array(st["solid_u"], dtype=float)

    def save(self, path: str, st: Optional[Mapping[str, Any]] = None) -> None:
        """Writes a checkpoint (``.npz``) of ``st`` (default: the current state), fluid fields in
        lattice order. Every rank calls it (the fields are gathered); rank 0 writes."""
        st = dict(self.state() if st is None else st)
        if self.fluid is not None:
            sp = self.fluid.spaces
            st.update(u=sp.to_lattice(st["u"]), p=sp.to_lattice(st["p"], "pressure"), lattice=True)
        if self.rank == 0:
            tmp = path + ".tmp.npz"
            np.savez(tmp, **st)
            os.replace(tmp, path)

    def run(self, progress: Optional[Any] = None) -> Dict[str, Any]:
        """Steps to ``time.end``; returns the run summary. ``progress(sim)`` is called every step.

        A solid-only scene is quasi-static: its loads ramp over ``time.end / time.dt`` load steps.
        A step that cannot go on (non-finite velocity, an inverted element) raises
        :class:`SimulationError` and leaves the state before it in :attr:`last_good`."""
        if self.fluid is None:
            return self._run_static(progress)
        from afsi.solid import SolidError

        self.check()
        f = self.fluid
        steps = self.total_steps
        t0 = time.perf_counter()
        # The state before the previous step, too: an inverted element shows when the forces of
        # the configuration the previous step made are computed, so that state is the last good one.
        previous = good = self.state()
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
                    raise SimulationError(message) from None
                if self.fsi is None:
                    self.timers["fluid solve"] += time.perf_counter() - ts
                self.step_count += 1
                sp = f.spaces
                bad = [name for name, x in (("velocity", f.u), ("pressure", f.p)) if not sp.all_finite(x)]
                if bad:
                    self.last_good = good
                    self.restore(good)
                    raise SimulationError(f"non-finite fluid {' and '.join(bad)} at t = {f.t + f.dt:.6g} (step {self.step_count + 1}); "
                                          f"reduce time.dt (now {f.dt:g}) or refine fluid.cells")
                self.max_velocity = sp.max_abs(f.u)
                if progress is not None:
                    progress(self)
        finally:
            self.wall_time += time.perf_counter() - t0
        return self.summary()

    def check(self) -> list:
        """The guards before a run (:func:`afsi.guards.check_time_step`): returns the warnings
        (also kept in :attr:`warnings`), raises :class:`SimulationError` when ``time.dt`` is
        refused. Done once; :meth:`run` calls it."""
        if self._checked is None:
            from afsi import guards

            warnings, refusal = guards.check_time_step(self)
            if refusal is not None:
                raise SimulationError(refusal)
            self._checked = warnings
        return self._checked

    @property
    def warnings(self) -> list:
        return list(self._checked or [])

    def _run_static(self, progress: Optional[Any]) -> Dict[str, Any]:
        from afsi.solid import SolidError

        steps = self.total_steps
        t0 = time.perf_counter()

        def report(step: int, iterations: int, residual: float) -> None:
            self.step_count = step
            self.newton_iterations.append(iterations)
            if progress is not None:
                progress(self)

        good = self.state()
        try:
            self.solid.solve_static(load_steps=steps, progress=report)
        except SolidError as e:
            self.last_good = good
            raise SimulationError(str(e)) from None
        finally:
            dt = time.perf_counter() - t0
            self.wall_time += dt
            self.timers["solid solve"] += dt
        return self.summary()

    def cost(self) -> Dict[str, Dict[str, float]]:
        """Seconds, milliseconds per step and share of the wall time of each phase that ran."""
        n = max(self.step_count, 1)
        total = max(self.wall_time + self.timers.get("output", 0.0), 1e-12)
        out = {k: {"s": v, "ms_per_step": 1e3 * v / n, "share": v / total} for k, v in self.timers.items() if v > 0}
        rest = total - sum(self.timers.values())
        if rest > 0:
            out["other"] = {"s": rest, "ms_per_step": 1e3 * rest / n, "share": rest / total}
        return out

    def summary(self) -> Dict[str, Any]:
        from afsi.solid import SolidError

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
        }
        if self.solid is not None:
            try:
                out["solid_area" if self.solid.dim == 2 else "solid_volume"] = self.solid.volume()
            except SolidError:
                out["solid_area" if self.solid.dim == 2 else "solid_volume"] = None
        if self.probes:
            out["probes"] = dict(zip(self.probe_columns, self.probe_values()))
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
