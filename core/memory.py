"""Process-wide allocator settings: keep freed memory for reuse instead of returning it.

numpy's large temporaries (a few MB each, dozens per image) otherwise come from fresh pages
of the kernel every time; those page faults cost about a fifth of a fingerprint extraction.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

#: Blocks below this size come from the heap, where freed memory is reused (glibc's default
#: starts at 128 kB and only grows as mmap'ed blocks are freed, trimming the heap meanwhile).
MMAP_THRESHOLD_BYTES = 64 << 20
#: Free memory kept at the top of the heap before any is given back to the system.
TRIM_THRESHOLD_BYTES = 512 << 20
#: Extra memory asked for each time the heap grows.
TOP_PAD_BYTES = 64 << 20

_DONE = False


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to reuse freed memory for large arrays (once per process).

    The price is memory: a process keeps up to :data:`TRIM_THRESHOLD_BYTES` of freed heap
    instead of returning it. Elsewhere than on glibc (macOS, Windows, musl) nothing changes.

    Returns
    -------
    True when the settings are in force.
    """
    global _DONE
    if _DONE:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES),
        (_M_TOP_PAD, TOP_PAD_BYTES)))
    _DONE = ok
    return ok
