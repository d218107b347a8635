"""Scenes: what to simulate, as nested dicts (the structure of a TOML scene file).

A scene is a built-in name or a TOML file; the built-in scenes are TOML files too, packaged in
``afsi/scenes`` (:data:`BUILTIN`, :func:`builtin_text`), read by the same loader. :func:`resolve`
returns the complete scene: the built-in's (or the file's) values, with ``overrides`` applied by
dotted key (``{"fluid.viscosity": 0.01}``). Unknown keys are errors that name the key and suggest
the nearest valid one; values are checked for kind and range. Every key's meaning, default and
unit are in :data:`KEY_DOCS`, from which :func:`key_reference` writes the scene-key reference.

Velocity boundary values are expressions in ``x``, ``y``, ``z`` and ``t`` (numpy functions
``sin``, ``cos``, ``exp``, ``sqrt``, ``pi``, ...), one per component, e.g. the valve inlet
``["5 * (sin(2 * pi * t) + 1.1) * y * (1.61 - y)", "0"]``.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from afsi.errors import SceneError

__all__ = [
    "BODY",
    "BUILTIN",
    "SceneError",
    "body_tables",
    "by_subdomain",
    "field_expression",
    "parse_overrides",
    "parse_value",
    "resolve",
    "scalar_expression",
    "key_reference",
    "builtin_text",
    "scene_toml",
    "toml_value",
    "velocity_expression",
]


SCENES_DIR = "scenes"
"""The built-in scenes: one TOML file each in the package's ``scenes`` folder, read by the same
loader as a user's file (``afsi scenes --show NAME`` prints the file)."""


def builtin_text(name: str) -> str:
    """The TOML file of the built-in scene ``name``."""
    from importlib import resources

    return (resources.files("afsi") / SCENES_DIR / f"{name}.toml").read_text(encoding="utf-8")


def _builtin_scenes() -> dict[str, dict[str, Any]]:
    from importlib import resources

    folder = resources.files("afsi") / SCENES_DIR
    names = sorted(e.name[: -len(".toml")] for e in folder.iterdir() if e.name.endswith(".toml"))
    return {name: tomllib.loads(builtin_text(name)) for name in names}


BUILTIN: dict[str, dict[str, Any]] = _builtin_scenes()
"""The built-in scenes by name (read from their files when afsi is imported)."""

FREE = "free"  # a table whose keys the scene chooses (boundary faces, material parameters, ...)

BODY: dict[str, Any] = {
    "mesh": FREE,
    "material": FREE,
    "fibres": FREE,
    "active": FREE,  # {tension = number or expression in t, x, y, z, fibre = a name in fibres}
    "tethers": FREE,
    "pressure": FREE,
    "volumetric": FREE,
    "initial": FREE,
    "clamped": None,
    "intorder": None,
    "held": FREE,  # {method = "constraint" | "penalty", tolerance, retract, markers or kappa, subdomains = [...]}
    "driven": FREE,  # the same and position = [expressions in x, y, z, t]
    "forces": FREE,  # {about = [...], coefficients = {density, speed, length}, published = {...}}
    "density": None,  # the body's density (its excess over the fluid's is its inertia; effect "inertia")
}
"""The keys of one body (the ``solid`` table, or each table of ``solids``)."""

SCHEMA: dict[str, Any] = {
    "description": None,
    "effects": None,
    "backend": None,
    "fluid": {
        k: None
        for k in ("lower", "upper", "cells", "order", "density", "viscosity", "scheme", "convection_scheme", "convection_form", "solver", "kernels")
    }
    | {"boundary": FREE, "body_force": None, "initial": None, "gravity": None},
    "solid": BODY,
    "solids": FREE,  # several bodies: name = a table of BODY's keys (checked by _check_bodies)
    "coupling": {"kernel": None, "integrator": None, "load": None, "inertia": None},
    "probes": FREE,
    "reference": FREE,
    "time": {"dt": None, "end": None, "stability_check": None},
    "output": {"frames": None, "every": None, "probe_every": None, "checkpoint_every": None, "pictures": None},
    # the names of the scene's units, for pictures and plots (values are plain numbers in them)
    "units": {"length": None, "time": None, "mass": None, "pressure": None},
    "accuracy": FREE,  # afsi accuracy: the error measure and its reference (afsi/accuracy.py)
}
"""Every key a scene may have (``None``: a value; ``FREE``: a table of the scene's own keys).
Overrides may set any of them, also ones the built-in scene leaves out."""


_EXPR_NAMES = {
    name: getattr(np, name)
    for name in ("sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "sinh", "cosh", "arctan", "minimum", "maximum", "mod", "where")
}
_EXPR_NAMES["pi"] = np.pi


def _compile(text: Any, key: str, what: str):
    """``text`` compiled as one expression; a SyntaxError is one line naming ``key``."""
    try:
        return compile(str(text), key, "eval")
    except SyntaxError as e:
        raise SceneError(f"{key}: cannot parse {what} {text!r}: {e.msg}") from None


def _evaluate(code, env: Mapping[str, Any], key: str, text: Any, what: str, cast: Callable[[Any], Any] = lambda v: v) -> Any:
    """``cast`` of the compiled expression's value with the names ``env`` beside
    :data:`_EXPR_NAMES`; any error is one line naming ``key``."""
    try:
        return cast(eval(code, {"__builtins__": {}}, dict(_EXPR_NAMES, **env)))  # noqa: S307 - restricted namespace
    except Exception as e:  # noqa: BLE001 - reported with the key
        raise SceneError(f"{key}: cannot evaluate {what} {text!r}: {e}") from None


def _coordinates(x: np.ndarray) -> dict[str, np.ndarray]:
    """The names ``x``, ``y``, ``z`` of points ``(dim, n)`` (``z`` zero in 2D)."""
    return {"x": x[0], "y": x[1], "z": x[2] if len(x) > 2 else 0.0 * x[0]}


def velocity_expression(components, dim: int, key: str) -> Callable[[np.ndarray, float], np.ndarray]:
    """``g(x, t)`` from one expression string per component; errors name ``key``."""
    if not isinstance(components, (list, tuple)) or len(components) != dim or not all(isinstance(c, (str, int, float)) for c in components):
        raise SceneError(f"{key}: give {dim} velocity expressions (strings in x, y, z, t), got {components!r}")
    codes = [_compile(c, key, "velocity expression") for c in components]

    def g(x: np.ndarray, t: float) -> np.ndarray:
        env = dict(_coordinates(x), t=float(t))
        return np.array(
            [
                np.broadcast_to(np.asarray(_evaluate(code, env, key, c, "velocity expression"), dtype=float), x[0].shape)
                for c, code in zip(components, codes)
            ]
        )

    g(np.zeros((dim, 1)), 0.0)  # evaluate once so that unknown names fail at set-up
    return g


def region_expression(text: Any, dim: int, key: str) -> Callable[[np.ndarray], np.ndarray]:
    """``inside(x)``: a condition in ``x``, ``y`` (``z``) (e.g. ``"x > 0.25"``,
    ``"(x - 0.2)**2 + (y - 0.2)**2 < 0.05**2"``, combined with ``&`` and ``|``) at points ``x``
    ``(dim, n)`` as a boolean array ``(n,)``."""
    if not isinstance(text, str):
        raise SceneError(f"{key}: give a condition in x, y{', z' if dim == 3 else ''} as a string, got {text!r}")
    code = _compile(text, key, "condition")

    def inside(x: np.ndarray) -> np.ndarray:
        v = _evaluate(code, _coordinates(x), key, text, "condition", np.asarray)
        if v.dtype != bool:
            raise SceneError(f"{key}: {text!r} is not a condition (true or false at each point; compare with <, >, ==)")
        return np.broadcast_to(v, x[0].shape)

    inside(np.zeros((dim, 1)))  # so that unknown names fail at set-up
    return inside


def scalar_expression(text: str, key: str) -> Callable[[float], float]:
    """``p(t)`` from an expression in ``t`` (e.g. a ramp ``"1e5 * minimum(t / 0.05, 1)"``)."""
    code = _compile(text, key, "expression")

    def p(t: float) -> float:
        return _evaluate(code, {"t": float(t)}, key, text, "expression", float)

    p(0.0)
    return p


def field_expression(text: str, key: str) -> Callable[[float, np.ndarray], np.ndarray]:
    """``g(t, X)``: an expression in ``t`` and ``x``, ``y`` (``z``) (e.g. a twitch
    ``"6e5 * sin(pi * mod(t, 0.8) / 0.3)**2 * (mod(t, 0.8) < 0.3)"``) at points ``X`` ``(dim, n)``
    as an array ``(n,)``."""
    code = _compile(text, key, "expression")

    def g(t: float, X: np.ndarray) -> np.ndarray:
        value = _evaluate(code, dict(_coordinates(X), t=float(t)), key, text, "expression", lambda v: np.asarray(v, dtype=float))
        return np.broadcast_to(value, X[0].shape)

    g(0.0, np.zeros((3, 1)))  # so that unknown names fail at set-up
    return g


def _load(name_or_path: str) -> dict[str, Any]:
    if name_or_path in BUILTIN:
        return copy.deepcopy(BUILTIN[name_or_path])
    if name_or_path.endswith(".toml") or os.path.exists(name_or_path):
        try:
            with open(name_or_path, "rb") as fh:
                return tomllib.load(fh)
        except OSError as e:
            raise SceneError(f"cannot read scene file {name_or_path}: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"scene file {name_or_path}: {e}") from None
    near = difflib.get_close_matches(name_or_path, BUILTIN, n=1)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    raise SceneError(f"unknown scene {name_or_path!r}{hint} Built-in scenes: {', '.join(sorted(BUILTIN))}")


def _keys(d: Mapping[str, Any], prefix: str = "") -> list:
    out = []
    for k, v in d.items():
        path = f"{prefix}{k}"
        out.append(path)
        if isinstance(v, dict):
            out.extend(_keys(v, path + "."))
    return out


def _set(scene: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    bodies = scene.get("solids")
    if parts[0] == "solids" and len(parts) > 2 and isinstance(bodies, dict) and parts[1] not in bodies:
        # a key inside a body the scene does not have: a misspelt name (a new body is set whole)
        near = difflib.get_close_matches(parts[1], list(bodies), n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise SceneError(
            f"{key}: unknown body {parts[1]!r}{hint}; the scene's bodies: {', '.join(bodies)} "
            f"(to add a body, set its whole table: --set 'solids.{parts[1]}={{...}}')"
        )
    node: dict[str, Any] = scene
    schema: Any = SCHEMA
    for i, p in enumerate(parts):
        if schema is not FREE and (not isinstance(schema, dict) or p not in schema):
            near = difflib.get_close_matches(key, _keys(SCHEMA) + _keys(scene), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise SceneError(f"unknown scene key {key!r}{hint}")
        if i == len(parts) - 1:
            node[p] = value
        else:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise SceneError(f"scene key {'.'.join(parts[: i + 1])!r} is a value, not a table; cannot set {key!r}")
            node = nxt
            schema = schema[p] if isinstance(schema, dict) else FREE


def _check_keys(scene: Mapping[str, Any], schema: Any = SCHEMA, prefix: str = "") -> None:
    """Unknown keys (a TOML file's typo) are errors naming the key and the nearest valid one."""
    for k, v in scene.items():
        path = f"{prefix}{k}"
        if not isinstance(schema, dict) or k not in schema:
            near = difflib.get_close_matches(path, _keys(SCHEMA), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise SceneError(f"unknown scene key {path!r}{hint}")
        if isinstance(schema[k], dict):
            if not isinstance(v, dict):
                raise SceneError(f"scene key {path!r} must be a table, got {v!r}")
            _check_keys(v, schema[k], path + ".")
        elif schema[k] is FREE and not isinstance(v, dict):
            raise SceneError(f"scene key {path!r} must be a table, got {v!r}")


def _number(scene: dict[str, Any], key: str, minimum: float = 0.0, strict: bool = True) -> float:
    sect, name = key.split(".")
    v = scene.get(sect, {}).get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (v <= minimum if strict else v < minimum):
        rel = ">" if strict else ">="
        raise SceneError(f"{key} must be a finite number {rel} {minimum:g}{_UNITS.get(key, '')}, got {_given(v)}")
    return float(v)


# A number followed by a unit name ("1e-4 s", "10 kPa"): scene values are plain numbers.
_WITH_UNIT = re.compile(
    r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z\u00b5\u00b0%][\w/^*.\u00b5\u00b0%-]*(?:\s+[A-Za-z\u00b5\u00b0%][\w/^*.\u00b5\u00b0%-]*)?)\s*$"
)


def _unit(v: Any) -> re.Match | None:
    """The match of a number followed by a unit name (not of a number alone, like "1e5")."""
    if not isinstance(v, str):
        return None
    try:
        float(v)
        return None
    except ValueError:
        return _WITH_UNIT.match(v)


_UNITS = {"time.dt": " (a time step)", "time.end": " (a time)", "fluid.density": " (a mass density)", "fluid.viscosity": " (a dynamic viscosity)"}


def _given(v: Any) -> str:
    """``v`` as a message shows it, with what was wrong with it where that is not plain."""
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean, not a number)"
    if isinstance(v, str):
        m = _unit(v)
        if m:
            return (
                f"{v!r} (a number with a unit: values are plain numbers in the scene's unit system, "
                f"write {m.group(1)} without {m.group(2).strip()!r})"
            )
    return repr(v)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_list(test: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and all(test(a) for a in v)


# The expected kind of every scene value (SCHEMA's None keys): a test and what it expects. The
# ranges and lengths that depend on other keys (fluid.cells against fluid.lower, time.end against
# time.dt, ...) are checked by _check_fluid, _check_solid and _check.
VALUE_KINDS: dict[str, tuple] = {
    "description": (lambda v: isinstance(v, str), "a string"),
    "effects": (_is_list(lambda a: isinstance(a, str)), "a list of names"),
    "backend": (lambda v: isinstance(v, str), 'the name of a back end (a string: "skfem" or "dolfinx")'),
    "fluid.lower": (_is_list(_is_number), "2 or 3 finite numbers (a list, one per axis)"),
    "fluid.upper": (_is_list(_is_number), "2 or 3 finite numbers (a list, one per axis)"),
    "fluid.cells": (_is_list(lambda a: _is_int(a) and a > 0), "2 or 3 positive integers (a list, one per axis)"),
    "fluid.order": (lambda v: _is_int(v) and v in (1, 2), "the velocity order 1 or 2 (Q1 or Q2)"),
    "fluid.density": (lambda v: _is_number(v) and v > 0, "a finite number > 0 (a mass density)"),
    "fluid.viscosity": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0 (a dynamic viscosity)"),
    "fluid.scheme": (lambda v: isinstance(v, str), 'the name of a projection scheme (a string: "chorin" or "ipcs")'),
    "fluid.convection_scheme": (lambda v: isinstance(v, str), 'the name of a convection scheme (a string: "euler" or "ab3")'),
    "fluid.convection_form": (lambda v: isinstance(v, str), 'the form of the convection term (a string: "convective" or "skew")'),
    "fluid.solver": (lambda v: isinstance(v, str), 'the name of a linear solver (a string, e.g. "auto")'),
    "fluid.kernels": (lambda v: v in ("lattice", "assembled"), '"lattice" or "assembled" (the dolfinx back end\'s fluid kernels)'),
    "fluid.gravity": (_is_list(_is_number), "2 or 3 finite numbers (the acceleration of gravity, one per axis)"),
    "fluid.body_force": (
        _is_list(lambda a: isinstance(a, str) or _is_number(a)),
        "a list of one expression in x, y, z, t (or finite number) per component",
    ),
    "fluid.initial": (
        _is_list(lambda a: isinstance(a, str) or _is_number(a)),
        "a list of one expression in x, y, z (or finite number) per velocity component",
    ),
    "solid.clamped": (_is_list(lambda a: isinstance(a, str)), "a list of boundary part names"),
    "solid.intorder": (lambda v: _is_int(v) and v > 0, "a positive integer (a quadrature order)"),
    "solid.density": (lambda v: _is_number(v) and v > 0, "a finite number > 0 (a mass density)"),
    "coupling.kernel": (lambda v: isinstance(v, str), 'the name of a delta kernel (a string, e.g. "ib4")'),
    "coupling.integrator": (lambda v: isinstance(v, str), 'the name of an integrator (a string: "euler", "midpoint" or "semi_implicit")'),
    "coupling.load": (lambda v: v in ("adjoint", "mass", "mass_adjoint"), 'the kind of load vector (a string: "adjoint", "mass" or "mass_adjoint")'),
    "coupling.inertia": (lambda v: v in ("implicit", "penalty"), 'how a body\'s excess mass is carried (a string: "implicit" or "penalty")'),
    "time.dt": (lambda v: v == "auto" or (_is_number(v) and v > 0), 'a finite number > 0 (a time step), or "auto"'),
    "time.end": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0 (a time)"),
    "time.stability_check": (lambda v: isinstance(v, str), 'the name of a time-step check (a string, e.g. "refuse" or "warn")'),
    "output.frames": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.probe_every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.checkpoint_every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.pictures": (
        lambda v: v is True or v is False or isinstance(v, dict),
        "true, false or a table of afsi plot's options (field, times, ...)",
    ),
    **{
        f"units.{k}": (lambda v: isinstance(v, str) and v.strip() != "", "the name of a unit (a string)")
        for k in ("length", "time", "mass", "pressure")
    },
}


# What every scene key means, its default and its unit (SCHEMA's keys, the body's under "solid";
# each of "solids"' bodies has the same keys): the scene-key reference (key_reference,
# docs/scene-keys.md, `afsi scenes --keys`) is generated from these, VALUE_KINDS' kinds and
# ranges and SCHEMA, and a test keeps every key documented. Units are the scene's own
# (`units`): numbers are plain numbers in them.
NONE = "(none)"
KEY_DOCS: dict[str, tuple[str, str, str]] = {
    "description": ("one line: what the scene is (afsi scenes lists it)", NONE, ""),
    "effects": (
        "what the scene simulates: fluid, viscosity, convection, body_force, solid, elasticity, fibres, active, tethers, pressure, "
        "held, driven, inertia, gravity; what is not listed is neither built nor computed",
        '["fluid", "viscosity", "convection"]',
        "",
    ),
    "backend": ('the finite-element back end: "skfem" (one process) or "dolfinx" (MPI)', '"skfem"', ""),
    "fluid.lower": ("the box's lower corner", NONE, "length"),
    "fluid.upper": ("the box's upper corner", NONE, "length"),
    "fluid.cells": ("the box's cells per axis (the velocity lattice has order x cells + 1 nodes per axis)", NONE, ""),
    "fluid.order": ("the velocity's element order: 2 (Q2/Q1, the paper's) or 1 (tests of the machinery only)", "2", ""),
    "fluid.density": ("the fluid's density", NONE, "mass / length^d"),
    "fluid.gravity": (
        "the acceleration of gravity (with the effect gravity): it acts on the bodies' excess mass over the fluid's (the fluid's own "
        "weight is balanced by a hydrostatic pressure, which the reported pressure leaves out)",
        NONE,
        "length / time^2",
    ),
    "fluid.viscosity": ("the fluid's dynamic viscosity (0: inviscid)", NONE, "mass / (length time)"),
    "fluid.scheme": ('the projection: "chorin" (the AFSI paper\'s) or "ipcs"', '"chorin"', ""),
    "fluid.convection_scheme": ('the explicit convection: "euler" or "ab3" (Adams-Bashforth 3: a CFL limit without the viscosity)', '"euler"', ""),
    "fluid.convection_form": ('"convective" ((u . grad) u, v) or "skew" (neither makes nor takes energy)', '"convective"', ""),
    "fluid.solver": ('the linear solver: "auto" (fast diagonalization), the back end\'s others (docs/numerics.md)', '"auto"', ""),
    "fluid.kernels": ('the dolfinx back end\'s fluid: "lattice" (split in slabs over the ranks) or "assembled" (UFL, PETSc)', '"lattice"', ""),
    "fluid.boundary": (
        'each face\'s condition (x-, x+, y-, y+, z-, z+): "noslip", "traction" (traction free, pressure 0) or '
        "{velocity = [one expression in x, y, z, t per component]}",
        "every face needs one",
        "length / time",
    ),
    "fluid.body_force": (
        "a body force per component, an expression in x, y, z, t or a number (with the effect body_force)",
        NONE,
        "force / length^d",
    ),
    "fluid.initial": ("the initial velocity per component, an expression in x, y, z or a number", "at rest", "length / time"),
    "solid.mesh": (
        "the body's mesh: {kind = rectangle | box | disc | valve_leaflets | land_beam | ventricle | file, and the builder's "
        'arguments}; subdomains = {NAME = "condition in x, y, z"} names element sets',
        NONE,
        "length",
    ),
    "solid.material": (
        "the strain energy: {name = neo_hookean | neo_hookean_penalty | saint_venant_kirchhoff | guccione | holzapfel_ogden | "
        "valve_fibre, and its parameters (each within its range)}, or one such table per subdomain; none: a rigid body",
        NONE,
        "pressure (the moduli)",
    ),
    "solid.fibres": (
        "fibre fields by name: a vector, {SUBDOMAIN = vector}, (2D) {angle = degrees, mirrored = [subdomains]}, or on the ventricle "
        '{rule = "helix", endo = 90, epi = -90, part = "fibre" | "sheet" | "normal"}',
        NONE,
        "",
    ),
    "solid.active": ("an active stress along a fibre: {tension = a number or an expression in t, x, y, z, fibre = NAME}", NONE, "pressure"),
    "solid.tethers": ("springs to the reference position: {BOUNDARY_PART = stiffness per area}", NONE, "pressure / length"),
    "solid.pressure": ("follower pressures: {BOUNDARY_PART = a number or an expression in t}", NONE, "pressure"),
    "solid.volumetric": (
        'near incompressibility by the mean dilatation: {kappa = bulk modulus > 0, penalty = "log" | "quadratic" | "simo_taylor"}',
        NONE,
        "pressure",
    ),
    "solid.initial": ("an affine start: {center = [...], stretch = [one factor > 0 per axis]}", "the reference shape", "length"),
    "solid.clamped": ("boundary parts held fixed (quasi-static scenes)", "[]", ""),
    "solid.intorder": ("the quadrature order of the solid's integrals", "2 x the element order", ""),
    "solid.density": (
        "the body's density (with the effect inertia): its excess over the fluid's is the inertia and weight its nodes spread (coupling.inertia)",
        "the fluid's (neutrally buoyant: nothing built)",
        "mass / length^d",
    ),
    "solid.held": (
        'held in place: {method = "constraint" (exact: the force on its markers solved each step; tolerance = lattice spacings a step '
        "may leave a node off, 1e-3; retract = lattice spacings a rigid body's surface moves inward, 0; markers = "
        '"surface" (the default: the surface nodes) or "volume" (all of the held part\'s nodes: the fluid inside is held too)) '
        'or "penalty" (a spring: kappa = stiffness per area; the default where kappa is given), subdomains = [...]}',
        NONE,
        "",
    ),
    "solid.driven": (
        "driven along a path, held as solid.held is: {method, tolerance, retract, markers or kappa, "
        "position = [expressions in x, y, z, t], subdomains}",
        NONE,
        "length",
    ),
    "solid.forces": (
        "the force on the body, reported: {about = [point], coefficients = {density, speed, length}, published = {...}, "
        "parts = [subdomains], with = [other bodies counted in]}",
        NONE,
        "force",
    ),
    "solids": ("several bodies: NAME = a table of the solid's keys, one per body", NONE, ""),
    "coupling.kernel": ("the delta kernel: linear, ib3, ib4 (Peskin's), ib6, bspline3, bspline4", '"ib4"', ""),
    "coupling.integrator": ('the coupled time step: "euler" (the AFSI code\'s), "midpoint" (IBAMR\'s), "semi_implicit"', '"euler"', ""),
    "coupling.load": ('the fluid\'s load vector: "mass" (the AFSI code\'s), "adjoint" or "mass_adjoint" (docs/coupling.md)', '"mass"', ""),
    "coupling.inertia": (
        'the bodies\' excess mass (with the effect inertia): "implicit", solved with the fluid\'s response each step, or "penalty", '
        "on sprung copies of the nodes stepped explicitly (forward Euler, bodies denser than the fluid; docs/coupling.md)",
        '"implicit"',
        "",
    ),
    "probes": (
        "recorded every output.probe_every steps: NAME = {point = [...]} (a solid point, body = NAME with several), {velocity = [...]}, "
        '{pressure = [...] or "CAVITY"}, {cavity = PART, closed_by = PART, period = T}',
        NONE,
        "length",
    ),
    "reference": ("published curves drawn over the probes: {PROBE_COLUMN = [names of packaged data sets]}", NONE, ""),
    "time.dt": ('the time step, or "auto" (from the estimated stability limits); quasi-static: the load increment', NONE, "time"),
    "time.end": ("the time to run to (quasi-static: the load factor 1 at end)", NONE, "time"),
    "time.stability_check": ('a time step past the estimated limits: "refuse" (an error) or "warn"', '"refuse"', ""),
    "output.frames": ("how many time-series frames (0: none)", "20", ""),
    "output.every": ("a frame every so many steps (in place of frames)", "from frames", ""),
    "output.probe_every": ("probes every so many steps", "1", ""),
    "output.checkpoint_every": ("a checkpoint every so many steps", "a tenth of the run", ""),
    "output.pictures": ("pictures drawn at the end: true, false or a table of afsi plot's options (field, times, slice, ...)", NONE, ""),
    "units.length": ("the name of the length unit, for pictures and plots", NONE, ""),
    "units.time": ("the name of the time unit", NONE, ""),
    "units.mass": ("the name of the mass unit", NONE, ""),
    "units.pressure": ("the name of the pressure unit", NONE, ""),
    "accuracy": ("afsi accuracy: the error measure and its reference (exact, published, finest)", NONE, ""),
}


def _schema_keys(schema: Any = SCHEMA, prefix: str = "") -> list[str]:
    """Every key of SCHEMA (the values' and the tables' of the scene's own keys), in order."""
    out = []
    for k, v in schema.items():
        if isinstance(v, dict):
            out += _schema_keys(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}")
    return out


def key_reference() -> str:
    """The reference of every scene key (Markdown): meaning, kind and range, default, unit,
    generated from :data:`SCHEMA`, :data:`VALUE_KINDS` and :data:`KEY_DOCS` (a key without a
    meaning is a KeyError)."""
    lines = [
        "# Scene keys",
        "",
        "Every key a scene file may have, generated from the scene schema (`afsi scenes --keys`; the loader",
        "checks each value's kind and range). Numbers are in the scene's units (`units`); `d` is the box's",
        "dimension. Each body of `solids` has the keys of `solid`.",
        "",
    ]
    sections: dict[str, list[str]] = {"": []}  # the top-level values first, then each table
    for key in _schema_keys():
        sections.setdefault(key.split(".")[0] if "." in key else "", []).append(key)
    for top, keys in sections.items():
        lines += ["", f"## {'[' + top + ']' if top else 'top level'}", "", "| key | meaning | kind | default | unit |", "|---|---|---|---|---|"]
        for key in keys:
            meaning, default, unit = KEY_DOCS[key]
            kind = VALUE_KINDS[key][1] if key in VALUE_KINDS else "a table"
            lines.append(f"| `{key}` | {meaning} | {kind} | {default} | {unit} |")
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


def _check_values(scene: Mapping[str, Any]) -> None:
    """Every value the scene gives has its key's kind (:data:`VALUE_KINDS`); numbers anywhere in
    the solid's tables (material parameters, tethers, pressures, ...) are finite."""
    for key, (test, expected) in VALUE_KINDS.items():
        node: Any = scene
        for p in key.split("."):
            node = node.get(p) if isinstance(node, dict) else None
        if node is not None and not test(node):
            raise SceneError(f"{key} must be {expected}, got {_given(node)}")
    for key, solid in body_tables(scene):
        for table in ("mesh", "tethers", "pressure", "volumetric", "initial", "fibres"):
            sub = solid.get(table) if isinstance(solid, dict) else None
            if isinstance(sub, dict):
                _check_finite(sub, f"{key}.{table}", numbers_only=table == "tethers")
        material = solid.get("material") if isinstance(solid, dict) else None
        tables = [(f"{key}.material", material)]
        if isinstance(material, dict) and by_subdomain(material):  # one material per subdomain: {subdomain = {name = ..., ...}, ...}
            tables = [(f"{key}.material.{part}", m) for part, m in material.items()]
        for mkey, mat in tables:
            for k, v in mat.items() if isinstance(mat, dict) else ():
                # every parameter is a number (the options are names: strings)
                if k != "name" and (isinstance(v, bool) or (isinstance(v, float) and not np.isfinite(v)) or _unit(v) or isinstance(v, (list, dict))):
                    raise SceneError(f"{mkey}: parameter {k!r} ({mkey}.{k}) must be a finite number, got {_given(v)}")
        for k in ("clamped", "intorder"):
            test, expected = VALUE_KINDS[f"solid.{k}"]
            if key != "solid" and isinstance(solid, dict) and solid.get(k) is not None and not test(solid[k]):
                raise SceneError(f"{key}.{k} must be {expected}, got {_given(solid[k])}")
    for name, p in (scene.get("probes") or {}).items():
        if not isinstance(p, dict):
            raise SceneError(f"probes.{name} must be a table {{point = [...]}} or {{velocity = [...]}}, got {_given(p)}")
        _check_finite(p, f"probes.{name}")


def _check_finite(node: Any, key: str, numbers_only: bool = False) -> None:
    """No boolean where a number is wanted, no nan or inf, no number with a unit, under ``key``."""
    pressure = ".pressure" in key and key.startswith("solid")
    what = "a finite number or an expression in t" if pressure else "a finite number"
    if isinstance(node, dict):
        for k, v in node.items():
            _check_finite(v, f"{key}.{k}", numbers_only)
    elif isinstance(node, list):
        for v in node:
            if isinstance(v, (dict, list)):
                _check_finite(v, key, numbers_only)
            elif (isinstance(v, float) and not np.isfinite(v)) or _unit(v):
                raise SceneError(f"{key} must hold finite numbers, got {_given(node)} ({_given(v)} in it)")
    elif isinstance(node, float) and not np.isfinite(node):
        raise SceneError(f"{key} must be {what}, got {node!r}")
    elif isinstance(node, bool) and numbers_only:
        raise SceneError(f"{key} must be {what}, got {_given(node)}")
    elif (numbers_only or pressure) and _unit(node):
        raise SceneError(f"{key} must be {what}, got {_given(node)}")


def resolve(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The complete, checked scene. Errors in a TOML file name the key and its line."""
    scene = _load(name_or_path)
    try:
        _check_keys(scene)
        for key, value in (overrides or {}).items():
            _set(scene, key, value)
        if overrides:
            _check_keys(scene)  # an override may set a whole table
        _check(scene)
    except SceneError as e:
        raise SceneError(_with_line(str(e), name_or_path)) from None
    return scene


def _check(scene: dict[str, Any]) -> None:
    _check_values(scene)
    effects = scene.get("effects", ["fluid", "viscosity", "convection"])
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise SceneError(f"effects must be a list of names, got {effects!r}")
    if "fluid" in effects:
        _check_fluid(scene)
    if "solid" in effects:
        _check_bodies(scene)
    if scene.get("time", {}).get("dt") == "auto":  # the step is chosen once the scene is built
        _number(scene, "time.end", strict=False)
    elif _number(scene, "time.dt") and _number(scene, "time.end", strict=False) < scene["time"]["dt"]:
        raise SceneError(f"time.end ({scene['time']['end']}) must be at least time.dt ({scene['time']['dt']})")
    for key in ("frames", "every", "probe_every", "checkpoint_every"):
        v = scene.get("output", {}).get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise SceneError(f"output.{key} must be a whole number >= 0, got {v!r}")


def _with_line(message: str, name_or_path: str) -> str:
    """``message`` with the scene file's line of the key it names (for scene files)."""
    if name_or_path in BUILTIN or not os.path.exists(name_or_path) or "line " in message:
        return message
    m = re.search(r"'?\b((?:" + "|".join(SCHEMA) + r")(?:\.[\w+-]+)*)", message)
    if not m:
        return f"{name_or_path}: {message}"
    parts = m.group(1).split(".")
    try:
        with open(name_or_path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return message
    # The key's line: the longest prefix of the key that a line defines ("name =" under its
    # table header, a dotted key, or the header "[a.b]" itself).
    table, best, best_len = [], None, 0
    for no, text in enumerate(lines, start=1):
        t = text.strip()
        h = re.match(r"^\[\s*([^\]]+?)\s*\]$", t)
        if h:
            table = [x.strip().strip('"') for x in h.group(1).split(".")]
            defined = table
        else:
            kv = re.match(r'^("?[\w+-]+"?(?:\s*\.\s*"?[\w+-]+"?)*)\s*=', t)
            if not kv:
                continue
            defined = table + [x.strip().strip('"') for x in kv.group(1).split(".")]
        n = len(defined)
        if defined == parts[:n] and n > best_len:
            best, best_len = no, n
    return f"{name_or_path}, line {best}: {message}" if best else f"{name_or_path}: {message}"


def _check_fluid(scene: dict[str, Any]) -> None:
    fluid = scene.get("fluid")
    if not isinstance(fluid, dict):
        raise SceneError("scene needs a [fluid] table")
    lower, upper, cells = fluid.get("lower"), fluid.get("upper"), fluid.get("cells")
    dim = len(cells) if isinstance(cells, list) else 0
    if not isinstance(cells, list) or dim not in (2, 3) or not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in cells):
        raise SceneError(f"fluid.cells must be 2 or 3 positive integers, got {cells!r}")
    for k, v in (("fluid.lower", lower), ("fluid.upper", upper)):
        if not isinstance(v, list) or len(v) != dim or not all(isinstance(a, (int, float)) and np.isfinite(a) for a in v):
            raise SceneError(f"{k} must be {dim} finite numbers (as many as fluid.cells), got {v!r}")
    assert isinstance(lower, list) and isinstance(upper, list)  # (checked just above)
    if any(hi <= lo for lo, hi in zip(lower, upper)):
        raise SceneError(f"fluid.upper must exceed fluid.lower on every axis, got {lower} and {upper}")
    _number(scene, "fluid.density")
    _number(scene, "fluid.viscosity", strict=False)


def by_subdomain(material: Any) -> bool:
    """Whether a body's ``material`` table gives one material per subdomain
    (``{SUBDOMAIN = {name = ..., ...}, ...}``) rather than one (``{name = ..., ...}``)."""
    return isinstance(material, dict) and bool(material) and "name" not in material and all(isinstance(v, dict) for v in material.values())


def body_tables(scene: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """The scene's bodies as ``(key, table)``: ``("solid", scene.solid)``, or one
    ``("solids.NAME", table)`` per body of ``solids``."""
    if isinstance(scene.get("solids"), dict):
        return [(f"solids.{name}", t) for name, t in scene["solids"].items()]
    return [("solid", scene["solid"])] if "solid" in scene else []


def _check_bodies(scene: dict[str, Any]) -> None:
    if "solid" in scene and "solids" in scene:
        raise SceneError("give one body as [solid] or several as [solids.NAME], not both")
    if "solids" in scene:
        if not scene["solids"]:
            raise SceneError("solids is empty: give each body as [solids.NAME]")
        for key, t in body_tables(scene):
            if not isinstance(t, dict):
                raise SceneError(f"{key} must be a table (a body: mesh, material, ...), got {t!r}")
            for k in t:
                if k not in BODY:
                    near = difflib.get_close_matches(k, BODY, n=1)
                    hint = f"; did you mean {key}.{near[0]!r}?" if near else ""
                    raise SceneError(f"unknown scene key {key}.{k!r}{hint}")
                if BODY[k] is FREE and not isinstance(t[k], dict):
                    raise SceneError(f"scene key {key}.{k!r} must be a table, got {t[k]!r}")
    if not body_tables(scene):
        raise SceneError("scene needs a [solid] table (or several bodies as [solids.NAME])")
    for key, solid in body_tables(scene):
        _check_solid(solid, key)


def _check_solid(solid: Any, key: str = "solid") -> None:
    if not isinstance(solid, dict):
        raise SceneError(f"scene needs a [{key}] table")
    if not isinstance(solid.get("mesh"), dict):
        raise SceneError(f"{key}.mesh must be a table, got {solid.get('mesh')!r}")
    if "material" in solid or not ("held" in solid or "driven" in solid):
        if not isinstance(solid.get("material"), dict):
            raise SceneError(f"{key}.material must be a table, got {solid.get('material')!r} (a body without a material must be held or driven)")
        if by_subdomain(solid["material"]):
            for part, m in solid["material"].items():
                if "name" not in m:
                    raise SceneError(f"{key}.material.{part}.name is missing (the name of subdomain {part}'s material)")
        elif "name" not in solid["material"]:
            raise SceneError(f"{key}.material.name is missing (the material's name; or one table per subdomain, {{SUBDOMAIN = {{name = ...}}}})")
    for part_key in ("pressure", "tethers"):
        for part, v in solid.get(part_key, {}).items():
            if part_key == "pressure" and isinstance(v, str):
                scalar_expression(v, f"{key}.pressure.{part}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                what = "a finite number or an expression in t" if part_key == "pressure" else "a finite number"
                raise SceneError(f"{key}.{part_key}.{part} must be {what}, got {v!r}")
    if not isinstance(solid.get("clamped", []), list):
        raise SceneError(f"{key}.clamped must be a list of boundary parts, got {solid.get('clamped')!r}")


# -- scene text: --set values and scenes as TOML ------------------------------------------------


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (numbers, booleans, arrays, quoted strings), else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` (the ``--set`` arguments) as overrides for :func:`resolve`."""
    out = {}
    for p in pairs:
        key, sep, text = p.partition("=")
        if not sep or not key:
            raise SceneError(f"--set needs key=value, got {p!r}")
        out[key.strip()] = parse_value(text.strip())
    return out


def toml_value(v: Any) -> str:
    """A scene value as TOML text."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return ("-" if v < 0 else "") + ("nan" if math.isnan(v) else "inf")
        if isinstance(v, float) and v != 0 and not 1e-4 <= abs(v) < 1e5:
            mantissa, exponent = f"{v:.16e}".split("e")
            text = f"{float(mantissa)!r}e{int(exponent)}"  # 1.0e8, 2.5e-5: as a scene file writes them
            if float(text) == v:
                return text
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(a) for a in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(a)}" for k, a in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} to TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and "-" not in k[-1:] else json.dumps(k)


def scene_toml(scene: dict[str, Any], name: str | None = None) -> str:
    """A scene as a TOML file (the input format of ``afsi run FILE``): values first, tables as
    ``[a.b]`` sections, tables of values only one level down as inline tables."""
    lines = [f"# afsi scene{f' {name!r}' if name else ''}: {scene.get('description', '')}", "# run: afsi run FILE.toml --out DIR", ""]

    def table(d: dict[str, Any], path: list[str]) -> None:
        inline = {
            k: v for k, v in d.items() if not isinstance(v, dict) or (path and not any(isinstance(a, dict) for a in v.values()) and len(path) >= 2)
        }
        if path and inline:
            lines.append(f"[{'.'.join(_toml_key(p) for p in path)}]")
        for k, v in inline.items():
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
        if inline:
            lines.append("")
        for k, v in d.items():
            if k not in inline:
                table(v, path + [k])

    table(scene, [])
    return "\n".join(lines)
