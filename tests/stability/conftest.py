"""The stability suite's energy recorder (fixture ``stability_run``).

A case runs a built-in scene with overrides through :meth:`afsi.Simulation.run`, recording after
every step (and at t = 0) the time, the fluid's kinetic energy ``1/2 rho u . M u``, the solid's
stored (elastic) energy, their sum, the solid's volume (area in 2D) and ``max |u|``. The history
is written as CSV into ``$AFSI_STABILITY_OUT`` (when set; ``make stability`` sets it to
``stability-output``) or else the test's ``tmp_path``; its path is printed, and with
``$AFSI_STABILITY_OUT`` set the terminal summary lists every case with its measured margins.
A :class:`afsi.errors.SimulationError` (non-finite state, inverted element) fails the test
with its message, after the history so far is written.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import afsi
from afsi.errors import SimulationError
from afsi.solid import SolidError

COLUMNS = ("t", "step", "kinetic", "elastic", "total", "volume", "max_u")

_RESULTS: list[str] = []  # one line per case, for the terminal summary


class History:
    """The recorded history of one case; columns as arrays (``h["total"]``), the CSV's ``path``."""

    def __init__(self, sim, every: int = 1) -> None:
        self.sim, self.every = sim, max(int(every), 1)
        self.rows: list[tuple] = []
        self.path: Path | None = None

    def __call__(self, sim) -> None:  # progress(sim), after every step
        if sim.step_count % self.every == 0 or sim.step_count == sim.total_steps:
            self.record(sim)

    def record(self, sim) -> None:
        kin = sim.fluid.kinetic_energy()
        ela = vol = float("nan")
        if sim.solid is None:
            ela = 0.0
        else:
            try:
                ela, vol = sim.solid.energy(), sim.solid.volume()
            except SolidError:  # an inverted element: NaN here; the next step (if any) stops the run
                pass
        self.rows.append((sim.time, sim.step_count, kin, ela, kin + ela, vol, sim.fluid.spaces.max_abs(sim.fluid.u)))

    def __getitem__(self, column: str) -> np.ndarray:
        return np.array([r[COLUMNS.index(column)] for r in self.rows], dtype=float)

    def write(self, path: Path) -> None:
        self.path = path
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            w.writerows(self.rows)
        print(f"energy history: {path}")

    # -- the checks every case makes -----------------------------------------------------------

    def volume_drift(self) -> float:
        """``max_t |V(t) / V(0) - 1|`` (0 without a solid)."""
        v = self["volume"]
        return float(np.abs(v / v[0] - 1).max()) if np.isfinite(v[0]) else 0.0

    def check(self, energy_bound: float, volume_drift: float | None, what: str = "") -> dict[str, float]:
        """Asserts a finite history, ``total <= energy_bound`` throughout and (with a solid)
        ``|V/V0 - 1| <= volume_drift``; returns the margins (also listed in the summary)."""
        data = np.array(self.rows, dtype=float)
        if self.sim.solid is None:
            data = np.delete(data, COLUMNS.index("volume"), axis=1)
        where = f" (history: {self.path})"
        assert np.isfinite(data).all(), "non-finite energy, volume or velocity" + where
        total = self["total"]
        drift = self.volume_drift()
        out = {
            "max_total": float(total.max()),
            "energy_bound": float(energy_bound),
            "energy_ratio": float(total.max() / energy_bound),
            "volume_drift": drift,
            "drift_bound": float(volume_drift) if volume_drift is not None else float("nan"),
            "t_end": float(self["t"][-1]),
            "steps": int(self["step"][-1]),
        }
        line = (
            f"{self.path.stem if self.path else '?'}: t {out['t_end']:g} ({out['steps']} steps), max total energy {out['max_total']:.4g} "
            f"= {out['energy_ratio']:.3g} x bound {energy_bound:.4g}{' (' + what + ')' if what else ''}; volume drift {drift:.3g}"
            + (f" (bound {volume_drift:g})" if volume_drift is not None else "")
        )
        _RESULTS.append(line)
        print(line)
        imax = int(total.argmax())
        assert total.max() <= energy_bound, (
            f"total energy {total.max():.6g} at t = {self['t'][imax]:.6g} exceeds the bound "
            f"{energy_bound:.6g}{' (' + what + ')' if what else ''}" + where
        )
        if volume_drift is not None:
            assert drift <= volume_drift, f"solid volume drift {drift:.3g} exceeds {volume_drift:g}" + where
        return out


def _out_dir(tmp_path: Path) -> Path:
    out = os.environ.get("AFSI_STABILITY_OUT")
    if not out:
        return tmp_path
    p = Path(out)
    p.mkdir(parents=True, exist_ok=True)
    return p


@pytest.fixture
def stability_run(request, tmp_path):
    """``stability_run(scene, overrides, every=1) -> History``: runs the scene to its
    ``time.end`` recording the energies; a :class:`SimulationError` fails the test."""

    def run(scene: str, overrides: Mapping[str, Any] | None = None, every: int = 1) -> History:
        sim = afsi.Simulation.from_scene(scene, overrides)
        h = History(sim, every)
        h.record(sim)
        path = _out_dir(tmp_path) / (re.sub(r"[^\w.-]+", "_", request.node.name).strip("_") + ".csv")
        try:
            sim.run(progress=h)
        except SimulationError as e:
            h.write(path)
            pytest.fail(f"{scene} {dict(overrides or {})}: {e} (history: {path})", pytrace=False)
        h.write(path)
        return h

    return run


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if _RESULTS and os.environ.get("AFSI_STABILITY_OUT"):
        terminalreporter.section("stability margins")
        for line in _RESULTS:
            terminalreporter.write_line(line)
