"""The Minutia type and vectorised minutia sets.

Coordinates are pixels with the origin at the top-left pixel centre, x to the right, y down.
Direction is in radians in [0, 2*pi), counter-clockwise from the +x axis *as the image is
displayed*: the unit vector is ``(cos d, -sin d)`` in (x, y) pixel coordinates, as ISO/IEC
19794-2 measures angles. It points away from the minutia along its ridge (ending) or along the
valley between the two branches (bifurcation).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

TWO_PI = 2.0 * np.pi


class MinutiaType(IntEnum):
    """Minutia types with the codes ISO/IEC 19794-2 uses."""

    OTHER = 0
    ENDING = 1
    BIFURCATION = 2


@dataclass(frozen=True)
class Minutia:
    """One minutia: x, y in pixels, direction in radians, type, quality 0-100 (ISO scale)."""

    x: float
    y: float
    direction: float
    type: MinutiaType = MinutiaType.ENDING
    quality: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", float(self.direction) % TWO_PI)
        object.__setattr__(self, "type", MinutiaType(self.type))
        object.__setattr__(self, "quality", int(np.clip(self.quality, 0, 100)))


def minutiae_to_array(minutiae) -> np.ndarray:
    """(N, 5) float64 array of x, y, direction, type, quality."""
    if len(minutiae) == 0:
        return np.zeros((0, 5))
    return np.array([[m.x, m.y, m.direction, int(m.type), m.quality] for m in minutiae], float)


def minutiae_from_array(arr: np.ndarray) -> list[Minutia]:
    """Inverse of :func:`minutiae_to_array`."""
    arr = np.asarray(arr, float).reshape(-1, 5)
    return [Minutia(x, y, d, MinutiaType(int(t)), int(q)) for x, y, d, t, q in arr]


def direction_vector(direction) -> np.ndarray:
    """Unit (x, y) pixel-coordinate vectors for directions in the module's convention."""
    d = np.asarray(direction, float)
    return np.stack([np.cos(d), -np.sin(d)], axis=-1)


def direction_from_vector(vx, vy) -> np.ndarray:
    """Direction in [0, 2*pi) of (x, y) pixel-coordinate vectors (y down)."""
    return np.mod(np.arctan2(-np.asarray(vy, float), np.asarray(vx, float)), TWO_PI)


def angle_difference(a, b) -> np.ndarray:
    """Smallest absolute difference of two angles in radians, in [0, pi]."""
    d = np.mod(np.asarray(a, float) - np.asarray(b, float) + np.pi, TWO_PI) - np.pi
    return np.abs(d)
