"""The allocator setting of the run layer: large arrays freed and allocated again reuse their pages."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

# Page faults of ten rounds of a step-like pattern of 40 MB temporaries (above glibc's largest
# default mmap threshold, 32 MB), after two rounds of warm-up.
_ROUNDS = """
import resource, sys
import numpy as np
if sys.argv[1] == "set":
    from afsi.run.memory import keep_freed_memory
    assert keep_freed_memory()
n = 5 << 20
for _ in range(2):
    a = np.ones(n); b = a * 2.0; del a, b
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    a = np.ones(n); b = a * 2.0; c = b + a; del a, b, c
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


def _faults(mode: str) -> int:
    return int(subprocess.run([sys.executable, "-c", _ROUNDS, mode], check=True, capture_output=True, text=True).stdout)


@pytest.mark.skipif(platform.system() != "Linux", reason="glibc's mallopt")
def test_freed_large_arrays_are_reused_without_page_faults():
    default, kept = _faults("default"), _faults("set")
    assert kept * 5 < default, (kept, default)
