"""The forces on a run's bodies, step by step: their time series (columns of ``probes.csv``) and
their summary (``summary.json``'s ``forces``).

A body reports its force when it is held or driven, or when its table has ``forces``
(``forces = {}`` is enough)::

    [solids.cylinder.forces]
    about = [0.2, 0.2]                                       # the moment's point
    coefficients = {density = 1.0, speed = 1.0, length = 0.1}  # drag and lift coefficients
    published = {drag_coefficient = [5.57, 5.59]}            # intervals the summary checks
    parts = ["cylinder", "flag"]                             # subdomains with forces of their own
    # with = ["flag"]                                        # or: other bodies counted in (not with parts)

The force is the fluid's on the body (:func:`afsi.bodies.hydrodynamic_force`: the negative of
what the body spreads into the fluid), recorded after every step. Its columns are
``NAME_fx``, ``NAME_fy`` (``NAME_fz``); with ``about`` the moment ``NAME_moment`` (2D, about the
out-of-plane axis) or ``NAME_mx``, ``NAME_my``, ``NAME_mz`` (3D); with ``coefficients`` the drag
and lift coefficients ``NAME_drag_coefficient`` and ``NAME_lift_coefficient``,
``C = 2 F / (rho U^2 L)`` of the force along x and along y (in 3D over the area ``L^2``); for a held
or driven body ``NAME_deviation`` and ``NAME_rms_deviation``, its nodes' largest and root mean
square distance from their targets. Each of ``parts`` (subdomains of the body's mesh) has the
force, moment and coefficients of its own, ``NAME_PART_fx`` and so on: the fluid's force on the
part, each node's force weighted by its share in the part (:func:`afsi.bodies.part_shares`; the
parts of a body that they cover add up to its force). With ``with`` (other bodies' names, not
with ``parts``) the force, moment and coefficients are of the body and those together (a flag
on a held cylinder: the force on the whole), its deviation the body's own. The summary holds
the last, minimum and maximum of each (the parts' under ``parts``), and the Strouhal number
``f L / U`` of a periodic lift (``f`` from the upward crossings of its mean over the run's second
half; None with fewer than three), and each published interval with the measured value and
whether it lies inside.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from afsi.bodies import Bodies, hydrodynamic_force, part_shares
from afsi.errors import SceneError

__all__ = ["PUBLISHED", "BodyForces", "frequency", "strouhal"]

PUBLISHED = {
    "drag_coefficient": "the last drag coefficient",
    "lift_coefficient": "the last lift coefficient",
    "max_drag_coefficient": "the largest drag coefficient over the run's second half",
    "max_lift_coefficient": "the largest lift coefficient over the run's second half",
    "strouhal": "the Strouhal number",
}
"""The values a scene's ``forces.published`` may give intervals for."""


def _positive(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (np.isfinite(v) and v > 0):
        raise SceneError(f"{key} must be a positive number, got {v!r}")
    return float(v)


class _Report:
    def __init__(self, name: str, key: str, rows: slice, spec: dict[str, Any], dim: int, hold, mesh, together: Any = None) -> None:
        self.name, self.rows, self.dim, self.hold = name, rows, dim, hold
        self.together = rows if together is None else together  # the rows of the force: the body's, and its "with"
        extra = set(spec) - {"about", "coefficients", "published", "parts", "with"}
        if extra:
            raise SceneError(f"{key}.forces: unknown key(s) {', '.join(sorted(extra))} (about, coefficients, published, parts, with)")
        self.about = None
        if "about" in spec:
            a = spec["about"]
            if (
                not isinstance(a, list)
                or len(a) != dim
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in a)
            ):
                raise SceneError(f"{key}.forces.about must be {dim} finite numbers (the moment's point), got {a!r}")
            self.about = np.asarray(a, dtype=float)
        self.scale = None
        if "coefficients" in spec:
            c = spec["coefficients"]
            if not isinstance(c, dict) or set(c) != {"density", "speed", "length"}:
                raise SceneError(f"{key}.forces.coefficients must be {{density = ..., speed = ..., length = ...}} (the reference values), got {c!r}")
            rho = _positive(c["density"], f"{key}.forces.coefficients.density")
            self.speed = _positive(c["speed"], f"{key}.forces.coefficients.speed")
            self.length = _positive(c["length"], f"{key}.forces.coefficients.length")
            self.scale = 2.0 / (rho * self.speed**2 * self.length ** (dim - 1))
        self.published: dict[str, tuple[float, float]] = {}
        for k, v in (spec.get("published") or {}).items():
            if k not in PUBLISHED:
                raise SceneError(f"{key}.forces.published: unknown value {k!r}; valid: {', '.join(PUBLISHED)}")
            if self.scale is None:
                raise SceneError(f"{key}.forces.published: the coefficients need {key}.forces.coefficients (density, speed, length)")
            if not isinstance(v, list) or len(v) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in v) or v[0] > v[1]:
                raise SceneError(f"{key}.forces.published.{k} must be an interval [low, high], got {v!r}")
            self.published[k] = (float(v[0]), float(v[1]))
        parts = spec.get("parts", [])
        if not isinstance(parts, list) or not all(isinstance(p, str) for p in parts) or len(set(parts)) != len(parts):
            raise SceneError(f"{key}.forces.parts must be a list of the body's subdomains (names, each once), got {parts!r}")
        for p in parts:
            if p not in mesh.subdomains:
                raise SceneError(f"{key}.forces.parts: unknown subdomain {p!r}; the mesh has {', '.join(sorted(mesh.subdomains))}")
        self.parts = [(p, part_shares(mesh, mesh.subdomains[p])) for p in parts]
        # (part or None, the column's name after the body's): the summary's keys
        axes = "xyz"[:dim]
        own = [f"f{a}" for a in axes]
        if self.about is not None:
            own += ["moment"] if dim == 2 else [f"m{a}" for a in axes]
        if self.scale is not None:
            own += ["drag_coefficient", "lift_coefficient"]
        self.keys: list[tuple[str | None, str]] = [(None, c) for c in own]
        if hold is not None:
            self.keys += [(None, "deviation"), (None, "rms_deviation")]
        self.keys += [(p, c) for p, _ in self.parts for c in own]
        self.columns = [f"{name}_{c}" if p is None else f"{name}_{p}_{c}" for p, c in self.keys]

    def _force(self, F: np.ndarray, X: np.ndarray) -> list[float]:
        force, moment = hydrodynamic_force(F, X, self.about)
        vals = list(force)
        if moment is not None:
            vals += list(moment)
        if self.scale is not None:
            vals += [self.scale * force[0], self.scale * force[1]]
        return vals

    def values(self, F: np.ndarray, X: np.ndarray, now: np.ndarray, t: float) -> list[float]:
        """The force ``F`` spread from ``X``; the deviation of the positions ``now`` at ``t``."""
        vals = self._force(F[self.together], X[self.together])
        if self.hold is not None:
            vals += [self.hold.deviation(now[self.rows], t), self.hold.rms_deviation(now[self.rows], t)]
        F, X = F[self.rows], X[self.rows]
        for _, share in self.parts:
            vals += self._force(share[:, None] * F, X)
        return [float(v) for v in vals]


class BodyForces:
    """The forces on the bodies of ``solid`` (a :class:`afsi.bodies.Bodies`; a plain solid with a
    ``forces`` table counts as one body, ``solid``) that report them, for ``scene``."""

    def __init__(self, scene: dict[str, Any], solid) -> None:
        from afsi.scene import body_tables

        self.reports: list[_Report] = []
        for key, sd in body_tables(scene):
            name = key.split(".", 1)[1] if "." in key else "solid"
            if isinstance(solid, Bodies):
                member = solid.by_name[name]
                rows, hold = solid.slice(name), member.hold
            else:
                rows, hold = slice(None), None
            if hold is None and "forces" not in sd:
                continue
            mesh = member.body.mesh if isinstance(solid, Bodies) else solid.mesh
            spec = dict(sd.get("forces") or {})
            together = None
            if "with" in spec:
                others = spec["with"]
                names = [m.name for m in solid.members] if isinstance(solid, Bodies) else []
                if not isinstance(others, list) or not others or not all(isinstance(o, str) for o in others):
                    raise SceneError(f"{key}.forces.with must be a list of other bodies' names, got {others!r}")
                unknown = [o for o in others if o not in names or o == name]
                if unknown:
                    rest = ", ".join(n for n in names if n != name)
                    raise SceneError(f"{key}.forces.with: {', '.join(unknown)} is not another body of the scene ({rest})")
                if spec.get("parts"):
                    raise SceneError(f"{key}.forces: with and parts do not go together (a part is of the body alone)")
                together = np.concatenate([np.arange(solid.n_nodes)[solid.slice(n)] for n in [name, *others]])
            self.reports.append(_Report(name, key, rows, spec, solid.dim, hold, mesh, together))
        self.columns = [c for r in self.reports for c in r.columns]
        twice = sorted({c for c in self.columns if self.columns.count(c) > 1})
        if twice:
            raise SceneError(f"forces: the column(s) {', '.join(twice)} would be written twice (rename a body or a part)")
        self.times: list[float] = []
        self.rows: list[list[float]] = []

    def __bool__(self) -> bool:
        return bool(self.reports)

    def record(self, t: float, fsi) -> None:
        """The forces of the step that ended at ``t`` (from ``fsi.spread``), and the deviations of
        the positions it ended at."""
        if fsi.spread is None:
            return
        F, X = fsi.spread
        now = np.asarray(fsi.X)
        self.times.append(float(t))
        self.rows.append([v for r in self.reports for v in r.values(F, X, now, t)])

    def series(self, count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The first ``count`` (default: all) recorded times ``(n,)`` and rows ``(n, columns)``:
        what a checkpoint keeps, so that a resumed run's summary covers the whole run."""
        n = len(self.rows) if count is None else int(count)
        return np.asarray(self.times[:n], dtype=float), np.asarray(self.rows[:n], dtype=float).reshape(n, len(self.columns))

    def load(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Replaces the record with a checkpoint's :meth:`series`."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(self.columns) or rows.shape[0] != np.size(times):
            raise SceneError(
                f"checkpoint: its force record has {rows.shape[-1] if rows.ndim == 2 else '?'} columns, this scene's "
                f"{len(self.columns)} ({', '.join(self.columns)}); resume with the same bodies and forces tables"
            )
        self.times = [float(t) for t in np.ravel(times)]
        self.rows = [list(r) for r in rows]

    def last(self) -> list[float]:
        """The last recorded values (NaN before the first step), in the order of :attr:`columns`."""
        return list(self.rows[-1]) if self.rows else [float("nan")] * len(self.columns)

    def reference_lines(self, end: float) -> dict[str, list]:
        """The published intervals as horizontal lines over ``[0, end]`` for the probe plot:
        column -> ``[(label, (2, 2) rows (t, value)), ...]``."""
        out: dict[str, list] = {}
        for r in self.reports:
            for k, (lo, hi) in r.published.items():
                column = {"drag_coefficient": "drag", "max_drag_coefficient": "drag", "lift_coefficient": "lift", "max_lift_coefficient": "lift"}.get(
                    k
                )
                if column is None:
                    continue
                col = f"{r.name}_{column}_coefficient"
                for label, v in ((f"{k} low", lo), (f"{k} high", hi)):
                    out.setdefault(col, []).append((f"published {label}", np.array([[0.0, v], [end, v]])))
        return out

    def summary(self) -> dict[str, Any]:
        """Per body: the last, minimum and maximum of each column, the Strouhal number (with
        coefficients) and the published intervals with the measured values."""
        if not self.rows:
            return {r.name: {} for r in self.reports}
        data = np.asarray(self.rows)
        t = np.asarray(self.times)
        second_half = t >= 0.5 * (t[0] + t[-1])
        out: dict[str, Any] = {}
        j = 0
        for r in self.reports:
            body: dict[str, Any] = {}
            cols = {}
            for part, short in r.keys:
                col = data[:, j]
                j += 1
                values = {"last": float(col[-1]), "min": float(col.min()), "max": float(col.max())}
                if part is None:
                    cols[short] = col
                    body[short] = values
                else:
                    body.setdefault("parts", {}).setdefault(part, {})[short] = values
            if r.scale is not None:
                lift = cols["lift_coefficient"]
                f = frequency(t[second_half], lift[second_half])
                body["lift_frequency"] = f
                body["strouhal"] = None if f is None else f * r.length / r.speed
                measured = {
                    "drag_coefficient": float(cols["drag_coefficient"][-1]),
                    "lift_coefficient": float(lift[-1]),
                    "max_drag_coefficient": float(cols["drag_coefficient"][second_half].max()),
                    "max_lift_coefficient": float(lift[second_half].max()),
                    "strouhal": body["strouhal"],
                }
                if r.published:
                    body["published"] = {
                        k: {
                            "interval": [lo, hi],
                            "measured": measured[k],
                            "inside": None if measured[k] is None else bool(lo <= measured[k] <= hi),
                            "relative_error": None if measured[k] is None else float(abs(measured[k] - 0.5 * (lo + hi)) / abs(0.5 * (lo + hi))),
                        }
                        for k, (lo, hi) in r.published.items()
                    }
            out[r.name] = body
        return out


def frequency(t: np.ndarray, y: np.ndarray) -> float | None:
    """The frequency of the periodic signal ``y(t)``: from its upward crossings of its mean
    (linearly interpolated), None with fewer than three. A crossing counts once the signal has
    been below the mean by a quarter of its standard deviation since the last one (a Schmitt
    trigger), so that noise on a slow signal does not count as crossings."""
    if t.size < 4:
        return None
    z = y - y.mean()
    low = -0.25 * float(z.std())
    armed, crossings = False, []
    for i in range(z.size - 1):
        armed = armed or z[i] < low
        if armed and z[i] < 0 <= z[i + 1]:
            crossings.append(i)
            armed = False
    up = np.asarray(crossings, dtype=int)
    if up.size < 3:
        return None
    tc = t[up] - z[up] * (t[up + 1] - t[up]) / (z[up + 1] - z[up])
    return float((up.size - 1) / (tc[-1] - tc[0]))


def strouhal(t: np.ndarray, lift: np.ndarray, length: float, speed: float) -> float | None:
    """``f L / U`` of the lift series (see :class:`BodyForces`), over all of it."""
    f = frequency(np.asarray(t, dtype=float), np.asarray(lift, dtype=float))
    return None if f is None else f * length / speed
