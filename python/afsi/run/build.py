"""Building a simulation's parts from a resolved scene, through the registries.

Each builder takes what it needs and returns what it built; nothing passes between them through
hidden state. Only what the scene's effects call for is built: :func:`effects` checks the list,
and the caller builds the fluid only with ``"fluid"``, the solid only with ``"solid"``, the
coupling only with both. Back ends come from :mod:`afsi.backends.base` (by the scene's
``backend`` key), materials from :mod:`afsi.materials`, meshes from :func:`mesh_builders`, integrators
from :mod:`afsi.integrators`. What was built is described, one line per part, in ``built`` (for
the plan).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from afsi import core
from afsi import scene as scenes
from afsi.backends import base as backends
from afsi.errors import OutsideBoxError, SceneError
from afsi.solid import Solid

__all__ = [
    "EFFECT_KEYS",
    "PROBE_KINDS",
    "Cavity",
    "CavityCentre",
    "KNOWN_EFFECTS",
    "Context",
    "body_force",
    "check_inside_box",
    "effects",
    "fibres",
    "fluid",
    "fsi",
    "mesh_builders",
    "probes",
    "solid",
]

KNOWN_EFFECTS = (
    "fluid",
    "viscosity",
    "convection",
    "body_force",
    "solid",
    "elasticity",
    "fibres",
    "active",
    "pressure",
    "tethers",
    "held",
    "driven",
    "inertia",
    "gravity",
)
# "fluid" and "solid" together: the solid is immersed in the fluid (FSI).
EFFECT_KEYS = {
    "body_force": "fluid.body_force",
    "fibres": "solid.fibres",
    "active": "solid.active",
    "pressure": "solid.pressure",
    "tethers": "solid.tethers",
    "held": "solid.held",
    "driven": "solid.driven",
    "inertia": "solid.density",
    "gravity": "fluid.gravity",
}
# (for a scene of several bodies, "solid." stands for each "solids.NAME.")


def mesh_builders() -> dict[str, Callable[..., Any]]:
    """The solid meshes a scene names by ``solid.mesh.kind``."""
    from afsi import meshes

    return {
        "land_beam": meshes.land_beam,
        "ventricle": meshes.ventricle,
        "box": meshes.box,
        "rectangle": meshes.rectangle,
        "disc": meshes.disc,
        "valve_leaflets": meshes.valve_leaflets,
        "file": meshes.read,
    }


@dataclass
class Context:
    """What every builder of one scene shares: the scene, its effects, the back end and its
    communicator, and the plan's lines (``built``) that the builders add to."""

    scene: dict[str, Any]
    effects: tuple[str, ...]
    backend: backends.Backend
    comm: Any = None
    built: dict[str, str] = field(default_factory=dict)


def effects(scene: Mapping[str, Any]) -> tuple[str, ...]:
    """The scene's effects, checked: known names, a fluid or a solid, a solid with elasticity,
    and every listed effect's table present."""
    effects = scene.get("effects", ["fluid", "viscosity", "convection"])
    unknown = [e for e in effects if e not in KNOWN_EFFECTS]
    if unknown:
        raise SceneError(f"effects: unknown effect(s) {', '.join(map(repr, unknown))}; known: {', '.join(KNOWN_EFFECTS)}")
    if "fluid" not in effects and "solid" not in effects:
        raise SceneError("effects: name 'fluid' (a flow), 'solid' (a quasi-static solid) or both (FSI)")
    tables = scenes.body_tables(scene) if "solid" in effects else []
    if "solid" in effects and "elasticity" not in effects and any("material" in t for _, t in tables):
        raise SceneError("effects: a 'solid' needs 'elasticity' (its material's stress; only a held or driven body has none); add it")
    if "solid" in effects and "fluid" not in effects and ("solids" in scene or any("held" in t or "driven" in t for _, t in tables)):
        raise SceneError("effects: several bodies, and held or driven ones, are bodies in flow: add 'fluid'")
    for key, t in tables:
        if "material" not in t and not any(e in effects and e in t for e in ("held", "driven")):
            raise SceneError(
                f"{key}: a body without a material must be held or driven (list the effect 'held' or 'driven' and give {key}.held or .driven)"
            )
    for effect, key in EFFECT_KEYS.items():
        sect, name = key.split(".")
        if effect not in effects or sect not in effects:
            continue
        if sect == "solid":
            if not any(t.get(name) for _, t in tables):
                where = key if "solids" not in scene else f"no body has it (solids.NAME.{name})"
                raise SceneError(f"effects: {effect!r} is listed but {where} is missing or empty")
        elif not scene.get(sect, {}).get(name):
            raise SceneError(f"effects: {effect!r} is listed but {key} is missing or empty")
    return tuple(effects)


# -- the fluid ---------------------------------------------------------------------------------


def _boundary_conditions(fl: Mapping[str, Any], dim: int) -> dict[str, tuple]:
    bcs: dict[str, tuple] = {}
    for face, spec in fl.get("boundary", {}).items():
        key = f"fluid.boundary.{face}"
        if spec in ("noslip", "traction"):
            bcs[face] = (spec,)
        elif isinstance(spec, dict) and set(spec) == {"velocity"}:
            bcs[face] = ("velocity", scenes.velocity_expression(spec["velocity"], dim, key + ".velocity"))
        else:
            raise SceneError(f'{key}: expected "noslip", "traction" or {{velocity = [...]}}, got {spec!r}')
    return bcs


_CONVECTION_KINDS = {"euler": "forward Euler", "ab3": "third-order Adams-Bashforth"}


def fluid(ctx: Context):
    """The :class:`afsi.fluid.ProjectionFluid` of ``scene.fluid`` on the back end's box spaces."""
    from afsi.fluid import ProjectionFluid

    fl, dt = ctx.scene["fluid"], ctx.scene["time"]["dt"]
    dim, k = len(fl["cells"]), fl.get("order", 2)
    try:
        spaces = ctx.backend.fluid_spaces(fl["lower"], fl["upper"], fl["cells"], k, ctx.comm, kernels=fl.get("kernels"))
    except ValueError as e:
        raise SceneError(f"fluid: {e}") from None
    bcs = _boundary_conditions(fl, dim)
    try:
        fluid = ProjectionFluid(
            spaces,
            rho=fl["density"],
            mu=fl["viscosity"],
            dt=dt,
            bcs=bcs,
            scheme=fl.get("scheme", "chorin"),
            convection="convection" in ctx.effects,
            viscosity="viscosity" in ctx.effects,
            solver=fl.get("solver", "auto"),
            convection_scheme=fl.get("convection_scheme", "euler"),
            convection_form=fl.get("convection_form", "convective"),
        )
    except ValueError as e:
        raise SceneError(str(e)) from None
    if fl.get("initial") is not None:  # fluid.initial: the velocity at t = 0, expressions in x, y, z
        u0 = scenes.velocity_expression(fl["initial"], dim, "fluid.initial")
        fluid.set_velocity(lambda x: u0(x, 0.0))
        ctx.built["fluid start"] = f"velocity {fl['initial']}"
    cells = " x ".join(map(str, fl["cells"]))
    ext = " x ".join(f"{hi - lo:g}" for lo, hi in zip(fl["lower"], fl["upper"]))
    ctx.built["fluid"] = (
        f"Q{k}/Q1 on {cells} cells ({ext}), {spaces.velocity_grid.num_nodes} velocity points per component, "
        f"{fluid.scheme} projection, {fluid.solver} solver, density {fluid.rho:g}, dt {dt:g} "
        f"({ctx.backend.label(ctx.comm)}{', ' + spaces.kernels + ' kernels' if hasattr(spaces, 'kernels') else ''})"
    )
    terms = (
        ["mass"]
        + (
            [f"convection ({fluid.convection_form} form, explicit, {_CONVECTION_KINDS[fluid.convection_scheme]}, sum-factorized)"]
            if fluid.convection
            else []
        )
        + ([f"viscosity {fluid.mu:g} (implicit)"] if "viscosity" in ctx.effects else [])
        + ["pressure Poisson", "velocity correction"]
    )
    ctx.built["fluid step"] = ", ".join(terms)
    ctx.built["fluid boundary"] = ", ".join(f"{f} {bc[0]}" for f, bc in fluid.bcs.items())
    return fluid


def body_force(ctx: Context, fluid) -> Callable[[float], Any]:
    """The load vector of ``fluid.body_force`` (a force density, one expression per component in
    x, y, z, t) as a function of t, evaluated once if it does not depend on t."""
    spec = ctx.scene["fluid"]["body_force"]
    g = scenes.velocity_expression(spec, fluid.spaces.dim, "fluid.body_force")
    X = fluid.spaces.velocity_points
    steady = not any("t" in compile(str(c), "body_force", "eval").co_names for c in spec)
    ctx.built["body force"] = f"{spec}" + (" (constant)" if steady else " (per step)")
    if steady:
        load = fluid.spaces.mass(g(X, 0.0))
        return lambda t: load
    return lambda t: fluid.spaces.mass(g(X, t))


# -- the solid ---------------------------------------------------------------------------------


def _mesh(spec: Mapping[str, Any], key: str = "solid"):
    """The mesh of ``spec`` (``kind`` and its builder's arguments) and, with ``subdomains =
    {NAME = "condition in x, y, z"}``, those named sets of the elements whose centroids meet the
    conditions (in the reference configuration; beside the subdomains the mesh has)."""
    m = dict(spec)
    kind = m.pop("kind", None)
    regions = m.pop("subdomains", None)
    builders = mesh_builders()
    if kind not in builders:
        raise SceneError(f"{key}.mesh.kind: unknown mesh {kind!r}; valid: {', '.join(builders)}")
    try:
        mesh = builders[kind](**m)
    except (TypeError, ValueError) as e:
        raise SceneError(f"{key}.mesh: {e}") from None
    if regions is None:
        return kind, mesh
    if not isinstance(regions, dict) or not regions:
        raise SceneError(f'{key}.mesh.subdomains must be a table {{NAME = "condition in x, y, z", ...}}, got {regions!r}')
    sk = mesh.mesh
    centroids = sk.p[:, sk.t].mean(axis=1)
    named = dict(mesh.subdomains)
    for name, text in regions.items():
        where = f"{key}.mesh.subdomains.{name}"
        if name in named:
            raise SceneError(f"{where}: the {kind} mesh already has a subdomain {name!r}")
        elements = np.flatnonzero(scenes.region_expression(text, mesh.dim, where)(centroids))
        if elements.size == 0:
            raise SceneError(f"{where}: no element's centroid meets {text!r}")
        named[name] = elements
    named.pop("all")
    return kind, type(mesh)(sk, mesh.element_name, mesh.boundaries, named, check=False)


HELIX_PARTS = ("fibre", "sheet", "normal")
#: how a held or driven body is held (:mod:`afsi.bodies`)
HOLD_METHODS = ("constraint", "penalty")


def fibres(mesh, spec: Mapping[str, Any], prefix: str = "solid", geometry: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Fibre fields from the scene: a vector, ``{subdomain = vector, ...}``, (2D)
    ``{angle = degrees from the x axis, mirrored = [subdomains with -angle]}``, or on the
    ventricle mesh (``geometry``: its mesh table) ``{rule = "helix", endo = 90, epi = -90, part =
    "fibre"}``: the helix angle from the circumferential direction, linear through the wall
    (:func:`afsi.meshes.ventricle_fibres`, at the quadrature points), ``part`` one of :data:`HELIX_PARTS` (the
    fibre, the transmural sheet direction or the normal of the two)."""
    out: dict[str, Any] = {}
    nel = mesh.nelements
    for fname, v in spec.items():
        key = f"{prefix}.fibres.{fname}"
        if isinstance(v, dict) and "rule" in v:
            out[fname] = _helix(mesh, v, key, geometry or {})
        elif isinstance(v, dict) and "angle" in v:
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
            fld = np.full((nel, mesh.dim), np.nan)
            for part, vec in v.items():
                if part not in mesh.subdomains:
                    raise SceneError(f"{key}: unknown subdomain {part!r}; the mesh has {', '.join(sorted(mesh.subdomains))}")
                fld[mesh.subdomains[part]] = np.asarray(vec, dtype=float)
            if np.isnan(fld).any():
                raise SceneError(f"{key}: the subdomains {', '.join(v)} do not cover every cell")
            out[fname] = fld
        else:
            out[fname] = v
    return out


def _helix(mesh, v: Mapping[str, Any], key: str, geometry: Mapping[str, Any]) -> Callable[[np.ndarray], np.ndarray]:
    """The field of a ``rule = "helix"`` fibre table (:func:`fibres`), a function of the
    reference position that the solid evaluates at its quadrature points."""
    from afsi import meshes

    extra = set(v) - {"rule", "endo", "epi", "part"}
    if extra:
        raise SceneError(f"{key}: unknown key(s) {', '.join(sorted(extra))} (rule, endo, epi, part)")
    if v["rule"] != "helix":
        raise SceneError(f"{key}.rule: unknown rule {v['rule']!r}; valid: helix")
    if geometry.get("kind") != "ventricle":
        raise SceneError(f"{key}: the helix rule follows the ventricle's wall: it needs mesh.kind = 'ventricle', not {geometry.get('kind')!r}")
    part = v.get("part", "fibre")
    if part not in HELIX_PARTS:
        raise SceneError(f"{key}.part: {part!r} is not one of {', '.join(HELIX_PARTS)}")
    angles = {}
    for end, default in (("endo", 90.0), ("epi", -90.0)):
        a = v.get(end, default)
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not np.isfinite(a):
            raise SceneError(f"{key}.{end}: an angle in degrees, got {a!r}")
        angles[end] = float(a)
    radii = {k: float(geometry[k]) for k in ("rs_endo", "rl_endo", "rs_epi", "rl_epi") if k in geometry}
    name = {"fibre": "f", "sheet": "s", "normal": "n"}[part]
    return lambda X: meshes.ventricle_fibres(X.T, **angles, **radii)[name]


def _pressures(ctx: Context, sd: Mapping[str, Any], key: str = "solid") -> tuple[dict[str, Any] | None, bool]:
    """The follower pressures (numbers or functions) and whether the loads are functions of
    time: in FSI they are (expressions in t, numbers constant in time), in quasi-static scenes
    they are of the load factor (0 to 1; numbers scaled by it)."""
    if "pressure" not in ctx.effects or not sd.get("pressure"):
        return None, False
    pressures = dict(sd["pressure"])
    in_time = "fluid" in ctx.effects  # numbers then constant: the body's other loads may be of time
    for part, v in pressures.items():
        if isinstance(v, str):
            pressures[part] = scenes.scalar_expression(v, f"{key}.pressure.{part}")
        elif in_time:
            pressures[part] = lambda t, v=float(v): v
    return pressures, in_time


def _active(ctx: Context, sd: Mapping[str, Any], key: str) -> tuple[dict[str, Any] | None, bool]:
    """The body's active stress, ``{fibre, tension}`` with the tension a number or a function of
    (t, X), and whether it is a function of time (in FSI, where a number is constant in time; in
    a quasi-static scene t is the load factor and a number is scaled by it); None without the
    effect ``active`` or the table."""
    if "active" not in ctx.effects or not sd.get("active"):
        return None, False
    spec = sd["active"]
    where = f"{key}.active"
    if not isinstance(spec, dict):
        raise SceneError(f"{where} must be a table {{tension = ..., fibre = ...}}, got {spec!r}")
    unknown = sorted(set(spec) - {"tension", "fibre"})
    if unknown:
        raise SceneError(f"{where}: unknown key(s) {', '.join(unknown)} (tension, fibre)")
    if "tension" not in spec or "fibre" not in spec:
        raise SceneError(f"{where}: give tension (a number or an expression in t, x, y, z) and fibre (a name in {key}.fibres)")
    fib = sd.get("fibres") or {}
    if "fibres" not in ctx.effects or not fib:
        raise SceneError(f"{where}: an active stress acts along a fibre: add the 'fibres' effect and {key}.fibres.{spec['fibre']}")
    if spec["fibre"] not in fib:
        raise SceneError(f"{where}.fibre: unknown fibre {spec['fibre']!r}; {key}.fibres has {', '.join(sorted(fib))}")
    T = spec["tension"]
    in_time = "fluid" in ctx.effects  # as the pressures (_pressures)
    if isinstance(T, str):
        T = scenes.field_expression(T, f"{where}.tension")
    elif isinstance(T, bool) or not isinstance(T, (int, float)):
        raise SceneError(f"{where}.tension: a number or an expression in t, x, y, z, got {T!r}")
    elif in_time:
        T = (lambda v: lambda t, X: np.full(X.shape[1], v))(float(T))
    return {"fibre": spec["fibre"], "tension": T}, in_time


def _body(ctx: Context, sd: Mapping[str, Any], key: str) -> tuple[Any, bool, str]:
    """One body of the scene (``key``: ``solid`` or ``solids.NAME``): a solid on the back end,
    or, without a material, a :class:`afsi.bodies.RigidBody` (nothing elastic is built); whether
    its loads are functions of time; and the plan's lines under ``label``."""
    from afsi import materials
    from afsi.bodies import RigidBody

    label = "solid" if key == "solid" else f"body {key.split('.', 1)[1]}"
    kind, mesh = _mesh(sd["mesh"], key)
    if "material" not in sd:
        body = RigidBody(mesh, sd.get("intorder"))
        ctx.built[label] = (
            f"{kind} mesh, {mesh.element_name}, {body.n_nodes} nodes, {mesh.nelements} elements; no material (rigid: no elasticity built)"
        )
        return body, False, label
    if scenes.by_subdomain(sd["material"]):
        material, name, params = _materials_by_subdomain(sd["material"], mesh, key)
    else:
        params = dict(sd["material"])
        name = params.pop("name")
        try:
            material = materials.make(name, mesh.dim, **params)
        except ValueError as e:
            raise SceneError(f"{key}.material: {e}") from None
    needs = tuple(getattr(material, "fibre_names", ()))
    if needs and ("fibres" not in ctx.effects or not sd.get("fibres")):
        raise SceneError(f"{key}.material: {name} needs fibre direction(s) {', '.join(needs)}: add the 'fibres' effect and {key}.fibres")
    active, active_in_time = _active(ctx, sd, key)
    if "fibres" in ctx.effects and not needs and active is None and key == "solid":
        raise SceneError(f"effects: 'fibres' is listed but the material {name} uses no fibre directions")
    pressures, in_time = _pressures(ctx, sd, key)
    in_time = in_time or active_in_time
    tethers = sd.get("tethers") if "tethers" in ctx.effects and sd.get("tethers") else None
    try:
        s = Solid(
            mesh,
            material,
            assembler=ctx.backend.assembler(),
            comm=ctx.comm,
            fibres=fibres(mesh, sd.get("fibres", {}), key, sd["mesh"]) if needs or active else None,
            tethers=tethers,
            pressures=pressures,
            clamped=sd.get("clamped", []),
            volumetric=sd.get("volumetric"),
            intorder=sd.get("intorder"),
            **({"active": active} if active else {}),
        )
    except ValueError as e:
        text = str(e).replace("solid", key, 1) if str(e).startswith("solid") else f"{key}: {e}"
        raise SceneError(text) from None
    ctx.built[label] = f"{kind} mesh, {mesh.element_name}, {s.n_nodes} nodes, {mesh.nelements} elements; material {name}" + (
        f" ({', '.join(f'{k} {v:g}' for k, v in params.items() if isinstance(v, (int, float)))})" if params else ""
    )
    forces = ["elastic stress from the strain energy"] + ([f"fibres {', '.join(needs)}"] if needs else [])
    if s.volumetric:
        forces.append(f"mean-dilatation volumetric penalty ({s.volumetric['penalty']}, kappa {s.volumetric['kappa']:g})")
    if tethers:
        forces.append("tethers " + ", ".join(f"{k} (beta {v:g})" for k, v in tethers.items()))
    if active:
        forces.append(f"active stress along {active['fibre']} ({sd['active']['tension']})")
    if pressures:
        forces.append("follower pressure " + ", ".join(f"{k} ({v:g})" if not isinstance(v, str) else f"{k} ({v})" for k, v in sd["pressure"].items()))
    ctx.built[f"{label} forces"] = "; ".join(forces)
    return s, in_time, label


def _materials_by_subdomain(spec: Mapping[str, Any], mesh, key: str):
    """``{SUBDOMAIN = {name = ..., ...}, ...}``: an :class:`afsi.materials.BySubdomain`, its
    name for the plan, and no parameters of its own (each part's are in its name)."""
    from afsi import materials

    parts = []
    for part, m in spec.items():
        if part not in mesh.subdomains:
            raise SceneError(f"{key}.material.{part}: unknown subdomain {part!r}; the mesh has {', '.join(sorted(mesh.subdomains)) or 'none'}")
        params = dict(m)
        name = params.pop("name")
        try:
            parts.append((part, mesh.subdomains[part], materials.make(name, mesh.dim, **params)))
        except ValueError as e:
            raise SceneError(f"{key}.material.{part}: {e}") from None
    try:
        material = materials.BySubdomain(parts, mesh.nelements)
    except ValueError as e:
        raise SceneError(f"{key}.material: {e}") from None

    def numbers(m) -> str:
        return ", ".join(f"{k} {v:g}" for k, v in m.params.items() if isinstance(v, (int, float)))

    label = ", ".join(f"{part}: {m.name} ({numbers(m)})" for part, _, m in parts)
    return material, f"by subdomain: {label}", {}


def _hold(ctx: Context, body, sd: Mapping[str, Any], key: str, label: str):
    """The body's hold (``held`` or ``driven``, if listed): an :class:`afsi.bodies.Constraint`
    (``method = "constraint"``, the default) or an :class:`afsi.bodies.Penalty` (``method =
    "penalty"``, the default where a ``kappa`` is given); or None."""
    from afsi.bodies import MARKERS, Constraint, Penalty

    given = [k for k in ("held", "driven") if k in sd and k in ctx.effects]
    if not given:
        return None
    if len(given) == 2:
        raise SceneError(f"{key}: a body is held or driven, not both")
    which = given[0]
    spec, pkey = sd[which], f"{key}.{which}"
    method = spec.get("method", "penalty" if "kappa" in spec else "constraint")
    if method not in HOLD_METHODS:
        raise SceneError(f"{pkey}.method: unknown method {method!r}; valid: {', '.join(HOLD_METHODS)}")
    own = {"constraint": {"tolerance", "retract", "markers"}, "penalty": {"kappa"}}[method]
    allowed = {"method", "subdomains"} | own | ({"position"} if which == "driven" else set())
    extra = set(spec) - allowed
    if extra:
        other = [k for k in extra if k in {"kappa", "tolerance", "retract", "markers"}]
        hint = f"; {', '.join(other)} is the other method's" if other else ""
        raise SceneError(f"{pkey}: unknown key(s) {', '.join(sorted(extra))} for method {method!r} ({', '.join(sorted(allowed))}){hint}")
    motion = None
    if which == "driven":
        if "position" not in spec:
            raise SceneError(
                f"{pkey}: a driven body needs its motion: {pkey}.position, one expression per component in x, y, z (the reference point) and t"
            )
        motion = scenes.velocity_expression(spec["position"], body.dim, f"{pkey}.position")
    parts = spec.get("subdomains")
    elements = None
    if parts is not None:
        mesh = body.mesh
        if not isinstance(parts, list) or not parts or not all(isinstance(p, str) for p in parts):
            raise SceneError(f"{pkey}.subdomains must be a list of subdomain names, got {parts!r}")
        unknown = [p for p in parts if p not in mesh.subdomains]
        if unknown:
            raise SceneError(
                f"{pkey}.subdomains: unknown subdomain(s) {', '.join(unknown)}; the mesh has {', '.join(sorted(mesh.subdomains)) or 'none'}"
            )
        elements = np.unique(np.concatenate([mesh.subdomains[p] for p in parts]))
    where = f"subdomains {', '.join(parts)}" if parts else "the whole body"
    what = "held in place" if which == "held" else f"driven to {spec['position']}"
    if method == "penalty":
        kappa = spec.get("kappa")
        if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or not (np.isfinite(kappa) and kappa > 0):
            raise SceneError(f"{pkey}.kappa must be a positive number (the penalty's stiffness per unit area or volume), got {kappa!r}")
        hold: Any = Penalty(body.mesh, kappa, motion, elements, sd.get("intorder"))
        ctx.built[f"{label} {which}"] = f"{what} over {where} by a penalty (kappa {kappa:g}, area {hold.measure:.4g})"
        return hold
    tol = spec.get("tolerance", 1e-3)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (np.isfinite(tol) and tol > 0):
        raise SceneError(f"{pkey}.tolerance must be a positive number (lattice spacings a step may leave a node off its target), got {tol!r}")
    retract = spec.get("retract", 0.0)
    if isinstance(retract, bool) or not isinstance(retract, (int, float)) or not (np.isfinite(retract) and retract >= 0):
        raise SceneError(f"{pkey}.retract must be a number >= 0 (lattice spacings the surface nodes move inward), got {retract!r}")
    if retract and "material" in sd:
        raise SceneError(f"{pkey}.retract: only a body without a material (rigid) can have its surface retracted")
    markers = spec.get("markers", "surface")
    if markers not in MARKERS:
        raise SceneError(f"{pkey}.markers must be one of {', '.join(repr(m) for m in MARKERS)} (where the hold's force acts), got {markers!r}")
    hold = Constraint(body.mesh, motion, elements, sd.get("intorder"), tolerance=tol, retract=retract, markers=markers)
    nodes = "surface nodes" if markers == "surface" else "nodes, surface and inside,"
    ctx.built[f"{label} {which}"] = (
        f"{what} over {where} exactly (the force on its {nodes} solved each step so that the fluid carries them to their targets, "
        f"to {tol:g} lattice spacings" + (f"; the surface retracted {retract:g} lattice spacings inward)" if retract else ")")
    )
    return hold


def solid(ctx: Context) -> tuple[Any, bool]:
    """The solid of the scene and whether its loads are functions of time (for :func:`fsi`):
    the :class:`afsi.solid.Solid` of ``scene.solid`` on the back end; or, for several bodies
    (``solids``) or a held or driven one, an :class:`afsi.bodies.Bodies` of them, whose load
    factor is the time (each body maps it to its own)."""
    from afsi.bodies import Bodies, Member

    tables = scenes.body_tables(ctx.scene)
    members = []
    for key, sd in tables:
        body, in_time, label = _body(ctx, sd, key)
        hold = _hold(ctx, body, sd, key, label)
        members.append(Member(key.split(".", 1)[1] if "." in key else "solid", body, hold, in_time))
    if len(members) == 1 and members[0].hold is None and "solids" not in ctx.scene:
        return members[0].body, members[0].load_in_time
    dims = {m.body.dim for m in members}
    if len(dims) != 1:
        raise SceneError(f"solids: every body needs the same dimension, got {', '.join(f'{m.name} {m.body.dim}D' for m in members)}")
    return Bodies(members), True


# -- the coupling ------------------------------------------------------------------------------


def check_inside_box(X: np.ndarray, fluid, key: str) -> None:
    """An immersed solid's nodes all lie in the fluid box, by the coupling's own wall policy
    (:func:`afsi.core.clip_to_box` with the couplings' wall tolerance: what a run would take on
    the wall is inside); the first node outside is named."""
    from afsi.coupling import IBInterpolation

    grid = fluid.spaces.velocity_grid
    try:
        core.clip_to_box(grid, X, IBInterpolation.WALL_TOLERANCE)
    except OutsideBoxError as e:
        i = e.index
        box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(grid.lower, grid.upper))
        raise SceneError(
            f"{key}: the solid's node {i} at ({', '.join(f'{v:g}' for v in X[i])}) is outside the fluid box {box} "
            f"({e.count} of {X.shape[0]} nodes are); move the solid or enlarge fluid.lower/fluid.upper"
        ) from None


def _initial_positions(ctx: Context, s) -> np.ndarray | None:
    """``solid.initial`` (each body's, for several): an affine start about a centre,
    ``x = c + diag(stretch) (X - c)``."""
    from afsi.bodies import Bodies

    X = np.array(s.X, dtype=float)
    moved = False
    for key, sd in scenes.body_tables(ctx.scene):
        init = sd.get("initial")
        if init is None:
            continue
        try:
            centre = np.asarray(init["center"], dtype=float)
            stretch = np.asarray(init["stretch"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise SceneError(f"{key}.initial: expected {{center = [...], stretch = [...]}}, got {init!r}") from None
        if centre.shape != (s.dim,) or stretch.shape != (s.dim,) or not np.all(stretch > 0):
            raise SceneError(f"{key}.initial: center and stretch need {s.dim} numbers (stretch > 0), got {init!r}")
        rows = s.slice(key.split(".", 1)[1] if "." in key else "solid") if isinstance(s, Bodies) else slice(None)
        X[rows] = centre + (X[rows] - centre) * stretch
        moved = True
        ctx.built["solid start" if key == "solid" else f"body {key.split('.', 1)[1]} start"] = (
            f"stretched by {stretch.tolist()} about {centre.tolist()}"
        )
    return X if moved else None


def _found(find, point: np.ndarray) -> int:
    """The element of ``find``'s mesh that holds ``point``; -1 where none does."""
    try:
        return int(np.asarray(find(*point.reshape(-1, 1)))[0])
    except ValueError:  # outside the mesh
        return -1


def _held_elements(member) -> np.ndarray:
    """The elements of a body that its :class:`afsi.bodies.Constraint` holds (none without one)."""
    from afsi.bodies import Constraint

    h = member.hold
    if not isinstance(h, Constraint) or h.motion is not None:
        return np.zeros(0, int)
    return h.elements


def _check_overlaps(bodies) -> None:
    """No two bodies overlap in their reference configurations: no element centre of one lies
    inside another's mesh (bodies that touch share only boundary points, never an element's
    centre), except where both elements are held exactly in place: a flag's held root may lie
    inside the held cylinder it is clamped into, as one rigid support."""
    members = bodies.members
    for i, a in enumerate(members):
        for b in members[i + 1 :]:
            for first, second in ((a, b), (b, a)):
                m2 = second.body.mesh.mesh
                centres = (m2.p[:, m2.t].mean(axis=1)).T
                m1 = first.body.mesh.mesh
                X1 = first.body.X
                near = np.flatnonzero(np.all((centres >= X1.min(axis=0)) & (centres <= X1.max(axis=0)), axis=1))
                find = m1.element_finder()
                held1, held2 = _held_elements(first), _held_elements(second)
                for k in near:
                    e = _found(find, centres[k])
                    if e < 0 or (np.isin(k, held2) and np.isin(e, held1)):
                        continue
                    raise SceneError(
                        f"solids: the bodies {first.name} and {second.name} overlap (an element of {second.name} centred at "
                        f"({', '.join(f'{v:g}' for v in centres[k])}) lies inside {first.name}); move one, or give them one mesh "
                        "with subdomains (held parts may overlap held parts)"
                    )


_LOAD_KINDS = {
    "adjoint": "the transpose of interpolation (exact power balance)",
    "mass": "the mass matrix times the force density (as the AFSI code)",
    "mass_adjoint": "the mass matrix times the force density, with its exact adjoint as the interpolation",
}


_INERTIA_KINDS = {
    "implicit": "spread with their forces, solved with the fluid's response each step",
    "penalty": "on copies of the nodes tied to them by stiff springs, stepped explicitly (no fluid response solved)",
}


def _excess_mass(ctx: Context, coupled, s, fluid) -> None:
    """The excess masses ``(rho_s - rho_f) w_A`` of the bodies with a ``density`` (``w_A`` each
    node's lumped share of its body's area or volume) and the gravity, given to ``coupled``."""
    from afsi.bodies import Bodies, lumped_measure

    method = ctx.scene.get("coupling", {}).get("inertia", "implicit")  # (its kind checked with the scene's values)
    masses, fluid_masses = np.zeros(coupled.X.shape[0]), np.zeros(coupled.X.shape[0])
    lines = []
    for key, sd in scenes.body_tables(ctx.scene):
        if "density" not in sd:
            continue
        rho = sd["density"]
        if isinstance(rho, bool) or not isinstance(rho, (int, float)) or not (np.isfinite(rho) and rho > 0):
            raise SceneError(f"{key}.density must be a positive number, got {rho!r}")
        name = key.split(".", 1)[1] if "." in key else "solid"
        rows = s.slice(name) if isinstance(s, Bodies) else slice(None)
        body = s.by_name[name].body if isinstance(s, Bodies) else s
        w = lumped_measure(body.mesh, None, sd.get("intorder"))[1]
        masses[rows], fluid_masses[rows] = (float(rho) - fluid.rho) * w, fluid.rho * w
        lines.append(f"{name} {rho:g} (excess {float(rho) - fluid.rho:+g})")
    gravity = None
    if "gravity" in ctx.effects:
        g = ctx.scene["fluid"]["gravity"]
        if (
            not isinstance(g, list)
            or len(g) != s.dim
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in g)
        ):
            raise SceneError(f"fluid.gravity must be {s.dim} finite numbers (the acceleration of gravity), got {g!r}")
        gravity = np.asarray(g, dtype=float)
    try:
        coupled.set_excess_mass(masses, gravity, method, fluid_masses)
    except ValueError as e:
        raise SceneError(f"coupling.inertia = {method!r}: {str(e).removeprefix('fsi: ')}") from None
    ctx.built["inertia"] = (
        "bodies' densities "
        + ", ".join(lines)
        + ": their excess inertia"
        + (f" and weight (gravity {ctx.scene['fluid']['gravity']})" if gravity is not None else "")
        + " "
        + _INERTIA_KINDS[method]
    )


def fsi(ctx: Context, fluid, s, load_in_time: bool):
    """The :class:`afsi.fsi.ImmersedSolid` of the solid in the fluid (``scene.coupling``)."""
    from afsi import integrators
    from afsi.bodies import Bodies
    from afsi.fsi import ImmersedSolid

    c, scene = ctx.scene.get("coupling", {}), ctx.scene
    fdim = len(scene["fluid"]["cells"])
    if fdim != s.dim:
        key, sd = scenes.body_tables(scene)[0]
        raise SceneError(
            f"{key}.mesh: a {s.dim}D solid ({sd['mesh'].get('kind')} mesh) cannot be immersed in the "
            f"{fdim}D fluid box (fluid.cells {scene['fluid']['cells']}): give both the same dimension"
        )
    try:
        coupled = ImmersedSolid(
            fluid,
            s,
            kernel=c.get("kernel", "ib4"),
            integrator=c.get("integrator", "euler"),
            load_of_time=(lambda t: t) if load_in_time else (lambda t: 1.0),
            load=c.get("load", "mass"),
        )
    except ValueError as e:
        raise SceneError(str(e) if str(e).startswith("coupling") else f"coupling: {e}") from None
    start = _initial_positions(ctx, s)
    if start is not None:
        coupled.set_positions(start)
    if isinstance(s, Bodies):
        for m in s.members:
            key = "solid" if m.name == "solid" and "solids" not in scene else f"solids.{m.name}"
            placed = f" (placed by {key}.initial)" if start is not None and "initial" in dict(scenes.body_tables(scene))[key] else ""
            check_inside_box(np.asarray(coupled.X)[s.slice(m.name)], fluid, f"{key}.mesh{placed}")
        _check_overlaps(s)
    else:
        check_inside_box(np.asarray(coupled.X), fluid, "solid.mesh" + (" (placed by solid.initial)" if start is not None else ""))
    if "inertia" in ctx.effects:
        _excess_mass(ctx, coupled, s, fluid)
    elif "gravity" in ctx.effects:
        raise SceneError("effects: 'gravity' acts on the bodies' excess mass over the fluid's: list 'inertia' and give a body its density")
    ctx.built["coupling"] = (
        f"kernel {coupled.ib.kernel} between the velocity lattice and the solid's nodes: spreading and interpolation "
        f"every step, {integrators.INTEGRATORS[coupled.integrator].description}; load {_LOAD_KINDS[coupled.ib.load]}"
    )
    return coupled


# -- probes ------------------------------------------------------------------------------------


class Cavity:
    """The volume of a solid's cavity: inside the surface part ``part`` (the triangles of
    :meth:`afsi.meshes.SolidMesh.surface_triangles`, their normals out of the solid and so into
    the cavity) and closed by the plane through the nodes that ``part`` shares with the part
    ``closed_by`` (a ventricle's endocardium and its base). ``period``: a cardiac cycle's length,
    for the stroke volume of the last one (:func:`afsi.output.cardiac_cycle`), or None."""

    def __init__(self, mesh, part: str, closed_by: str, period: float | None) -> None:
        self.triangles = mesh.surface_triangles(part)
        rim_of = {name: np.unique(mesh.mesh.facets[:, mesh.facets(name)]) for name in (part, closed_by)}
        self.rim = np.intersect1d(rim_of[part], rim_of[closed_by])
        if self.rim.size < 3:
            raise ValueError(f"the parts {part!r} and {closed_by!r} share {self.rim.size} vertices: no rim to close the cavity with")
        self.period = period

    def volume(self, positions: np.ndarray) -> float:
        """The cavity's volume at the nodes' ``positions`` ``(n, 3)``: the cone of every
        triangle from the rim's centre (the closing plane's cones have no volume where the rim is
        planar)."""
        return float(self._cones(positions)[0].sum())

    def centroid(self, positions: np.ndarray) -> np.ndarray:
        """The cavity's centroid ``(3,)`` at the nodes' ``positions``: the cones' centroids
        weighted by their volumes."""
        v, centres = self._cones(positions)
        return (v[:, None] * centres).sum(axis=0) / v.sum()

    def _cones(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The signed volumes ``(n,)`` and centroids ``(n, 3)`` of the triangles' cones from the
        rim's centre."""
        o = positions[self.rim].mean(axis=0)
        a, b, c = (positions[self.triangles[:, k]] - o for k in range(3))
        return -np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0, o + (a + b + c) / 4.0


class CavityCentre:
    """The moving point of a pressure probe given as a cavity probe's name: that cavity's
    centroid (:meth:`Cavity.centroid`) at the solid's positions now."""

    def __init__(self, cavity: Cavity, solid) -> None:
        self.cavity, self.solid = cavity, solid

    def point(self) -> np.ndarray:
        return self.cavity.centroid(self.solid.positions())[None, :]


PROBE_KINDS = ("point", "velocity", "pressure", "cavity")


def probes(ctx: Context, fluid, s) -> tuple[dict[str, Any], list[str]]:
    """``probes``: ``name = {point = [...]}`` (a solid material point, reference coordinates:
    its displacement; with several bodies ``body = "NAME"`` says whose), ``name = {velocity =
    [...]}`` or ``{pressure = [...]}`` (the fluid's at a point; ``{pressure = "NAME"}`` at the
    centroid of the cavity probe ``NAME``, moving with the solid), or ``name = {cavity = PART,
    closed_by = PART, period = T}`` (the volume a 3D solid's surface part encloses with the plane
    of its rim, :class:`Cavity`; ``period`` optional). Returns the probes built, ``name -> (kind,
    point, owner)`` (the owner has ``position_at``, or is the fluid; for a cavity ``point`` is the
    :class:`Cavity`), and the keys of those whose target the scene leaves out."""
    from afsi.bodies import Bodies

    out: dict[str, Any] = {}
    unbuilt: list[str] = []
    for name, p in ctx.scene.get("probes", {}).items():
        key = f"probes.{name}"
        spec = dict(p) if isinstance(p, dict) else p
        body = spec.pop("body", None) if isinstance(spec, dict) else None
        kinds = [k for k in PROBE_KINDS if isinstance(spec, dict) and k in spec]
        extra = set(spec) - set(PROBE_KINDS) - ({"closed_by", "period"} if kinds == ["cavity"] else set()) if isinstance(spec, dict) else set()
        if not isinstance(spec, dict) or len(kinds) != 1 or extra or (body is not None and kinds[0] not in ("point", "cavity")):
            raise SceneError(
                f"{key}: expected {{point = [...]}} (solid, with body = NAME for several), {{velocity = [...]}} or "
                f"{{pressure = [...]}} (fluid), or {{cavity = PART, closed_by = PART}} (a solid's cavity), got {p!r}"
            )
        kind = kinds[0]
        where = spec[kind]
        solid_kind = kind in ("point", "cavity")
        owner = s if solid_kind else fluid
        if owner is None:  # the scene leaves out what it probes
            unbuilt.append(key)
            continue
        if isinstance(owner, Bodies):
            names = [m.name for m in owner.members]
            if body is None and len(names) > 1:
                raise SceneError(f"{key}: name the body the point is on ({key}.body, one of {', '.join(names)})")
            if body is not None and body not in owner.by_name:
                raise SceneError(f"{key}.body: unknown body {body!r}; the bodies are {', '.join(names)}")
            owner = owner.by_name[body or names[0]].body
        elif body is not None and body != "solid":
            raise SceneError(f"{key}.body: unknown body {body!r}; the scene has one body (solid)")
        if kind == "cavity":
            out[name] = (kind, _cavity(owner, spec, key), owner)
            continue
        if kind == "pressure" and isinstance(where, str):  # at a cavity's centroid
            out[name] = (kind, _cavity_centre(ctx, s, where, key), owner)
            continue
        dim = owner.dim if solid_kind else owner.spaces.dim
        try:
            pt = np.asarray(where, dtype=float).reshape(1, -1)
        except (TypeError, ValueError):
            raise SceneError(f"{key}.{kind}: give {dim} coordinates, got {where!r}") from None
        if pt.shape != (1, dim) or not np.isfinite(pt).all():
            raise SceneError(f"{key}.{kind}: give {dim} coordinates, got {where!r}")
        try:
            (owner.position_at if kind == "point" else fluid.velocity_at if kind == "velocity" else fluid.pressure_at)(pt)
        except ValueError as e:
            raise SceneError(f"{key}: {e}") from None
        out[name] = (kind, pt, owner)
    return out, unbuilt


def _cavity_centre(ctx: Context, s, name: str, key: str) -> CavityCentre:
    """The :class:`CavityCentre` of the cavity probe ``name`` (``probes.NAME``)."""
    from afsi.bodies import Bodies

    spec = ctx.scene.get("probes", {}).get(name)
    if not isinstance(spec, dict) or "cavity" not in spec:
        raise SceneError(f"{key}.pressure: {name!r} is not a cavity probe; give a point [x, y, z] or the name of a {{cavity = ...}} probe")
    if s is None:
        raise SceneError(f"{key}.pressure: the cavity {name!r} needs the solid")
    spec = dict(spec)
    body = spec.pop("body", None)
    solid = s.by_name[body or s.members[0].name].body if isinstance(s, Bodies) else s
    return CavityCentre(_cavity(solid, spec, f"probes.{name}"), solid)


def _cavity(solid, spec: Mapping[str, Any], key: str) -> Cavity:
    """The :class:`Cavity` of a cavity probe's table, checked."""
    mesh = solid.mesh
    if mesh.dim != 3:
        raise SceneError(f"{key}: a cavity's volume is a 3D solid's")
    parts: list[str] = []
    for k in ("cavity", "closed_by"):
        part = spec.get(k)
        if part not in mesh.boundaries:
            raise SceneError(f"{key}.{k}: give a boundary part of the solid ({', '.join(sorted(mesh.boundaries))}), got {part!r}")
        parts.append(str(part))
    period = spec.get("period")
    if period is not None and (isinstance(period, bool) or not isinstance(period, (int, float)) or not period > 0):
        raise SceneError(f"{key}.period: a cycle's length (> 0), got {period!r}")
    try:
        return Cavity(mesh, parts[0], parts[1], None if period is None else float(period))
    except ValueError as e:
        raise SceneError(f"{key}: {e}") from None
