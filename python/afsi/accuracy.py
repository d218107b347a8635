"""Accuracy studies: a scene run over a grid of settings, its error against the scene's reference
and its cost, as a table (CSV, JSON) and a work-precision plot (PNG).

A scene declares how it is judged in its ``accuracy`` table::

    [accuracy]
    measure = "velocity_exact"      # a name in MEASURES (the error measures below)
    reference = "exact"             # "exact", "published" or "finest"
    exact = ["expr in x, y, t", ...]  # the measure's own keys

- ``exact``: the error is a function of the final state alone (an exact solution, a known answer).
- ``published``: the error is against published numbers (the Land et al. apices, the Kamensky
  et al. valve-tip curve).
- ``finest``: the finest run of the sweep (its last grid point: list each key's values coarse to
  fine) is the reference; each run's error is the largest difference of the measure's values
  from that run's, over the largest absolute value of that run; the finest run is reported with no error.

``run_sweep(scene, sweeps, out)`` runs the grid; ``afsi accuracy`` (:mod:`afsi.cli`) is its
command; ``STUDIES`` are the built-in studies (``afsi accuracy --study NAME``) and
``write_markdown`` writes docs/accuracy.md from their JSON (``make accuracy``).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import platform
import sys
import textwrap
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from afsi import references
from afsi import scene as scenes
from afsi.errors import SceneError, SimulationError
from afsi.run import Progress, Simulation
from afsi.run.forces import frequency

__all__ = ["MEASURES", "STUDIES", "REFERENCE_KINDS", "parse_sweep", "parse_sweeps", "grid", "run_sweep", "run_study", "write_markdown", "measure"]

REFERENCE_KINDS = ("exact", "published", "finest")


# --- sweeps -----------------------------------------------------------------------------------


def _split_top_level(text: str) -> list[str]:
    """``text`` split on the commas outside brackets, braces and quotes."""
    parts: list[str] = []
    cur: list[str] = []
    depth, quote = 0, None
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise SceneError(f"--sweep: unbalanced brackets in {text!r}")
        elif ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    if depth != 0 or quote:
        raise SceneError(f"--sweep: unbalanced brackets or quotes in {text!r}")
    parts.append("".join(cur).strip())
    return parts


def parse_sweep(text: str) -> tuple[str, list[Any]]:
    """``"key=v1,v2,..."`` as ``(key, [v1, v2, ...])``; values parse like ``--set`` values (TOML:
    ``fluid.cells=[16,16],[32,32]``, ``coupling.kernel=ib4,"bspline3"``)."""
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key or not rest.strip():
        raise SceneError(f"--sweep needs key=value1,value2,..., got {text!r}")
    values = []
    for part in _split_top_level(rest):
        if not part:
            raise SceneError(f"--sweep {key}: an empty value in {rest!r}")
        values.append(scenes.parse_value(part))
    return key, values


def parse_sweeps(texts: Sequence[str]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for t in texts:
        key, values = parse_sweep(t)
        if key in out:
            raise SceneError(f"--sweep {key} is given twice; list all its values in one --sweep")
        out[key] = values
    return out


TOGETHER = "together"
"""A study grid's key naming the swept keys that go together: their i-th values make one point
(a lattice with its mesh refinement and its step), the other keys vary over every combination."""


def grid(sweeps: Mapping[str, Sequence[Any]], together: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every combination of the swept values, the last key varying fastest (so the last grid point
    takes every key's last value); the keys in ``together`` (lists of one length) take their i-th
    values at once, as one key at the place of the first of them."""
    keys = list(sweeps)
    tied = [k for k in keys if k in together]
    if unknown := [k for k in together if k not in sweeps]:
        raise SceneError(f"accuracy: {TOGETHER} names {', '.join(unknown)}, which the grid does not sweep")
    if len({len(sweeps[k]) for k in tied}) > 1:
        raise SceneError(f"accuracy: the keys that go together ({', '.join(tied)}) need as many values each")
    axes = [
        [dict(zip(tied, vs)) for vs in zip(*(sweeps[t] for t in tied))] if tied and k == tied[0] else [{k: v} for v in sweeps[k]]
        for k in keys
        if k not in tied[1:]
    ]
    points = [{k: v for part in combo for k, v in part.items()} for combo in itertools.product(*axes)]
    return [{k: p[k] for k in keys} for p in points]


# --- error measures ---------------------------------------------------------------------------

Measure = Callable[[Any, dict[str, Any], dict[str, Any]], dict[str, Any]]
MEASURES: dict[str, Measure] = {}
"""Error measures by name: ``f(sim, history, spec) -> {"error": float or None, "values": {...},
"unit": str}``; ``sim`` the finished Simulation, ``history`` what was recorded while it ran
(``history["probes"]``: rows ``(t, *probe values)``), ``spec`` the scene's ``accuracy`` table."""


def measure(name: str) -> Callable[[Measure], Measure]:
    def deco(f: Measure) -> Measure:
        MEASURES[name] = f
        return f

    return deco


@measure("velocity_exact")
def velocity_exact(sim, history, spec):
    """Relative L2 error of the velocity at the velocity DoF points (the Q_k lattice) at the end
    time against ``accuracy.exact`` (expressions in x, y, z, t); also its max-norm error."""
    f = sim.fluid
    if f is None:
        raise SceneError("accuracy: velocity_exact needs a fluid")
    g = scenes.velocity_expression(spec.get("exact"), f.spaces.dim, "accuracy.exact")
    X = f.spaces.velocity_points
    ue = g(X, f.t)
    u = np.asarray(f.u, dtype=float).reshape(ue.shape)
    l2 = float(np.sqrt(np.sum((u - ue) ** 2) / np.sum(ue**2)))
    mx = float(np.abs(u - ue).max() / np.abs(ue).max())
    return {"error": l2, "unit": "relative L2 velocity error", "values": {"l2": l2, "max": mx, "time": float(f.t)}}


@measure("circle_deviation")
def circle_deviation(sim, history, spec):
    """The immersed disc's boundary nodes against the circle it relaxes to (radius
    ``accuracy.radius``, the radius of equal area): RMS of (r - R) / R about the boundary's centroid;
    also the relative area change."""
    if sim.solid is None:
        raise SceneError("accuracy: circle_deviation needs a solid")
    R = float(spec.get("radius", 0.2))
    X0 = sim.solid.X
    centre0 = np.asarray(sim.scene["solid"]["mesh"].get("center", X0.mean(axis=0)), dtype=float)
    r0 = np.linalg.norm(X0 - centre0, axis=1)
    boundary = np.abs(r0 - r0.max()) < 1e-9 * max(r0.max(), 1.0)
    x = sim.fsi.X if sim.fsi is not None else X0 + sim.solid.u.reshape(X0.shape)
    xb = x[boundary]
    r = np.linalg.norm(xb - xb.mean(axis=0), axis=1)
    dev = float(np.sqrt(np.mean((r - R) ** 2)) / R)
    area0 = np.pi * r0.max() ** 2
    try:
        area = sim.solid.volume()
    except Exception:  # noqa: BLE001 - an inverted element: no area
        area = float("nan")
    return {
        "error": dev,
        "unit": "RMS relative radius deviation",
        "values": {"radius_rms": dev, "radius_max": float(np.abs(r - R).max() / R), "area_change": float(area / area0 - 1.0)},
    }


@measure("apex_published")
def apex_published(sim, history, spec):
    """Deformed coordinates of material points against published values: ``accuracy.points =
    {name = {point = [...], axis = 2, value = z, band = [lo, hi]}}``. Error: the largest
    |z - value| relative to the published displacement |value - Z|."""
    pts = spec.get("points")
    if not isinstance(pts, dict) or not pts:
        raise SceneError("accuracy.points: give {name = {point = [...], value = ..., band = [lo, hi]}}")
    errs, values = [], {}
    for name, p in pts.items():
        X = np.asarray(p["point"], dtype=float).reshape(1, -1)
        ax = int(p.get("axis", X.shape[1] - 1))
        z = float(sim.position_at(X)[0, ax])
        ref = float(p["value"])
        errs.append(abs(z - ref) / abs(ref - X[0, ax]))
        values[name] = z
        band = p.get("band")
        if band is not None:
            values[f"{name}_in_band"] = bool(band[0] <= z <= band[1])
    return {"error": max(errs), "unit": "relative apex displacement error", "values": values}


@measure("probe_curves")
def probe_curves(sim, history, spec):
    """Recorded probe columns against published curves over t in ``accuracy.window`` (default
    the whole run): ``accuracy.curves = {column = "source"}`` (a packaged name of
    :mod:`afsi.references`, or a CSV path). Error: RMS over the reference's samples in the window of our curve minus
    theirs, over the largest |reference| there, the largest over the columns. Values: each
    column's max and min in the window (ours), and the error per column."""
    rows = np.asarray(history.get("probes", []), dtype=float)
    cols = history.get("columns", [])
    curves = spec.get("curves")
    if not isinstance(curves, dict) or not curves:
        raise SceneError("accuracy.curves: give {probe column = reference source}")
    if rows.ndim != 2 or len(rows) < 2:
        raise SceneError("accuracy: probe_curves needs probes recorded during the run (the scene's probes, every accuracy.probe_every steps)")
    end = float(sim.time)
    lo, hi = spec.get("window", [0.0, end])
    errs, values = [], {}
    for col, src in curves.items():
        if col not in cols:
            raise SceneError(f"accuracy.curves: {col!r} is not a probe column; the scene's: {', '.join(cols)}")
        ref = references.load(src)
        sel = (ref[:, 0] >= lo) & (ref[:, 0] <= min(hi, end))
        if sel.sum() < 2:
            raise SceneError(f"accuracy.curves.{col}: the reference {src} has no samples in t in [{lo}, {min(hi, end)}]")
        tr, vr = ref[sel, 0], ref[sel, 1]
        ours = np.interp(tr, rows[:, 0], rows[:, 1 + cols.index(col)])
        e = float(np.sqrt(np.mean((ours - vr) ** 2)) / np.abs(vr).max())
        errs.append(e)
        mine = (rows[:, 0] >= lo) & (rows[:, 0] <= hi)
        values[f"{col}_error"] = e
        values[f"{col}_max"] = float(rows[mine, 1 + cols.index(col)].max())
        values[f"{col}_min"] = float(rows[mine, 1 + cols.index(col)].min())
        values[f"{col}_ref_max"] = float(vr.max())
    return {"error": max(errs), "unit": "relative RMS tip-curve error", "values": values}


@measure("forces_published")
def forces_published(sim, history, spec):
    """The forces on the scene's bodies against the published intervals of their
    ``forces.published`` (:mod:`afsi.run.forces`). Error: the largest relative distance of a
    measured value from its interval's midpoint over ``accuracy.values`` (names of
    :data:`afsi.run.forces.PUBLISHED`; default all the published ones), NaN where a value could not
    be measured (no Strouhal number of a lift that did not oscillate). Values: each measured value
    and its relative error."""
    summary = sim.forces.summary() if sim.forces else {}
    chosen = spec.get("values")
    errs, values = [], {}
    for body, s in summary.items():
        for k, p in s.get("published", {}).items():
            e = float("nan") if p["relative_error"] is None else p["relative_error"]
            values[f"{body}_{k}"] = p["measured"]
            values[f"{body}_{k}_error"] = e
            if chosen is None or k in chosen:
                errs.append(e)
    if not errs:
        raise SceneError("accuracy: forces_published needs a body with forces.published (and forces.coefficients) of accuracy.values")
    which = "published values" if chosen is None else ", ".join(chosen)
    return {"error": max(errs), "unit": f"largest relative error against the published midpoints ({which})", "values": values}


@measure("oscillation_published")
def oscillation_published(sim, history, spec):
    """Recorded probe columns' periodic swing over t in ``accuracy.window`` against published ones:
    ``accuracy.oscillations = {column = {mean = ..., amplitude = ..., frequency = ...}}`` (a
    benchmark's ``mean +- amplitude [frequency]``). Ours: the mean ``(max + min) / 2``, the amplitude
    ``(max - min) / 2`` and the frequency from the upward crossings of the mean (a Schmitt trigger,
    :func:`afsi.run.forces.frequency`). Error: the largest relative error of an amplitude or a
    frequency (a mean near zero has no relative error worth the name: it is a value only)."""
    rows = np.asarray(history.get("probes", []), dtype=float)
    cols = history.get("columns", [])
    published = spec.get("oscillations")
    if not isinstance(published, dict) or not published:
        raise SceneError("accuracy.oscillations: give {probe column = {mean = ..., amplitude = ..., frequency = ...}}")
    if rows.ndim != 2 or len(rows) < 4:
        raise SceneError(
            "accuracy: oscillation_published needs probes recorded during the run (the scene's probes, every accuracy.probe_every steps)"
        )
    lo, hi = spec.get("window", [0.0, float(sim.time)])
    mine = (rows[:, 0] >= lo) & (rows[:, 0] <= hi)
    errs, values = [], {}
    for col, ref in published.items():
        if col not in cols:
            raise SceneError(f"accuracy.oscillations: {col!r} is not a probe column; the scene's: {', '.join(cols)}")
        if not isinstance(ref, dict) or not {"amplitude", "frequency"} <= set(ref):
            raise SceneError(f"accuracy.oscillations.{col}: give its amplitude and frequency (and mean)")
        t, y = rows[mine, 0], rows[mine, 1 + cols.index(col)]
        if t.size < 4:
            raise SceneError(f"accuracy.oscillations: no probes in the window t in [{lo}, {hi}]")
        swing = frequency(t, y)
        ours = {"mean": float(0.5 * (y.max() + y.min())), "amplitude": float(0.5 * (y.max() - y.min())), "frequency": swing}
        for k, v in ours.items():
            values[f"{col}_{k}"] = float("nan") if v is None else v
            if k != "mean" and k in ref:
                e = float("nan") if v is None else abs(v - float(ref[k])) / abs(float(ref[k]))
                values[f"{col}_{k}_error"] = e
                errs.append(e)
    return {"error": max(errs), "unit": "largest relative error of the swings' amplitudes and frequencies", "values": values}


@measure("values_published")
def values_published(sim, history, spec):
    """The probes at the end against published values (``accuracy.published``: a probe column =
    its published value) and the bodies' forces against their ``forces.published`` (as
    :func:`forces_published`). Error: the largest relative error over them. Values: each measured
    value and its relative error."""
    published = spec.get("published")
    columns = sim.probe_columns
    if not isinstance(published, dict) or not published or not all(isinstance(v, (int, float)) and v != 0 for v in published.values()):
        raise SceneError("accuracy.published: give {probe column = its published value (a nonzero number)}")
    unknown = [k for k in published if k not in columns]
    if unknown:
        raise SceneError(f"accuracy.published: unknown probe column(s) {', '.join(unknown)}; the columns: {', '.join(columns)}")
    now = dict(zip(columns, sim.probe_values()))
    values: dict[str, Any] = {}
    errs = []
    for k, ref in published.items():
        e = abs(float(now[k]) - float(ref)) / abs(float(ref))
        values[k], values[f"{k}_error"] = float(now[k]), e
        errs.append(e)
    if sim.forces:
        forces = forces_published(sim, history, {k: v for k, v in spec.items() if k == "values"})
        values.update(forces["values"])
        errs.append(forces["error"])
    return {"error": max(errs), "unit": "largest relative error against the published values (probes at the end, forces)", "values": values}


@measure("probes_final")
def probes_final(sim, history, spec):
    """The scene's probe values at the end (for ``reference = "finest"``: compared with the
    finest run's)."""
    return {"error": None, "unit": "largest relative probe difference", "values": dict(zip(sim.probe_columns, sim.probe_values()))}


def _finest_error(values: Mapping[str, Any], ref: Mapping[str, Any]) -> float:
    diffs = []
    for k, r in ref.items():
        v = values.get(k)
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not isinstance(v, (int, float)):
            continue
        scale = max(abs(v) for v in ref.values() if isinstance(v, (int, float)) and not isinstance(v, bool)) or 1.0
        diffs.append(abs(v - r) / scale)
    return max(diffs) if diffs else float("nan")


# --- running a sweep --------------------------------------------------------------------------


def _label(settings: Mapping[str, Any]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={scenes.toml_value(v) if not isinstance(v, str) else v}" for k, v in settings.items())


def _one_run(scene: str, overrides: dict[str, Any], spec: dict[str, Any], keep_probes: bool = False) -> dict[str, Any]:
    row: dict[str, Any] = {"error": None, "wall_time_s": None, "setup_time_s": None, "steps": 0, "status": "ok", "values": {}}
    t0 = time.perf_counter()
    try:
        sim = Simulation.from_scene(scene, overrides)
        row["setup_time_s"] = time.perf_counter() - t0
        history: dict[str, Any] = {"columns": sim.probe_columns, "probes": []}
        every = int(spec.get("probe_every", 0) or 0)
        progress: Any = None
        if every and sim.probes:
            history["probes"].append([sim.time] + sim.probe_values())

            def progress(s) -> None:
                if s.step_count % every == 0:
                    history["probes"].append([s.time] + s.probe_values())

        try:
            sim.run(progress=progress)
        finally:
            row["wall_time_s"] = sim.wall_time
            row["steps"] = sim.step_count
        name = spec.get("measure")
        if name not in MEASURES:
            raise SceneError(f"accuracy.measure: unknown error measure {name!r}; known: {', '.join(sorted(MEASURES))}")
        m = MEASURES[name](sim, history, spec)
        row.update(error=m["error"], values=m["values"], unit=m.get("unit", ""))
        if keep_probes:
            row["probes"] = (history["columns"], np.asarray(history["probes"], dtype=float))
        if row["error"] is not None and not math.isfinite(row["error"]):
            row["status"] = "failed: non-finite error"
    except (SceneError, SimulationError) as e:
        row["status"] = f"failed: {e}"
        if row["setup_time_s"] is None:
            row["setup_time_s"] = time.perf_counter() - t0
    return row


def _warm_up(scene: str, overrides: dict[str, Any]) -> None:
    """Builds the first run's simulation once, untimed, so that the first row's set-up time is not
    the imports' and caches' (the modules load on the first build)."""
    try:
        Simulation.from_scene(scene, overrides)
    except (SceneError, SimulationError):
        pass  # the run reports it


def run_sweep(
    scene: str,
    sweeps: Mapping[str, Sequence[Any]],
    out: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    force: bool = False,
    study: str | None = None,
    stream="stderr",
    compare_to_finest: bool = False,
) -> dict[str, Any]:
    """Runs ``scene`` (with ``overrides``) at every grid point of ``sweeps``; writes
    ``accuracy.csv``, ``accuracy.json`` and ``accuracy.png`` to ``out`` (if given) and returns the
    JSON's content. ``compare_to_finest`` (with a ``published`` or ``exact`` reference): each run's
    probe curves are also compared with the finest run's (the last grid point), the value
    ``vs_finest``: the RMS difference over the finest run's samples, over its largest absolute value,
    the largest over the probe columns."""
    overrides = dict(overrides or {})
    if not sweeps:
        raise SceneError("accuracy: give at least one --sweep key=v1,v2,...")
    # A list of sweeps: the union of their grids (one table), e.g. a costly setting at fewer values.
    grids = list(sweeps) if isinstance(sweeps, (list, tuple)) else [sweeps]
    union: dict[str, list] = {}
    for g in grids:
        for k, vs in g.items():
            if k != TOGETHER:
                union.setdefault(k, [])
                union[k] += [v for v in vs if v not in union[k]]
    sweeps = union
    if any(set(g) - {TOGETHER} != set(sweeps) for g in grids):
        raise SceneError("accuracy: every grid of a study sweeps the same keys")
    base = scenes.resolve(scene, overrides)  # fails early on a bad scene or override
    spec = dict(base.get("accuracy") or {})
    if not spec:
        raise SceneError(
            f"accuracy: the scene {scene!r} declares no accuracy table (measure, reference); "
            f"add one or --set accuracy.measure=... --set accuracy.reference=..."
        )
    kind = spec.get("reference")
    if kind not in REFERENCE_KINDS:
        raise SceneError(f"accuracy.reference: expected one of {', '.join(REFERENCE_KINDS)}, got {kind!r}")
    if spec.get("measure") not in MEASURES:
        raise SceneError(f"accuracy.measure: unknown error measure {spec.get('measure')!r}; known: {', '.join(sorted(MEASURES))}")
    for key in sweeps:
        scenes.resolve(scene, overrides | {key: sweeps[key][0]})  # an unknown key fails before any run
    if out is not None:
        if os.path.isdir(out) and os.listdir(out) and not force:
            raise SceneError(f"output folder {out} exists and is not empty; use --force to overwrite it")
        os.makedirs(out, exist_ok=True)
    points = [p for g in grids for p in grid({k: g[k] for k in sweeps}, g.get(TOGETHER, ()))]
    _warm_up(scene, overrides | points[0])
    bar = Progress(len(points), stream, interval=0.0, pipe_interval=0.0, width=24)
    bar.update(0, f"runs 0/{len(points)}", f"{scene}: {len(points)} runs")
    runs = []
    for i, settings in enumerate(points):
        row: dict[str, Any] = {"settings": settings} | _one_run(scene, overrides | settings, spec, keep_probes=compare_to_finest)
        row["total_time_s"] = (row["wall_time_s"] or 0.0) + (row["setup_time_s"] or 0.0)
        runs.append(row)
        err = f"error {row['error']:.3g}" if row["error"] is not None else row["status"][:60]
        bar.update(i + 1, f"runs {i + 1}/{len(points)}", f"last: {_label(settings)}: {err} ({row['total_time_s']:.1f} s)")
    bar.close()
    if compare_to_finest:
        _compare_to_finest(runs)
    if kind == "finest":
        ref = runs[-1]
        for row in runs[:-1]:
            if row["status"] == "ok" and ref["status"] == "ok":
                row["error"] = _finest_error(row["values"], ref["values"])
        ref["error"] = None
        ref["status"] = ref["status"] if ref["status"] != "ok" else "ok (reference)"
    result = {
        "scene": scene,
        "study": study,
        "overrides": overrides,
        "sweeps": {k: list(v) for k, v in sweeps.items()},
        "grids": [{k: list(g[k]) for k in sweeps} | ({TOGETHER: list(g[TOGETHER])} if g.get(TOGETHER) else {}) for g in grids],
        "reference": kind,
        "measure": spec["measure"],
        "unit": "largest value difference from the finest run, relative"
        if kind == "finest"
        else next((r.get("unit") for r in runs if r.get("unit")), ""),
        "accuracy": spec,
        "machine": {"cpus": os.cpu_count(), "threads": _rayon_threads(), "platform": platform.platform(), "python": platform.python_version()},
        "runs": runs,
    }
    if out is not None:
        write_outputs(result, out)
    return result


def _rayon_threads() -> int:
    """The core's threads: rayon's global pool, ``RAYON_NUM_THREADS`` or one per CPU."""
    t = os.environ.get("RAYON_NUM_THREADS", "")
    return int(t) if t.isdigit() and int(t) > 0 else (os.cpu_count() or 1)


def _compare_to_finest(runs: list[dict[str, Any]]) -> None:
    """Adds ``values["vs_finest"]`` to each finished run (see :func:`run_sweep`); drops the curves."""
    finest = runs[-1].get("probes")
    for row in runs:
        mine = row.pop("probes", None)
        if finest is None or mine is None or row["status"] != "ok" or row is runs[-1]:
            continue
        (cols, ref), (_, ours) = finest, mine
        if len(ref) < 2 or len(ours) < 2:
            continue
        diffs = [
            float(np.sqrt(np.mean((np.interp(ref[:, 0], ours[:, 0], ours[:, c]) - ref[:, c]) ** 2)) / max(np.abs(ref[:, c]).max(), 1e-300))
            for c in range(1, len(cols) + 1)
        ]
        row["values"]["vs_finest"] = max(diffs)


def write_outputs(result: dict[str, Any], out: str) -> None:
    with open(os.path.join(out, "accuracy.json"), "w") as fh:
        json.dump(result, fh, indent=2, default=_json_default)
    write_csv(result, os.path.join(out, "accuracy.csv"))
    plot(result, os.path.join(out, "accuracy.png"))


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(f"cannot write {type(v).__name__} to JSON")


def write_csv(result: dict[str, Any], path: str) -> None:
    keys = list(result["sweeps"])
    value_keys = sorted({k for r in result["runs"] for k in r.get("values", {})})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys + ["error", "wall_time_s", "setup_time_s", "total_time_s", "steps", "status"] + value_keys)
        for r in result["runs"]:
            s = r["settings"]
            w.writerow(
                [s[k] if isinstance(s[k], (int, float, str)) else json.dumps(s[k]) for k in keys]
                + [_fmt(r["error"]), _fmt(r["wall_time_s"]), _fmt(r["setup_time_s"]), _fmt(r["total_time_s"]), r["steps"], r["status"]]
                + [r.get("values", {}).get(k, "") for k in value_keys]
            )


def _fmt(v: Any) -> str:
    return "" if v is None else f"{v:.6g}"


def series(result: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The runs grouped for the plot: one series per combination of the swept keys other than the
    first (the points of a series go along the first key), keyed by its label; in a grid whose
    keys go together with the first (the lattice with its mesh and step), those keys move along
    the series too."""
    keys = list(result["sweeps"])
    along, rest = keys[0], keys[1:]
    grids = result.get("grids") or [result["sweeps"]]
    # the runs are the grids' points in order: each run's keys that go with the first
    tied = [
        set(g.get(TOGETHER, ())) if along in g.get(TOGETHER, ()) else set() for g in grids for _ in grid({k: g[k] for k in keys}, g.get(TOGETHER, ()))
    ]
    if len(tied) != len(result["runs"]):
        tied = [set()] * len(result["runs"])
    out: dict[str, list[dict[str, Any]]] = {}
    for r, ties in zip(result["runs"], tied):
        label = _label({k: r["settings"][k] for k in rest if k not in ties}) or _label({along: "..."}).replace("=...", "")
        out.setdefault(label, []).append(r)
    return out


def plot(result: dict[str, Any], path: str) -> str:
    """Work-precision: the error against the run time (set-up plus stepping), log-log; one series
    per combination of the swept keys other than the first, its points labelled by the first."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    keys = list(result["sweeps"])
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    markers = "osD^v<>pPX*h"
    any_point = False
    for i, (label, runs) in enumerate(series(result).items()):
        pts = [(r["total_time_s"], r["error"], r["settings"][keys[0]]) for r in runs if r["error"] is not None and r["error"] > 0]
        if not pts:
            continue
        any_point = True
        t, e, v = zip(*pts)
        ax.loglog(t, e, marker=markers[i % len(markers)], label=label or keys[0], linewidth=1)
        for ti, ei, vi in zip(t, e, v):
            ax.annotate(_label({keys[0]: vi}).split("=", 1)[1], (ti, ei), textcoords="offset points", xytext=(4, 3), fontsize=7)
    for r in result["runs"]:
        if r["error"] is None and r["status"].startswith("ok"):
            ax.axvline(r["total_time_s"], color="grey", linestyle=":", linewidth=1)
            ax.annotate("reference run", (r["total_time_s"], 0.5), xycoords=("data", "axes fraction"), rotation=90, fontsize=7, color="grey")
    failed = sum(r["status"].startswith("failed") for r in result["runs"])
    ax.set_xlabel("run time: set-up + stepping [s]")
    ax.set_ylabel("\n".join(textwrap.wrap(f"error ({result.get('unit') or result['measure']})", 60)))  # a long unit on two lines
    title = f"{result.get('study') or result['scene']}: against {result['reference']} ({result['measure']}); points along {keys[0]}"
    if failed:
        title += f"; {failed} failed"
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if any_point:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- built-in studies -------------------------------------------------------------------------

KERNELS = ["ib3", "ib4", "ib6", "bspline3", "bspline4"]

STUDIES: dict[str, dict[str, Any]] = {
    "taylor_green": {
        "scene": "taylor_green",
        "about": "decaying Taylor-Green vortex (exact solution on every face and at t = 0), relative L2 velocity error at t = 0.5",
        "note": "The error is the sum of a spatial part (Q2 velocity: it falls with the cells until the time-stepping part is reached) "
        "and a time part (Chorin's splitting is first order in dt; IPCS's splitting error is smaller, so IPCS reaches the "
        "spatial floor at larger steps).",
        "sweeps": {
            "fluid.cells": [[4, 4], [8, 8], [16, 16], [32, 32], [64, 64]],
            "time.dt": [0.01, 0.0025, 0.000625],
            "fluid.scheme": ["chorin", "ipcs"],
        },
    },
    "land_ventricle": {
        "scene": "land_ventricle",
        "about": "Land et al. 2015 problem 2 (quasi-static), the two apices against the published values",
        "note": "The error is the apex displacement's distance from the published value relative to the published displacement; "
        "P1 tetrahedra lock (too stiff) for this nearly incompressible material, P2 do not but cost far more per mesh.",
        # A run that fails is a row of the table (status and message), not the end of the study.
        "sweeps": [
            {"solid.mesh.h": [4.0, 3.0, 2.0, 1.5], "solid.mesh.element": ["P1"]},
            {"solid.mesh.h": [2.5, 2.0, 1.5, 1.25], "solid.mesh.element": ["P2"]},
        ],
    },
    "land_ventricle_active": {
        "scene": "land_ventricle_active",
        "about": "Land et al. 2015 problem 3 (quasi-static, active contraction), the two apices against one refined participant's result",
        "note": "The error is the apex displacement's distance from that result relative to it (no band across the codes is "
        "published; the goal is 0.5 mm). The fibre turns by 180 degrees through the wall: meshes with four layers of "
        "tetrahedra through it against gmsh's (layers 0: about two through it at h = 1.5).",
        "sweeps": [
            {"solid.mesh.h": [3.0, 2.0, 1.5], "solid.mesh.layers": [4]},
            {"solid.mesh.h": [2.0, 1.5], "solid.mesh.layers": [0]},  # gmsh's tetrahedra
        ],
    },
    "ellipse_relaxation": {
        "scene": "ellipse_relaxation",
        "about": "an ellipse relaxing to its circle of equal area (radius 0.2), RMS radius deviation at t = 1",
        "note": "The deviation left at t = 1 mixes the discretization's error (the area the immersed boundary leaks, the kernel's "
        "smoothing of the interface) with what is left of the relaxation itself, which no knob removes.",
        "sweeps": {"fluid.cells": [[16, 16], [32, 32], [64, 64]], "coupling.kernel": KERNELS, "coupling.integrator": ["euler", "midpoint"]},
    },
    "valve_tip": {
        "scene": "valve2d",
        "about": "the 2D valve's top-leaflet tip over the first cycle against Kamensky et al. 2015 (ALE)",
        "note": "The reference is a digitized figure of a body-fitted ALE code (a few per cent of digitizing noise), and the "
        "paper's resolution is 256 x 64 cells: these coarse runs show the trend, not converged agreement. The "
        "explicit coupling's step limit depends on the fluid mesh and on the kernel.",
        "overrides": {"time.end": 1.0},
        # dt 1e-4 is past the explicit coupling's step limit on 128 x 32 cells for ib3 and the
        # B-splines (they invert a leaflet element within a dozen steps): those run at 5e-5 too.
        "sweeps": [
            {"fluid.cells": [[64, 16], [128, 32]], "coupling.kernel": KERNELS, "time.dt": [1.0e-4]},
            {"fluid.cells": [[128, 32]], "coupling.kernel": ["ib3", "bspline3", "bspline4"], "time.dt": [5.0e-5]},
        ],
    },
    "valve_integrators": {
        "scene": "valve2d",
        "about": "the 2D valve's tip over the first cycle on 128 x 32 cells with each coupled integrator over dt, against "
        "Kamensky et al. 2015 (the error) and against forward Euler at the finest step (`vs_finest`)",
        "note": "The explicit integrators are stable below about 1.1e-4 on these cells (forward Euler; midpoint the same), "
        "`semi_implicit` up to the convective limit (estimated 3.7e-3 here). Against the published curve the error is the "
        "spatial one (these cells are half the paper's) and the figure's digitizing: it does not fall with dt. "
        "`vs_finest` is the time error alone: first order for every integrator. On this coarse lattice a semi-implicit "
        "step costs several explicit ones (the kernel overlap couples each leaflet node with the hundreds in its reach), "
        "so forward Euler at its limit is the cheaper way to a given time error here; on the paper's 256 x 64 and finer, "
        "where the explicit limit falls like h^1.5, it is the other way round (docs/coupling.md).",
        "overrides": {"time.end": 1.0, "fluid.cells": [128, 32], "time.stability_check": "off", "accuracy.probe_every": 1},
        "compare_to_finest": True,
        "sweeps": [
            {"time.dt": [1.0e-3, 5.0e-4, 2.5e-4, 1.0e-4], "coupling.integrator": ["semi_implicit"]},
            {"time.dt": [1.0e-4, 5.0e-5], "coupling.integrator": ["midpoint"]},
            {"time.dt": [1.0e-4, 5.0e-5, 2.5e-5], "coupling.integrator": ["euler"]},
        ],
    },
    "cylinder_2d1": {
        "scene": "cylinder_2d1",
        "about": "Schafer and Turek's steady flow past a cylinder (2D-1, Re 20): the drag and lift coefficients at t = 12 "
        "against the published intervals, over the lattice (the disc's mesh refined with it) for the kernels ib3 (the "
        "scene's) and ib4, and on 220 x 41 cells the kernel ib6, the disc's mesh, the penalty and the step; the cylinder "
        "held by the penalty (the scene's exact hold and its retracted surface: docs/accuracy.md, the section on held bodies)",
        "overrides": {"solid.held": {"method": "penalty", "kappa": 1.0e5}},
        "note": "The cylinder's diameter spans 5 to 80 lattice spacings (55 x 10 to 880 x 164 cells). The diffuse interface "
        "(the kernel's support, 1.5 lattice spacings either side of the surface for ib3, 2 for ib4, 3 for ib6) makes the "
        "body act larger than it is, so the drag comes out high and falls toward the published value as the lattice is "
        "refined, 2x to 4x a halving of the spacing: with ib3 0.9% high on 880 x 164 cells, with ib4 2.4%; ib3's error is "
        "below ib4's on every lattice and ib6's above both. The other rows on 220 x 41 cells: the disc's mesh one "
        "refinement coarser lowers the drag (its nodes a lattice spacing apart let the fluid through between them) and "
        "one finer changes it by 0.2% (the mesh is resolved); a penalty ten times stiffer raises it by 2.7% (the surface "
        "nodes slip less along the surface with the flow); a step four times smaller changes it by 0.1%. The lift, a "
        "five-hundredth of the drag, is not converged (ib3: 0.0140, 0.0096, 0.0068 on 220 x 41 to 880 x 164 cells). The "
        "runs went one at a time on one thread, beside the cylinder_2d2 study on the machine's other core.",
        "sweeps": [
            {
                "fluid.cells": [[55, 10], [110, 20], [220, 41], [440, 82], [880, 164]],
                "solid.mesh.refinements": [2, 3, 4, 5, 6],
                "coupling.kernel": [k],
                "solid.held.kappa": [1.0e5],
                "time.dt": [4.0e-3],
                "together": ["fluid.cells", "solid.mesh.refinements"],
            }
            for k in ("ib3", "ib4")
        ]
        + [
            {"fluid.cells": [[220, 41]], "solid.mesh.refinements": [4], "coupling.kernel": ["ib6"], "solid.held.kappa": [1.0e5], "time.dt": [4.0e-3]},
            {
                "fluid.cells": [[220, 41]],
                "solid.mesh.refinements": [3, 5],
                "coupling.kernel": ["ib3"],
                "solid.held.kappa": [1.0e5],
                "time.dt": [4.0e-3],
            },
            {"fluid.cells": [[220, 41]], "solid.mesh.refinements": [4], "coupling.kernel": ["ib3"], "solid.held.kappa": [1.0e6], "time.dt": [1.0e-3]},
            {"fluid.cells": [[220, 41]], "solid.mesh.refinements": [4], "coupling.kernel": ["ib3"], "solid.held.kappa": [1.0e5], "time.dt": [1.0e-3]},
        ],
    },
    "cylinder_2d1_hold": {
        "scene": "cylinder_2d1",
        "about": "The cylinder of Schafer and Turek's 2D-1 held exactly (the scene's constraint, its markers over the whole "
        "disc), its surface retracted 0, 0.25 and 0.5 lattice spacings inward, and with the markers on its surface alone at "
        "0.5, on 220 x 41 and 440 x 82 cells: the drag coefficient at t = 12 against the published interval",
        "note": "Unretracted, the exactly held cylinder's drag is high by an error that halves with the spacing (first order: "
        "the diffuse interface makes the body act larger than its surface): 4.9% and 2.5% on the two lattices. A "
        "retraction of r spacings cancels a part of it proportional to r; from the unretracted and 0.25 runs alone the "
        "term vanishes at r = 0.44 (220 x 41) and 0.42 (440 x 82), and at 0.5 the drag is 0.15% and 0.11% from the "
        "published midpoint (5.588 and 5.574; the body-fitted steady drag of afsi.references.cylinder is 5.579). The "
        "scene retracts 0.5. The published interval entered none of this. With the markers on the surface alone "
        "(the last two rows) the fluid inside the ring moves, and at Re 20 the drag comes out near the published one "
        "all the same (5.546 and 5.579); at Re 50 and 100 it does not "
        "(docs/numerics.md, bodies in flow), which is why the scene holds the whole disc.",
        "sweeps": [
            {
                "fluid.cells": [[220, 41], [440, 82]],
                "solid.mesh.refinements": [4, 5],
                "solid.held.retract": [0.0, 0.25, 0.5],
                "solid.held.markers": ["volume"],
                "together": ["fluid.cells", "solid.mesh.refinements"],
            },
            {
                "fluid.cells": [[220, 41], [440, 82]],
                "solid.mesh.refinements": [4, 5],
                "solid.held.retract": [0.5],
                "solid.held.markers": ["surface"],
                "together": ["fluid.cells", "solid.mesh.refinements"],
            },
        ],
    },
    "cylinder_2d2": {
        "scene": "cylinder_2d2",
        "about": "Schafer and Turek's periodic flow past a cylinder (2D-2, Re 100): the largest drag and lift coefficients "
        "over the second half of t in [0, 8] and the Strouhal number of the lift, against the published intervals, over the "
        "lattice (the disc's mesh, dt and the penalty with it: dt at the explicit AB3 convection's limit) with the kernel "
        "ib3 (the scene's), and ib4 on 220 x 41 cells; the cylinder held by the penalty",
        "overrides": {"solid.held": {"method": "penalty", "kappa": 1.0e7}},
        "note": "The shedding starts from the round-off asymmetry of the lattice and the mesh; the maxima and the "
        "frequency are taken over the run's second half, t in [4, 8]. The penalty is as stiff as the step allows (kappa "
        "dt^2 = 2.5, 0.88 of the estimated limit): at kappa 1e5 the surface nodes drifted by 0.4 diameters on 110 x 20 "
        "cells. The diffuse interface inflates the body as in cylinder_2d1: the largest drag comes out high and falls "
        "with the spacing, 3.99 on 220 x 41 cells and 3.40 on 660 x 123 (5.4% above the published midpoint, 5.0% above "
        "the interval), with ib4 above ib3 as in cylinder_2d1. The Strouhal number, a ratio of the wake's scales, is "
        "nearer: 0.279, then 0.2951, inside the published interval (1.6% below its midpoint). The largest lift overshoots "
        "on 220 x 41 cells (1.67) and is 8.8% high on 660 x 123 (1.09). The step shrinks with the spacing (the explicit "
        "AB3 convection's limit), so 660 x 123 cells took 81 minutes on one thread (48000 steps; the machine's other core "
        "ran the cylinder_2d1 study, a valve run and the test suite meanwhile), and 880 x 164 would take about 3.5 hours "
        "on two threads: 199 ms a step over its first 400 steps (`afsi run cylinder_2d2 --set fluid.cells=[880,164] --set "
        "solid.mesh.refinements=6 --set time.dt=1.25e-4 --set solid.held.kappa=1.6e8 --set time.end=0.05`), 64000 steps.",
        # dt in proportion to the lattice spacing (AB3's limit) and kappa as stiff as dt allows
        # (kappa dt^2 = 2.5, the penalty limit 1.14 dt)
        "sweeps": [
            {
                "fluid.cells": cells,
                "solid.mesh.refinements": refs,
                "time.dt": dts,
                "solid.held.kappa": [2.5 / dt**2 for dt in dts],
                "coupling.kernel": [k],
                "together": ["fluid.cells", "solid.mesh.refinements", "time.dt", "solid.held.kappa"],
            }
            for cells, refs, dts, k in (
                ([[55, 10], [110, 20], [220, 41]], [2, 3, 4], [2.0e-3, 1.0e-3, 5.0e-4], "ib3"),
                ([[220, 41]], [4], [5.0e-4], "ib4"),
                ([[660, 123]], [6], [5.0e-4 / 3], "ib3"),
            )
        ],
    },
    "turek_hron_fsi1": {
        "scene": "turek_hron_fsi1",
        "about": "Turek and Hron's FSI1 (the flag behind the held cylinder, Re 20): the tip's displacement at t = 6 and the "
        "force on cylinder and flag against the published values, on 125 x 20 and 250 x 41 cells (the cylinder's and the "
        "flag's meshes with them, the flag's nodes a lattice spacing apart, the root its first column of elements, inside "
        "the cylinder and held with it)",
        "note": "The flag is as dense as the fluid; forward Euler at dt 7e-5, below the flag's explicit elastic limit. At "
        "t = 6 the tip's vertical displacement is still rising slowly (by about 3e-5 a second on 250 x 41), so its error "
        "here is the lattice's and the run's length together. With the flag's nodes half a spacing apart (70 x 4 cells on "
        "250 x 41) its bending raised the lift instead of lowering it: uy 51% high, the drag 5.0% (docs/numerics.md).",
        "sweeps": [
            {
                "fluid.cells": [[125, 20], [250, 41]],
                "solids.cylinder.mesh.refinements": [3, 4],
                "solids.flag.mesh.lower": [[0.22899, 0.19], [0.23899, 0.19]],
                "solids.flag.mesh.cells": [[18, 1], [36, 2]],
                "together": ["fluid.cells", "solids.cylinder.mesh.refinements", "solids.flag.mesh.lower", "solids.flag.mesh.cells"],
            },
        ],
    },
    "turek_hron_fsi2": {
        "scene": "turek_hron_fsi2",
        "about": "Turek and Hron's FSI2 (the flag ten times as dense as the fluid behind the held cylinder, Re 100): the tip's "
        "periodic swing over t in [17, 22] (amplitude and frequency of ux and uy) against the published ones, on 62 x 10, "
        "125 x 20 and 250 x 41 cells (the cylinder's and the flag's meshes with them, the root the flag's first column of elements)",
        "note": "Forward Euler at dt 3e-4, 1.5e-4 and 1e-4, below the flag's explicit elastic limit on each lattice; the "
        "flag's excess mass on sprung copies of its nodes (the scene's coupling.inertia = \"penalty\": no fluid response "
        "solved for it; the implicit inertia gives the 125 x 20 figures within 0.05% at four times the cost a step, "
        "docs/numerics.md). On 62 x 10 cells the flag is one lattice spacing thick and barely flutters (its tip's uy swings "
        "by 0.009 at 1.5 Hz); on 125 x 20, two spacings thick, the flutter is periodic from about t = 16, the frequencies "
        "within 1.1% (uy) and 4.4% (ux), the amplitudes 19% and 23% low; on 250 x 41, four spacings thick, periodic from "
        "about t = 10, every amplitude and frequency within 4% (uy's amplitude and frequency each 1.3% low, ux's frequency 3.9% high).",
        "sweeps": [
            {
                "fluid.cells": [[62, 10], [125, 20], [250, 41]],
                "solids.cylinder.mesh.refinements": [2, 3, 4],
                "solids.flag.mesh.cells": [[17, 1], [35, 2], [70, 4]],
                "solids.flag.mesh.subdomains.root": ["x < 0.27", "x < 0.259", "x < 0.254"],
                "time.dt": [3.0e-4, 1.5e-4, 1.0e-4],
                "together": [
                    "fluid.cells",
                    "solids.cylinder.mesh.refinements",
                    "solids.flag.mesh.cells",
                    "solids.flag.mesh.subdomains.root",
                    "time.dt",
                ],
            },
        ],
    },
}
"""The built-in studies: a scene, its sweeps (coarse to fine) and fixed overrides."""


def run_study(
    name: str, out: str | None = None, force: bool = False, stream="stderr", extra_overrides: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    if name not in STUDIES:
        raise SceneError(f"unknown accuracy study {name!r}; built-in studies: {', '.join(STUDIES)}")
    st = STUDIES[name]
    return run_sweep(
        st["scene"],
        st["sweeps"],
        out,
        overrides=dict(st.get("overrides", {})) | dict(extra_overrides or {}),
        force=force,
        study=name,
        stream=stream,
        compare_to_finest=bool(st.get("compare_to_finest")),
    )


# --- docs/accuracy.md -------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "x".join(map(str, v))
    return str(v)


def markdown_table(result: dict[str, Any]) -> str:
    keys = list(result["sweeps"])
    vkeys = [k for k in sorted({k for r in result["runs"] for k in r.get("values", {})}) if not k.endswith("_ref_max") and k != "time"]
    head = keys + ["error", "stepping s", "set-up s", "steps"] + vkeys + ["status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["runs"]:
        vals = [_cell(r["settings"][k]) for k in keys]
        vals += [f"{r['error']:.3g}" if r["error"] is not None else "-", _fmt2(r["wall_time_s"]), _fmt2(r["setup_time_s"]), str(r["steps"])]
        for k in vkeys:
            v = r.get("values", {}).get(k, "")
            vals.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        vals.append(r["status"].replace("|", "/")[:80])
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _fmt2(v: float | None) -> str:
    return "-" if v is None else (f"{v:.2f}" if v < 100 else f"{v:.0f}")


def _ok(result: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in result["runs"] if r["status"] == "ok" and r["error"] is not None and r["error"] > 0]


def _pick(runs, **settings):
    return [r for r in runs if all(r["settings"].get(k) == v for k, v in settings.items())]


def reading(result: dict[str, Any]) -> str:
    """A short reading of what each knob buys per second, every number computed from ``result``."""
    runs = _ok(result)
    failed = [r for r in result["runs"] if r["status"].startswith("failed")]
    if not runs:
        return "No run of this study finished with an error to compare."
    out = []
    best = min(runs, key=lambda r: r["error"])
    cheap = min(runs, key=lambda r: r["total_time_s"])
    eff = min(runs, key=lambda r: r["error"] * r["total_time_s"])
    out.append(
        f"The smallest error, {best['error']:.3g}, comes from {_label(best['settings'])} in {best['total_time_s']:.1f} s; "
        f"the cheapest run ({_label(cheap['settings'])}, {cheap['total_time_s']:.1f} s) has {cheap['error']:.3g}; "
        f"the smallest error x time is {_label(eff['settings'])} ({eff['error']:.3g} in {eff['total_time_s']:.1f} s)."
    )
    sweeps = result["sweeps"]
    for key, values in sweeps.items():
        if len(values) < 2:
            continue
        others = [k for k in sweeps if k != key]
        # Each value against the first, at equal other settings: the median error and time ratios.
        notes = []
        for v in values[1:]:
            ratios = []
            for combo in grid({k: sweeps[k] for k in others}) if others else [{}]:
                a, b = _pick(runs, **combo, **{key: values[0]}), _pick(runs, **combo, **{key: v})
                if a and b:
                    ratios.append((b[0]["error"] / a[0]["error"], b[0]["total_time_s"] / max(a[0]["total_time_s"], 1e-9)))
            if ratios:
                er, tr = np.array([r[0] for r in ratios]), np.array([r[1] for r in ratios])
                spread = f", {np.min(er):.3g} to {np.max(er):.3g}" if len(ratios) > 1 else ""
                notes.append(
                    f"{_cell(v)}: error x{np.median(er):.3g} ({len(ratios)} pair{'s' if len(ratios) > 1 else ''}{spread}) "
                    f"for x{np.median(tr):.3g} the time"
                )
        if notes:
            out.append(
                f"`{key}` against {_cell(values[0])} at equal other settings (median ratios): "
                + "; ".join(notes)
                + _rate_note(key, values, runs, sweeps)
                + "."
            )
    inband = [r for r in runs if any(k.endswith("_in_band") for k in r.get("values", {}))]
    if inband:
        both = [r for r in inband if all(v for k, v in r["values"].items() if k.endswith("_in_band"))]
        out.append("Inside every published band: " + (", ".join(_label(r["settings"]) for r in both) if both else "no run") + ".")
    if failed:
        out.append(f"{len(failed)} run(s) failed: " + "; ".join(f"{_label(r['settings'])} ({r['status'][8:90]})" for r in failed) + ".")
    return "\n\n".join(out)


def _rate_note(key, values, runs, sweeps) -> str:
    """For a resolution or time-step key: the fitted order of the error in h (or dt) of the
    combination of the other keys whose error is smallest at the finest value."""
    if key not in ("fluid.cells", "time.dt", "solid.mesh.h"):
        return ""
    others = [k for k in sweeps if k != key]
    best = None
    for combo in grid({k: sweeps[k] for k in others}) if others else [{}]:
        pts = [(_h(key, v), r[0]["error"]) for v in values for r in [_pick(runs, **combo, **{key: v})] if r]
        if len(pts) >= 2 and (best is None or pts[-1][1] < best[1][-1][1]):
            best = (combo, pts)
    if best is None:
        return ""
    combo, pts = best
    what = "dt" if key == "time.dt" else "h"
    local = [math.log(e0 / e1) / math.log(h0 / h1) for (h0, e0), (h1, e1) in zip(pts, pts[1:])]
    return f"; observed order in {what} between successive values {', '.join(f'{o:.2f}' for o in local)}" + (
        f" (at {_label(combo)}, the series with the smallest error at the finest value)" if combo else ""
    )


def _h(key: str, v: Any) -> float:
    return 1.0 / v[0] if key == "fluid.cells" else float(v)


def write_markdown(folder: str, path: str) -> str:
    """docs/accuracy.md from the studies' accuracy.json files under ``folder``."""
    rel = os.path.relpath(folder, os.path.dirname(os.path.abspath(path)) or ".")
    parts = [
        "# Accuracy and cost",
        "",
        "Generated by `make accuracy` (`afsi accuracy --study NAME` for each built-in study, then "
        "`python -m afsi.accuracy docs/accuracy docs/accuracy.md`); every number here is read from "
        "the studies' `accuracy.json`. Run times are wall-clock seconds on the machine named below, "
        "which other jobs share: compare them within a table, not across machines.",
        "",
        "Any scene with an `accuracy` table can be studied the same way, e.g.",
        "",
        "```sh",
        "afsi accuracy taylor_green --sweep fluid.cells=[8,8],[16,16],[32,32] --sweep time.dt=0.01,0.005 --out DIR",
        "afsi accuracy ellipse_relaxation --sweep coupling.kernel=ib3,ib4,ib6,bspline3,bspline4 --set time.end=0.5",
        "afsi accuracy --study valve_tip --out DIR      # a built-in study (" + ", ".join(STUDIES) + ")",
        "```",
        "",
        "Each study writes `accuracy.csv`, `accuracy.json` (settings, error, stepping and set-up time, steps, status) and "
        "`accuracy.png` (error against run time, log-log: one series per combination of the swept keys other than the first "
        "and those that go with it, a study's `together` keys, its points along the first). The error measure and its "
        "reference (exact, published, or the finest run) are the scene's `accuracy` table (`afsi scenes --show taylor_green`); "
        "the measures are `afsi.accuracy.MEASURES`. In the readings, ratios compare runs that differ in one key only.",
        "",
    ]
    machine = None
    for name in STUDIES:
        jp = os.path.join(folder, name, "accuracy.json")
        if not os.path.exists(jp):
            parts += [f"## {name}", "", f"Not run (no {os.path.join(rel, name, 'accuracy.json')}).", ""]
            continue
        with open(jp) as fh:
            res = json.load(fh)
        machine = machine or res.get("machine")
        total = sum(r["total_time_s"] for r in res["runs"])
        st = STUDIES[name]
        fixed = ", ".join(f"`{k} = {_cell(v)}`" for k, v in res.get("overrides", {}).items())
        parts += [
            f"## {name}",
            "",
            f"{st['about']}. Scene `{res['scene']}`"
            + (f" with {fixed}" if fixed else "")
            + f"; reference: {res['reference']} (measure `{res['measure']}`: {res.get('unit', '')}). "
            f"{len(res['runs'])} runs, {total:.0f} s in all"
            + (f", each on {threads} thread{'s' if threads > 1 else ''}." if (threads := res.get("machine", {}).get("threads")) else "."),
            "",
            f"![work-precision]({rel}/{name}/accuracy.png)",
            "",
            markdown_table(res),
            "",
            st.get("note", ""),
            "",
            "**Reading.** " + reading(res),
            "",
        ]
    if machine:
        parts.insert(4, f"Machine: {machine.get('cpus')} CPUs, {machine.get('platform')}, Python {machine.get('python')}.\n")
    text = "\n".join(parts)
    with open(path, "w") as fh:
        fh.write(text)
    return path


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print("usage: python -m afsi.accuracy STUDIES_FOLDER MARKDOWN_FILE", file=sys.stderr)
        sys.exit(2)
    print(write_markdown(sys.argv[1], sys.argv[2]))
