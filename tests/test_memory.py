"""core.memory: freed memory is reused for large arrays instead of page-faulting afresh."""
from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# a 48 MB array: above glibc's largest automatic mmap threshold (32 MB), so by default it is
# mapped afresh and given back to the system when freed (its pages fault again next time)
_PROBE = """
import os, sys
import numpy as np
from core.memory import keep_freed_memory
if sys.argv[1] == "1":
    assert keep_freed_memory() and keep_freed_memory()   # once, and again: still in force
rss = lambda: int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
before = rss()
a = np.ones(6 << 20)
del a
print((rss() - before) >> 20)
"""


def _kept_mb(keep: bool) -> int:
    """MB still resident after a 48 MB array was freed."""
    out = subprocess.run([sys.executable, "-c", _PROBE, "1" if keep else "0"], cwd=REPO,
                         capture_output=True, text=True, check=True, timeout=120)
    return int(out.stdout.strip())


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt only")
def test_freed_large_arrays_stay_with_the_process_for_reuse():
    assert _kept_mb(False) < 8           # by default: given back at once
    assert _kept_mb(True) >= 40          # kept: the next array of that size reuses it
