"""Timing helpers shared by the benchmark scripts (imported from their folder)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def best(f: Callable[[], Any], repeats: int) -> tuple[Any, float]:
    """``f()``'s result and its best wall time in seconds over ``repeats`` calls."""
    out, t = None, np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        t = min(t, time.perf_counter() - t0)
    return out, t
