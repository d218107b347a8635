"""The process' memory allocator and BLAS threads, set for time stepping.

A step allocates and frees arrays of tens of megabytes (a 64^3 Q2 velocity field is 51 MB), and
glibc serves blocks that large with fresh ``mmap`` pages, each of which costs a page fault (and
zeroing) when first touched: on the paper-scale ventricle (64^3 fluid cells) about 53,000 faults
and 0.47 s of system time a step, the same order as the fluid solve itself. :func:`keep_freed_memory`
makes the allocator serve large blocks from its heap and keep what is freed (``mallopt``), so each
step reuses the previous step's pages. Memory freed during a run is then returned to the system only
at exit (the peak use of a run is not changed).

The parallel work of a step is the core's (rayon's threads). numpy's BLAS keeps threads of its own,
which after a multithreaded product spin, waiting for the next one, and compete with the core's
threads for the cores. :func:`single_threaded_blas` (threadpoolctl) is the time loop's setting.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from typing import Any

__all__ = ["keep_freed_memory", "single_threaded_blas"]

# mallopt(3) parameters of glibc
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_done = False


def keep_freed_memory() -> bool:
    """Large blocks from the heap (``M_MMAP_THRESHOLD`` 1 GiB) and freed memory kept
    (``M_TRIM_THRESHOLD`` 2 GiB), once per process; False where the C library is not glibc or
    refuses (nothing changes then)."""
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(_M_MMAP_THRESHOLD, 1 << 30)) and bool(mallopt(_M_TRIM_THRESHOLD, (1 << 31) - 1))
    return _done


def single_threaded_blas() -> Any:
    """A context in which numpy's (and SciPy's) BLAS runs on one thread."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")
