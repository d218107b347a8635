"""Scenes: what to simulate, as nested dicts (the structure of a TOML scene file).

A scene is a built-in name or a TOML file. :func:`resolve` returns the complete scene: the
built-in's defaults (or the file), with ``overrides`` applied by dotted key
(``{"fluid.viscosity": 0.01}``). Unknown keys are errors that name the key and suggest the nearest
valid one; values are checked for type and range.

Velocity boundary values are expressions in ``x``, ``y``, ``z`` and ``t`` (numpy functions
``sin``, ``cos``, ``exp``, ``sqrt``, ``pi``, ...), one per component, e.g. the valve inlet
``["5 * (sin(2 * pi * t) + 1.1) * y * (1.61 - y)", "0"]``.
"""

from __future__ import annotations

import copy
import difflib
import os
import tomllib
from typing import Any, Callable, Dict, Mapping, Optional

import numpy as np

__all__ = ["BUILTIN", "SceneError", "resolve", "velocity_expression"]


class SceneError(ValueError):
    """A scene that cannot be simulated; the message names the key."""


BUILTIN: Dict[str, Dict[str, Any]] = {
    "lid_driven_cavity": {
        "description": "unit square, lid velocity (1, 0) on y = 1, no slip elsewhere, density 1 (Re = 1 / viscosity)",
        "effects": ["fluid", "viscosity", "convection"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [32, 32],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.01,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {"x-": "noslip", "x+": "noslip", "y-": "noslip", "y+": {"velocity": ["1", "0"]}},
        },
        "time": {"dt": 0.01, "end": 20.0},
    },
    "ellipse_relaxation": {
        "description": "unit box of fluid, no slip; a neo-Hookean disc (radius 0.2) started stretched to the ellipse 0.25 x 0.16 relaxes back to the circle",
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [32, 32],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.1,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {"x-": "noslip", "x+": "noslip", "y-": "noslip", "y+": "noslip"},
        },
        "solid": {
            "mesh": {"kind": "disc", "center": [0.5, 0.5], "radius": 0.2, "refinements": 4, "element": "P2"},
            "material": {"name": "neo_hookean", "mu": 1.0, "lmbda": 1.0},
            "initial": {"center": [0.5, 0.5], "stretch": [1.25, 0.8]},
        },
        "coupling": {"kernel": "ib4", "integrator": "euler"},
        "time": {"dt": 0.001, "end": 1.0},
    },
    "land_beam": {
        "description": "Land et al. 2015 problem 1: Guccione beam [0,10]x[0,1]x[0,1] mm clamped at x = 0, 0.004 kPa follower pressure on z = 0 (quasi-static)",
        "effects": ["solid", "elasticity", "pressure"],
        "solid": {
            "mesh": {"kind": "land_beam", "cells": [20, 2, 2], "element": "P2"},
            "material": {"name": "guccione", "C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0, "kappa": 0.0},
            # Near incompressibility: kappa/2 (ln Jbar)^2 of the element-mean Jacobian (no locking).
            "volumetric": {"kappa": 1000.0, "penalty": "log"},
            "fibres": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]},
            "clamped": ["x-"],
            "pressure": {"z-": 0.004},
        },
        # Quasi-static: the loads ramp with t / end; dt is the load increment.
        "time": {"dt": 0.1, "end": 1.0},
    },
    "land_ventricle": {
        "description": "Land et al. 2015 problem 2: truncated-ellipsoid left ventricle, Guccione C = 10 kPa, base fixed, 10 kPa endocardial pressure (quasi-static)",
        "effects": ["solid", "elasticity", "pressure"],
        "solid": {
            "mesh": {"kind": "ventricle", "h": 1.5, "element": "P2"},
            "material": {"name": "guccione", "C": 10.0, "bf": 1.0, "bt": 1.0, "bfs": 1.0, "kappa": 0.0},
            "volumetric": {"kappa": 1000.0, "penalty": "log"},
            "fibres": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]},
            "clamped": ["base"],
            "pressure": {"endocardium": 10.0},
        },
        "time": {"dt": 0.1, "end": 1.0},
    },
}

_EXPR_NAMES = {name: getattr(np, name) for name in ("sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "sinh", "cosh", "arctan", "minimum", "maximum")}
_EXPR_NAMES["pi"] = np.pi


def velocity_expression(components, dim: int, key: str) -> Callable[[np.ndarray, float], np.ndarray]:
    """``g(x, t)`` from one expression string per component; errors name ``key``."""
    if not isinstance(components, (list, tuple)) or len(components) != dim or not all(isinstance(c, (str, int, float)) for c in components):
        raise SceneError(f"{key}: give {dim} velocity expressions (strings in x, y, z, t), got {components!r}")
    codes = []
    for c in components:
        try:
            codes.append(compile(str(c), key, "eval"))
        except SyntaxError as e:
            raise SceneError(f"{key}: cannot parse velocity expression {c!r}: {e.msg}") from None

    def g(x: np.ndarray, t: float) -> np.ndarray:
        env = dict(_EXPR_NAMES, x=x[0], y=x[1], z=x[2] if len(x) > 2 else 0.0 * x[0], t=float(t))
        out = []
        for c, code in zip(components, codes):
            try:
                v = eval(code, {"__builtins__": {}}, env)  # noqa: S307 - restricted namespace
            except Exception as e:  # noqa: BLE001 - reported with the key
                raise SceneError(f"{key}: cannot evaluate velocity expression {c!r}: {e}") from None
            out.append(np.broadcast_to(np.asarray(v, dtype=float), x[0].shape))
        return np.array(out)

    g(np.zeros((dim, 1)), 0.0)  # evaluate once so that unknown names fail at set-up
    return g


def _load(name_or_path: str) -> Dict[str, Any]:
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
        if isinstance(v, dict) and k not in ("boundary", "material", "pressure", "tethers", "fibres", "volumetric", "initial"):
            out.extend(_keys(v, path + "."))
    return out


def _set(scene: Dict[str, Any], key: str, value: Any, template: Dict[str, Any]) -> None:
    parts = key.split(".")
    node, tnode = scene, template
    for i, p in enumerate(parts):
        last = i == len(parts) - 1
        inside_boundary = i > 0 and parts[i - 1] in ("boundary", "material", "pressure", "tethers", "fibres", "volumetric", "initial")
        if not inside_boundary and (not isinstance(tnode, dict) or p not in tnode):
            valid = _keys(template)
            near = difflib.get_close_matches(key, valid, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise SceneError(f"unknown scene key {key!r}{hint}")
        if last:
            node[p] = value
        else:
            node = node.setdefault(p, {})
            tnode = tnode.get(p, {}) if isinstance(tnode, dict) else {}


def _number(scene: Dict[str, Any], key: str, minimum: float = 0.0, strict: bool = True) -> float:
    sect, name = key.split(".")
    v = scene.get(sect, {}).get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (v <= minimum if strict else v < minimum):
        rel = ">" if strict else ">="
        raise SceneError(f"{key} must be a finite number {rel} {minimum}, got {v!r}")
    return float(v)


def resolve(name_or_path: str, overrides: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """The complete, checked scene."""
    scene = _load(name_or_path)
    template = copy.deepcopy(scene)
    for key, value in (overrides or {}).items():
        _set(scene, key, value, template)
    effects = scene.get("effects", ["fluid", "viscosity", "convection"])
    if "fluid" in effects:
        _check_fluid(scene)
    if "solid" in effects:
        _check_solid(scene)
    _number(scene, "time.dt")
    if _number(scene, "time.end", strict=False) < scene["time"]["dt"]:
        raise SceneError(f"time.end ({scene['time']['end']}) must be at least time.dt ({scene['time']['dt']})")
    return scene


def _check_fluid(scene: Dict[str, Any]) -> None:
    fluid = scene.get("fluid")
    if not isinstance(fluid, dict):
        raise SceneError("scene needs a [fluid] table")
    lower, upper, cells = fluid.get("lower"), fluid.get("upper"), fluid.get("cells")
    dim = len(cells) if isinstance(cells, list) else 0
    if dim not in (2, 3) or not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in cells):
        raise SceneError(f"fluid.cells must be 2 or 3 positive integers, got {cells!r}")
    for k, v in (("fluid.lower", lower), ("fluid.upper", upper)):
        if not isinstance(v, list) or len(v) != dim or not all(isinstance(a, (int, float)) and np.isfinite(a) for a in v):
            raise SceneError(f"{k} must be {dim} finite numbers (as many as fluid.cells), got {v!r}")
    if any(hi <= lo for lo, hi in zip(lower, upper)):
        raise SceneError(f"fluid.upper must exceed fluid.lower on every axis, got {lower} and {upper}")
    _number(scene, "fluid.density")
    _number(scene, "fluid.viscosity", strict=False)


def _check_solid(scene: Dict[str, Any]) -> None:
    solid = scene.get("solid")
    if not isinstance(solid, dict):
        raise SceneError("scene needs a [solid] table")
    for key, kind in (("mesh", dict), ("material", dict)):
        if not isinstance(solid.get(key), kind):
            raise SceneError(f"solid.{key} must be a table, got {solid.get(key)!r}")
    if "name" not in solid["material"]:
        raise SceneError("solid.material.name is missing (the material's name)")
    for key in ("pressure", "tethers"):
        for part, v in solid.get(key, {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise SceneError(f"solid.{key}.{part} must be a finite number, got {v!r}")
    if not isinstance(solid.get("clamped", []), list):
        raise SceneError(f"solid.clamped must be a list of boundary parts, got {solid.get('clamped')!r}")
