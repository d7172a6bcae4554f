"""Finger positions (ISO/IEC 19794-2 codes) and finger kinds.

The capture protocol visits fingers in finger-position order (1 = right thumb ... 10 = left little).
"""
from __future__ import annotations

from enum import Enum, IntEnum


class FingerKind(str, Enum):
    THUMB = "thumb"
    INDEX = "index"
    MIDDLE = "middle"
    RING = "ring"
    LITTLE = "little"


class FingerPosition(IntEnum):
    """ISO/IEC 19794-2 finger position codes (0 = unknown)."""

    UNKNOWN = 0
    RIGHT_THUMB = 1
    RIGHT_INDEX = 2
    RIGHT_MIDDLE = 3
    RIGHT_RING = 4
    RIGHT_LITTLE = 5
    LEFT_THUMB = 6
    LEFT_INDEX = 7
    LEFT_MIDDLE = 8
    LEFT_RING = 9
    LEFT_LITTLE = 10

    @property
    def kind(self) -> FingerKind | None:
        if self == FingerPosition.UNKNOWN:
            return None
        return list(FingerKind)[(int(self) - 1) % 5]

    @property
    def hand(self) -> str | None:
        if self == FingerPosition.UNKNOWN:
            return None
        return "right" if int(self) <= 5 else "left"

    @property
    def label(self) -> str:
        """Human-readable name, e.g. ``right index``."""
        if self == FingerPosition.UNKNOWN:
            return "unknown finger"
        return f"{self.hand} {self.kind.value}"

    @classmethod
    def for_kind(cls, kind: FingerKind | str, hand: str = "right") -> "FingerPosition":
        kind = FingerKind(kind)
        offset = 0 if hand == "right" else 5
        return cls(list(FingerKind).index(kind) + 1 + offset)


ALL_POSITIONS = [p for p in FingerPosition if p != FingerPosition.UNKNOWN]
