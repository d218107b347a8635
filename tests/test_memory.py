"""The time loop's process settings: large arrays freed and allocated again reuse their pages, and
numpy's BLAS runs on one thread."""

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


def test_the_time_loop_setting_puts_numpy_blas_on_one_thread():
    import numpy as np
    from threadpoolctl import threadpool_info

    from afsi.run.memory import single_threaded_blas

    np.ones((4, 4)) @ np.ones((4, 4))  # BLAS loaded
    blas = [p for p in threadpool_info() if p["user_api"] == "blas"]
    assert blas, "threadpoolctl does not see numpy's BLAS"
    with single_threaded_blas():
        assert all(p["num_threads"] == 1 for p in threadpool_info() if p["user_api"] == "blas")
