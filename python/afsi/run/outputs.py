"""The files of a run in its output folder: time series, probes, checkpoints, the summary.

:class:`Outputs` is called after every step (``outputs(sim)``); what it writes is in the scene's
``output`` table (frames or every, probe_every, checkpoint_every). Every MPI rank calls it alike
(the fluid fields and fluid probes are gathered for the files); rank 0 writes. The file formats
are :mod:`afsi.output`'s.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

__all__ = ["CHECKPOINT", "Outputs", "cost_table", "write_summary"]

CHECKPOINT = "checkpoint.npz"


class Outputs:
    """The files of ``sim``'s run in ``out``; ``resumed_from``: the step a resumed run starts at
    (its series go to new files, its probes append); ``title``: the probe plot's title. Their cost
    is booked as the ``output`` phase."""

    def __init__(self, sim, out: str, resumed_from: int | None = None, title: str | None = None) -> None:
        from afsi import output

        self.sim, self.out, self.title = sim, out, title
        root = sim.rank == 0
        o = sim.scene.get("output", {})
        total = sim.total_steps
        frames = o.get("frames", 20)
        self.every = o.get("every") or (max(total // frames, 1) if frames else 0)
        self.probe_every = o.get("probe_every", 1) if sim.probes or sim.forces else 0
        self.checkpoint_every = o.get("checkpoint_every") or max(total // 10, 1)
        suffix = "" if resumed_from is None else f"_from_{resumed_from}"
        series = root and bool(self.every)
        self.fluid = output.FluidWriter(os.path.join(out, f"fluid{suffix}.xdmf"), sim.fluid.spaces) if series and sim.fluid is not None else None
        # one solid series per body: solid.xdmf, or solid_NAME.xdmf for several (rows: its nodes)
        self.solids: list = []
        if series and sim.solid is not None:
            for name, mesh, rows in _bodies(sim.solid):
                tail = "" if name == "solid" else f"_{name}"
                self.solids.append((output.SolidWriter(os.path.join(out, f"solid{tail}{suffix}.xdmf"), mesh), rows))
        self.probes = None
        if self.probe_every and root:
            self.probes = output.ProbeCSV(os.path.join(out, "probes.csv"), sim.probe_columns, append=resumed_from is not None)
            if resumed_from is not None:
                self.probes.truncate_after(sim.time)
        if resumed_from is None:
            self.write(sim)

    @property
    def checkpoint(self) -> str:
        return os.path.join(self.out, CHECKPOINT)

    def __call__(self, sim) -> None:
        t0 = time.perf_counter()
        n = sim.step_count
        if self.every and (n % self.every == 0 or n == sim.total_steps):
            self.write(sim, probes=False)
        if self.probe_every and n % self.probe_every == 0:
            self._probe(sim)
        if n % self.checkpoint_every == 0 or n == sim.total_steps:
            sim.save(self.checkpoint)
        sim.timers["output"] += time.perf_counter() - t0

    def _probe(self, sim) -> None:
        values = sim.probe_values()  # every rank: fluid probes reduce over the ranks
        if self.probes is not None:
            self.probes.write(sim.time, values)

    def write(self, sim, probes: bool = True) -> None:
        """The fields now (and the probes, unless ``probes`` is false)."""
        if sim.fluid is not None and self.every:
            sp = sim.fluid.spaces
            u, p = sp.to_lattice(sim.fluid.u, root=0), sp.to_lattice(sim.fluid.p, "pressure", root=0)  # gathered to rank 0
            if self.fluid is not None:
                self.fluid.write(sim.time, u, p)
        if self.solids:
            u = sim.solid.u.reshape(-1, sim.solid.dim)
            for writer, rows in self.solids:
                writer.write(sim.time, u[rows])
        if probes and self.probe_every:
            self._probe(sim)

    def close(self) -> None:
        """Closes the files and draws the probe plot (rank 0)."""
        for w in (self.fluid, *(w for w, _ in self.solids), self.probes):
            if w is not None:
                w.close()
        if self.probes is not None:
            self.plot()
            self.plot_pv_loop()

    def plot(self) -> str | None:
        """``probes.png``: the probe curves with the scene's reference curves."""
        from afsi import output, references

        refs: dict[str, list] = {}
        for column, sources in self.sim.scene.get("reference", {}).items():
            for src in sources:
                if os.path.exists(references.path(src)):  # a reference that is not there is left out of the plot
                    refs.setdefault(column, []).append((os.path.basename(src), references.load(src)))
        if self.sim.forces:
            for column, lines in self.sim.forces.reference_lines(self.sim.scene["time"]["end"]).items():
                refs.setdefault(column, []).extend(lines)
        return output.plot_probes(os.path.join(self.out, "probes.csv"), os.path.join(self.out, "probes.png"), references=refs, title=self.title)

    def cavity_period(self) -> float | None:
        """The period of the scene's first cavity probe (None without one or a period)."""
        for kind, cavity, _ in self.sim.probes.values():
            if kind == "cavity":
                return cavity.period
        return None

    def plot_pv_loop(self) -> str | None:
        """``pv_loop.png`` when the probes have a cavity's volume and a fluid pressure."""
        from afsi import output

        return output.plot_pv_loop(os.path.join(self.out, "probes.csv"), os.path.join(self.out, "pv_loop.png"), self.cavity_period(), self.title)

    def cardiac(self) -> dict[str, Any] | None:
        """The cardiac cycle of the recorded cavity volume (:func:`afsi.output.cardiac_cycle`),
        or None without a cavity probe."""
        from afsi import output

        path = os.path.join(self.out, "probes.csv")
        if self.probes is None or not os.path.exists(path):
            return None
        columns, data = output.read_probes(path)
        cols = output.pv_columns(columns)
        if cols is None or data.shape[0] == 0:
            return None
        return output.cardiac_cycle(data[:, 0], data[:, 1 + columns.index(cols[0])], self.cavity_period())


def _bodies(solid) -> list:
    """``(name, mesh, rows)`` of each body of ``solid`` (one, ``solid``, for a plain solid)."""
    from afsi.bodies import Bodies

    if isinstance(solid, Bodies):
        return [(m.name, m.body.mesh, solid.slice(m.name)) for m in solid.members]
    return [("solid", solid.mesh, slice(None))]


def cost_table(summary: dict[str, Any]) -> str:
    """The per-phase cost of a run summary as a text table."""
    rows = [f"{'phase':16s} {'total [s]':>10s} {'ms/step':>9s} {'share':>7s}"]
    for k, v in summary.get("cost", {}).items():
        rows.append(f"{k:16s} {v['s']:10.2f} {v['ms_per_step']:9.3f} {100 * v['share']:6.1f}%")
    imp = summary.get("implicit_forces")
    if imp and imp["steps"]:
        line = f"implicit forces: {imp['fluid_responses'] / imp['steps']:.3g} fluid responses a step (at most {imp['largest']})"
        if imp["forming_exact_mobility"]:
            line += f", and {imp['forming_exact_mobility']} forming the markers' exact mobility"
        rows.append(line)
    return "\n".join(rows)


def write_summary(out: str, scene: dict[str, Any], summary: dict[str, Any]) -> None:
    """``summary.json``: the resolved scene and the run summary."""
    with open(os.path.join(out, "summary.json"), "w") as fh:
        json.dump({"scene": scene, "summary": summary}, fh, indent=2)
