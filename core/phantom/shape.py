"""Gross shape of a phantom finger: elliptical cross-sections tapering to an ellipsoidal tip cap.

Per-kind size ranges (adult distal segments) and per-subject random variation, in the finger frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.finger import FingerKind

__all__ = ["FingerShape", "SHAPE_RANGES", "NEAR_CIRCULAR_RATIO", "sample_shape"]

#: Per-kind ranges (min, max) of the random shape parameters: maximum width (mm, at the base of
#: the modelled segment), thickness ratio b/a, length of the modelled distal segment (mm), taper
#: (fractional loss of half-width from the base to the start of the cap) and cap length as a
#: fraction of the width.
SHAPE_RANGES: dict[FingerKind, dict[str, tuple[float, float]]] = {
    FingerKind.THUMB: {"width_mm": (20.0, 23.0), "thickness_ratio": (0.74, 0.82),
                       "length_mm": (28.0, 32.0), "taper": (0.06, 0.14), "cap_fraction": (0.36, 0.44)},
    FingerKind.INDEX: {"width_mm": (15.0, 17.0), "thickness_ratio": (0.78, 0.86),
                       "length_mm": (25.0, 29.0), "taper": (0.06, 0.14), "cap_fraction": (0.40, 0.50)},
    FingerKind.MIDDLE: {"width_mm": (16.0, 18.0), "thickness_ratio": (0.78, 0.86),
                        "length_mm": (26.0, 30.0), "taper": (0.06, 0.14), "cap_fraction": (0.40, 0.50)},
    FingerKind.RING: {"width_mm": (14.0, 17.0), "thickness_ratio": (0.78, 0.86),
                      "length_mm": (25.0, 29.0), "taper": (0.06, 0.14), "cap_fraction": (0.40, 0.50)},
    FingerKind.LITTLE: {"width_mm": (13.0, 15.0), "thickness_ratio": (0.78, 0.86),
                        "length_mm": (24.0, 27.0), "taper": (0.06, 0.14), "cap_fraction": (0.40, 0.50)},
}

_EPS_T = 1e-12  # keeps the cap slope finite exactly at the apex


@dataclass(frozen=True)
class FingerShape:
    """Base (ridge-free) shape of the modelled distal finger segment, in the finger frame (mm).

    The finger axis is the y axis; the segment spans ``y_base <= y <= y_tip`` with the origin in
    its middle (``y_tip = length_mm / 2``). The cross-section at height y is the ellipse
    ``(x / a(y))^2 + (z / b(y))^2 = 1`` with ``b = thickness_ratio * a`` (constant ratio), the pad
    on the +z side. The half-width is a linear taper times an ellipsoidal cap factor::

        a(y) = a0 * (1 - taper * (y - y_base) / (y_cap - y_base)) * c(y),
        c(y) = sqrt(1 - ((y - y_cap) / cap_mm)^2) for y > y_cap, else 1,

    with ``y_cap = y_tip - cap_mm``; ``a`` and its slope are continuous and ``a(y_tip) = 0``
    (the apex, on the axis).

    Attributes
    ----------
    kind : FingerKind.
    width_mm : maximum width 2 * a0 (at the base of the segment), mm.
    thickness_ratio : b / a of every cross-section (pad-to-nail thickness over width).
    length_mm : length of the modelled segment from the base section to the apex, mm.
    taper : fractional loss of half-width from the base to the start of the cap.
    cap_mm : length of the rounded tip cap along the axis, mm.
    """

    kind: FingerKind
    width_mm: float
    thickness_ratio: float
    length_mm: float
    taper: float
    cap_mm: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", FingerKind(self.kind))
        for name in ("width_mm", "thickness_ratio", "length_mm", "cap_mm"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"FingerShape.{name} must be a positive number, got {value!r}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "taper", float(self.taper))
        if not 0.0 <= self.taper < 0.6:
            raise InputError(f"FingerShape.taper must be in [0, 0.6), got {self.taper}")
        if self.cap_mm >= 0.8 * self.length_mm:
            raise InputError(f"the tip cap ({self.cap_mm} mm) is too long for a {self.length_mm} mm segment")

    # -- axial geometry ------------------------------------------------------------------------
    @property
    def y_tip(self) -> float:
        """y of the apex, mm."""
        return 0.5 * self.length_mm

    @property
    def y_base(self) -> float:
        """y of the base section, mm."""
        return -0.5 * self.length_mm

    @property
    def y_cap(self) -> float:
        """y where the tip cap starts, mm."""
        return self.y_tip - self.cap_mm

    @property
    def a0(self) -> float:
        """Half-width at the base, mm."""
        return 0.5 * self.width_mm

    def _body(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        slope = -self.a0 * self.taper / (self.y_cap - self.y_base)
        return self.a0 + slope * (y - self.y_base), slope

    def half_width(self, y) -> np.ndarray:
        """a(y), mm, for y in [y_base, y_tip] (clipped outside); shape of ``y``."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        body, _ = self._body(y)
        t = np.clip((y - self.y_cap) / self.cap_mm, 0.0, 1.0)
        return body * np.sqrt(1.0 - t * t)

    def half_width_slope(self, y) -> np.ndarray:
        """da/dy (dimensionless), finite everywhere (very large just below the apex)."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        body, slope = self._body(y)
        t = np.clip((y - self.y_cap) / self.cap_mm, 0.0, 1.0 - _EPS_T)
        c = np.sqrt(1.0 - t * t)
        dc = -t / (self.cap_mm * c)
        return slope * c + body * dc

    def half_width_and_slope(self, y) -> tuple[np.ndarray, np.ndarray]:
        """(a(y), da/dy) in one pass (see :meth:`half_width`, :meth:`half_width_slope`)."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        body, slope = self._body(y)
        t = np.clip((y - self.y_cap) / self.cap_mm, 0.0, 1.0)
        c = np.sqrt(1.0 - t * t)
        tc = np.minimum(t, 1.0 - _EPS_T)
        dc = -tc / (self.cap_mm * np.sqrt(1.0 - tc * tc))
        return body * c, slope * c + body * dc

    def half_thickness(self, y) -> np.ndarray:
        """b(y) = thickness_ratio * a(y), mm."""
        return self.thickness_ratio * self.half_width(y)

    @property
    def taper_angle_rad(self) -> float:
        """Angle of the pad centre line to the axis along the tapered body, radians (> 0)."""
        return float(np.arctan(self.thickness_ratio * self.a0 * self.taper / (self.y_cap - self.y_base)))

    def to_dict(self) -> dict:
        """JSON-ready parameters."""
        return {"kind": self.kind.value, "width_mm": self.width_mm,
                "thickness_ratio": self.thickness_ratio, "length_mm": self.length_mm,
                "taper": self.taper, "cap_mm": self.cap_mm}


#: Thickness ratio b / a of the near-circular sections option (``sample_shape(...,
#: near_circular=True)``): the sections are almost circles, so their orientation (the roll) is
#: weakly defined.
NEAR_CIRCULAR_RATIO = (0.96, 1.0)


def sample_shape(kind: FingerKind | str, rng: np.random.Generator, *,
                 near_circular: bool = False) -> FingerShape:
    """Draw a random adult finger shape of the given kind.

    Parameters
    ----------
    kind : finger kind (``"thumb"``, ``"index"``, ...).
    rng : numpy Generator; the draw is deterministic given its state.
    near_circular : replace the thickness ratio by one drawn from :data:`NEAR_CIRCULAR_RATIO`
        (after the other draws, so the other parameters are those of the default draw).

    Returns
    -------
    FingerShape whose parameters lie in :data:`SHAPE_RANGES` for the kind. Width and length are
    positively correlated (a larger finger is larger in both), the others independent.
    """
    try:
        kind = FingerKind(kind)
    except ValueError as exc:
        raise InputError(f"unknown finger kind {kind!r}; use one of {[k.value for k in FingerKind]}") from exc
    ranges = SHAPE_RANGES[kind]
    size = rng.uniform(0.0, 1.0)                       # common "size" factor of the subject
    mix = lambda r, t: r[0] + (r[1] - r[0]) * float(np.clip(t, 0.0, 1.0))  # noqa: E731
    width = mix(ranges["width_mm"], 0.7 * size + 0.3 * rng.uniform())
    length = mix(ranges["length_mm"], 0.6 * size + 0.4 * rng.uniform())
    ratio = mix(ranges["thickness_ratio"], rng.uniform())
    taper = mix(ranges["taper"], rng.uniform())
    cap = width * mix(ranges["cap_fraction"], rng.uniform())
    if near_circular:
        ratio = mix(NEAR_CIRCULAR_RATIO, rng.uniform())
    return FingerShape(kind, width, ratio, length, taper, cap)
