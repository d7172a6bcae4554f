"""Scripted faults of the device emulators: one kind at one position, with an optional parameter.

Each emulator subclasses :class:`ScriptedFault` with its own kinds and what ``at`` counts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar


@dataclass(frozen=True)
class ScriptedFault:
    """One scripted fault: ``kind`` strikes at the ``at``-th unit the emulator counts.

    Subclasses set ``KINDS`` (the kinds they know), ``FIRST`` (the smallest ``at``) and ``UNIT``
    (what ``at`` counts, for messages). ``param`` depends on the kind (a delay, a byte count).
    """

    kind: str
    at: int
    param: float | None = None

    KINDS: ClassVar[tuple[str, ...]] = ()
    FIRST: ClassVar[int] = 1
    UNIT: ClassVar[str] = "request"

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; use one of {', '.join(self.KINDS)}")
        if int(self.at) != self.at or self.at < self.FIRST:
            raise ValueError(f"fault {self.kind}: {self.UNIT} number must be an integer >= "
                             f"{self.FIRST}, got {self.at!r}")

    def __str__(self) -> str:
        return f"{self.kind}@{self.at}" + ("" if self.param is None else f":{self.param:g}")
