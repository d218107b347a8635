"""The progress reporter: one status line on a stream, redrawn in place on a terminal.

:class:`Progress` is the one reporter of afsi: a run's steps (:class:`StepProgress`: simulated
time, step, ETA, cost per step, maximum velocity and CFL number) and a study's runs
(:mod:`afsi.accuracy`) both draw through it. On a terminal the line is redrawn at most every
``interval`` seconds; into a file or a pipe a new line is written at most every
``pipe_interval`` seconds. ``stream=None`` is silent (MPI ranks other than 0).
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

__all__ = ["Progress", "StepProgress", "duration"]


def duration(s: float) -> str:
    """Seconds as ``1h02m`` or ``3m07s`` (``?`` when unknown)."""
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """A status line with a bar over ``total`` units of work.

    :meth:`update` ``(done, text)`` draws ``prefix [bar] percent  ETA  text``; the ETA is the
    time per unit since the reporter started (or since ``start``, for a resumed run) times what is
    left."""

    def __init__(
        self, total: int, stream: Any = "stderr", interval: float = 0.5, pipe_interval: float = 30.0, width: int = 20, start: int = 0
    ) -> None:
        # (sys.stderr now, not at import: pytest swaps it)
        self.stream = sys.stderr if stream == "stderr" else stream
        self.total, self.width, self.start = max(int(total), 1), width, start
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = interval if self.tty else pipe_interval
        self.t0 = time.perf_counter()
        self.last = -math.inf

    def eta(self, done: int) -> float:
        """Seconds left, from the pace so far (``nan`` before the first unit)."""
        return self.per_unit(done) * (self.total - done)

    def per_unit(self, done: int) -> float:
        """Seconds per unit so far (``nan`` before the first unit)."""
        n = done - self.start
        return (time.perf_counter() - self.t0) / n if n > 0 else float("nan")

    def update(self, done: int, prefix: str, text: str = "", force: bool = False) -> None:
        if self.stream is None:
            return
        now = time.perf_counter()
        if not force and now - self.last < self.interval:
            return
        self.last = now
        frac = min(done / self.total, 1.0)
        filled = int(self.width * frac)
        bar = "#" * filled + "-" * (self.width - filled)
        line = f"{prefix} [{bar}] {100 * frac:5.1f}%  ETA {duration(self.eta(done))}  {text}".rstrip()
        print(("\r\x1b[2K" if self.tty else "") + line + ("" if self.tty else "\n"), end="", file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty and self.stream is not None:
            print(file=self.stream)


class StepProgress:
    """``progress(sim)`` after each step: one :class:`Progress` line over ``sim``'s steps (silent
    on MPI ranks other than 0); :meth:`close` draws the last line."""

    def __init__(self, sim: Any, stream: Any = "stderr") -> None:
        self.sim = sim
        self.bar = Progress(sim.total_steps, stream if sim.rank == 0 else None, start=sim.step_count)

    def __call__(self, sim: Any, force: bool = False) -> None:
        n, total, bar = sim.step_count, sim.total_steps, self.bar
        if sim.fluid is not None:
            prefix = f"t {sim.time:.5g}/{sim.scene['time']['end']:g}  step {n}/{total}"
            text = f"{1e3 * bar.per_unit(n):.1f} ms/step  max|u| {sim.max_velocity:.3g}  CFL {sim.cfl():.3f}"
        else:
            prefix, text = f"load step {n}/{total}", f"{bar.per_unit(n):.2f} s/step"
        bar.update(n, prefix, text, force)

    def close(self) -> None:
        self(self.sim, force=True)
        self.bar.close()
