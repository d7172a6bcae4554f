"""Garbage collection kept out of key presses: after each full collection the survivors are
frozen (``gc.freeze``), so the next full collection walks only what was made since.

Once a capture has loaded the quality and pipeline libraries the interpreter holds some
300,000 objects, and a full collection walks them all: 0.2-0.3 s of the UI's thread on this
2-core machine, the 99th percentile of ``benchmarks/tui_latency.py``. Frozen objects that
become cyclic garbage are kept until :func:`collect_all`, which the app calls where a pause
does not matter (the station opened, a session closed or finished).
"""
from __future__ import annotations

import gc

__all__ = ["install", "uninstall", "collect_all"]


def _freeze_after_full(phase: str, info: dict) -> None:
    if phase == "stop" and info.get("generation") == 2:
        gc.freeze()


def install() -> None:
    """Freeze the survivors of every full collection from now on (idempotent)."""
    if _freeze_after_full not in gc.callbacks:
        gc.callbacks.append(_freeze_after_full)


def uninstall() -> None:
    """Back to Python's own collection: everything frozen is collectable again."""
    if _freeze_after_full in gc.callbacks:
        gc.callbacks.remove(_freeze_after_full)
    gc.unfreeze()


def collect_all() -> None:
    """Collect everything, frozen objects included, and freeze the survivors (one pause of a
    full collection: call it between subjects, not while the operator works)."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()
