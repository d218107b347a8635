"""The process' memory allocator, set for time stepping.

A step allocates and frees arrays of tens of megabytes (a 64^3 Q2 velocity field is 51 MB), and
glibc serves blocks that large with fresh ``mmap`` pages, each of which costs a page fault (and
zeroing) when first touched: on the paper-scale ventricle (64^3 fluid cells) about 53,000 faults
and 0.47 s of system time a step, the same order as the fluid solve itself. :func:`keep_freed_memory`
makes the allocator serve large blocks from its heap and keep what is freed (``mallopt``), so each
step reuses the previous step's pages. Memory freed during a run is then returned to the system only
at exit (the peak use of a run is not changed).
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["keep_freed_memory"]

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
