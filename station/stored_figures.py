"""Figures as the stages store them: JSON-safe and the same on every run of the same captures.

A resumed run must store what an uninterrupted one stores, so stored figures hold no times and
their floats are rounded to :data:`DECIMALS` decimals (the last bits of parallel sums vary)."""
from __future__ import annotations

import math
import numbers

__all__ = ["DECIMALS", "reproducible", "number"]

#: Decimals kept in stored figures (mm, degrees, scores, pixels).
DECIMALS = 9


def number(x) -> float | None:
    """``x`` as a float rounded to :data:`DECIMALS` decimals; None for None, NaN or infinity."""
    if x is None:
        return None
    x = float(x)
    return round(x, DECIMALS) if math.isfinite(x) else None


def reproducible(value):
    """JSON-ready ``value`` with every float rounded (NaN and infinity become None) and numpy
    scalars made Python numbers; dicts, lists and tuples (as lists) are copied."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return number(value)
    if isinstance(value, dict):
        return {k: reproducible(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [reproducible(v) for v in value]
    return value
