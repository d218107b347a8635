"""The run layer: a scene's simulation, its time loop, guards, checkpoints, outputs and progress.

* :class:`Simulation` (:mod:`afsi.run.simulation`): the parts a scene calls for, built through the
  registries (:mod:`afsi.run.build`), the time loop, state and checkpoints, the plan, the summary;
* :class:`Run`: a simulation with its output folder, what ``afsi run`` does, for a library user::

      from afsi.run import Run
      summary = Run.start("valve2d", {"fluid.cells": [64, 16]}, out="valve-64x16").execute()
      Run.resume("valve-64x16", {"time.end": 4.0}).execute()

* :mod:`afsi.run.guards` (time-step limits before a run), :mod:`afsi.run.outputs` (the files),
  :mod:`afsi.run.progress` (the status line).

The command line (:mod:`afsi.cli`) is argument parsing over this layer.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from afsi import pictures
from afsi.errors import SceneError, SimulationError
from afsi.run.outputs import CHECKPOINT, Outputs, cost_table, write_summary
from afsi.run.progress import Progress, StepProgress
from afsi.run.simulation import Simulation

__all__ = ["CHECKPOINT", "Outputs", "Progress", "Run", "Simulation", "StepProgress", "cost_table"]


def _simulation(scene: str, overrides: Mapping[str, Any]) -> Simulation:
    """The simulation of a scene; what its builders refuse (a ValueError) is a scene error, one line."""
    try:
        return Simulation.from_scene(scene, overrides)
    except SceneError:
        raise
    except ValueError as e:
        raise SceneError(f"{scene}: {e}") from None


class Run:
    """A :class:`Simulation` with its output folder ``out`` (None: no files). Build one with
    :meth:`start` or :meth:`resume`; :meth:`execute` runs it to ``time.end``. Messages (the
    guards' warnings, the progress line) go to ``stream`` on MPI rank 0."""

    def __init__(
        self, sim: Simulation, out: str | None = None, resumed_from: int | None = None, title: str | None = None, stream: Any = "stderr"
    ) -> None:
        self.sim, self.out, self.resumed_from, self.title = sim, out, resumed_from, title
        self.stream = sys.stderr if stream == "stderr" else stream
        notes: list[str] = []
        self.pictures = pictures.scene_pictures(sim.scene, notes)  # output.pictures: checked before the run
        for line in notes:
            self._say(f"afsi: warning: {line}")
        self.picture_files: list[str] = []

    @classmethod
    def start(
        cls, scene: str, overrides: Mapping[str, Any] | None = None, out: str | None = None, force: bool = False, stream: Any = "stderr"
    ) -> Run:
        """A new run of ``scene`` (a built-in name or a TOML file). An ``out`` that is a file, or
        a folder that is not empty (unless ``force``), is refused before anything is built."""
        if out and os.path.exists(out) and not os.path.isdir(out):
            raise SceneError(f"--out {out} is a file, not a folder; name a new folder")
        if out and os.path.isdir(out) and os.listdir(out) and not force:
            raise SceneError(f"output folder {out} exists and is not empty; use --force to overwrite it")
        title = os.path.basename(scene).removesuffix(".toml")
        return cls(_simulation(scene, dict(overrides or {})), out, None, title, stream)

    @classmethod
    def resume(cls, out: str, overrides: Mapping[str, Any] | None = None, stream: Any = "stderr") -> Run:
        """The run in ``out`` (a finished or failed run's folder) from its last checkpoint;
        ``overrides`` may change e.g. ``time.end`` or, after a failure, ``time.dt``."""
        scene_file, ckpt = os.path.join(out, "scene.toml"), os.path.join(out, CHECKPOINT)
        if not (os.path.exists(scene_file) and os.path.exists(ckpt)):
            raise SceneError(f"--resume {out}: no scene.toml and {CHECKPOINT} there (is it the --out of an afsi run?)")
        sim = _simulation(scene_file, dict(overrides or {}))
        try:
            with np.load(ckpt) as data:
                sim.restore({k: data[k] for k in data.files})
        except (OSError, ValueError, KeyError) as e:  # not an .npz, truncated, or keys missing
            raise SceneError(f"--resume {out}: cannot read {ckpt}: {e}") from None
        run = cls(sim, out, sim.step_count, os.path.basename(out.rstrip("/")), stream)
        run._say(f"afsi: resuming {out} at step {sim.step_count} (t = {sim.time:.6g})")
        return run

    def _say(self, line: str) -> None:
        if self.sim.rank == 0 and self.stream is not None:
            print(line, file=self.stream)

    def plan(self) -> list[str]:
        """What will run (every rank computes it: the time-step estimate reduces over the ranks)."""
        return self.sim.plan()

    def _prepare_folder(self) -> None:
        sim, out = self.sim, self.out
        assert out is not None  # (called when the run has a folder)
        if self.resumed_from is None:
            if sim.comm is not None:
                sim.comm.barrier()  # every rank has looked before rank 0 writes
            if sim.rank == 0:
                os.makedirs(out, exist_ok=True)
        if sim.rank == 0:
            from afsi.scene import scene_toml

            with open(os.path.join(out, "scene.toml"), "w") as fh:
                fh.write(scene_toml(sim.scene))
        if sim.comm is not None:
            sim.comm.barrier()

    def execute(self, progress: bool = True) -> dict[str, Any]:
        """Runs to ``time.end`` and returns the summary (also written to ``summary.json``). The
        guards run first (a refused time step raises before anything is written); a run that
        cannot go on raises :class:`SimulationError`, with its last good state saved as the
        checkpoint when there is an output folder."""
        sim, out = self.sim, self.out
        for line in sim.check():  # the time-step guards, before anything is written
            self._say(f"afsi: {line}")
        if out:
            self._prepare_folder()
        outputs = Outputs(sim, out, self.resumed_from, self.title) if out else None
        bar = StepProgress(sim, self.stream if progress else None)

        def each_step(s: Simulation) -> None:
            if outputs is not None:
                outputs(s)
            bar(s)

        try:
            sim.run(progress=each_step)
        except SimulationError as e:
            bar.close()
            if outputs is not None:
                outputs.close()
                if sim.last_good is not None:
                    sim.save(outputs.checkpoint, sim.last_good)
                    raise SimulationError(
                        f"{e}. The last good state (step {sim.last_good['step']}) is in {outputs.checkpoint}: "
                        f"afsi run --resume {out} --set time.dt=..."
                    ) from None
            raise
        bar.close()
        if outputs is not None:
            t0 = time.perf_counter()
            outputs.close()
            if self.pictures is not None and sim.rank == 0 and out:  # drawn from the files just closed
                self.picture_files = pictures.pictures(out, **self.pictures)
                self._say(f"afsi: pictures: {', '.join(os.path.basename(p) for p in self.picture_files)}")
            sim.timers["output"] += time.perf_counter() - t0
        summary = sim.summary()
        if outputs is not None and sim.rank == 0:
            cardiac = outputs.cardiac()
            if cardiac is not None:
                summary["cardiac"] = cardiac
        if out and sim.rank == 0:
            write_summary(out, sim.scene, summary)
        return summary
