"""Wording shared by the commands' output: counts with the right plural.

``count(1, "subject")`` is "1 subject", ``count(2, "subject")`` "2 subjects".
"""
from __future__ import annotations


def count(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` followed by ``noun`` (``plural``, default ``noun + "s"``, unless ``n`` is 1)."""
    return f"{n} {noun if n == 1 else (plural or noun + 's')}"
