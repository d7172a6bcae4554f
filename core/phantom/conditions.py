"""Skin and sensor conditions of simulated FTIR contact impressions (dry, wet, low pressure, ...).

Skin-tied fields (ridge breaks, wet patches) and platen-fixed ones (smudges) per sequence; a realistic mix.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import cv2
import numpy as np
from scipy.special import ndtri

from core.errors import InputError

__all__ = ["ContactConditions", "ConditionFields", "PRESETS", "realistic_conditions",
           "conditions_from_name"]

#: Cell of the skin-tied fields, mm (a ridge period is 0.44-0.50 mm: breaks of pore size).
_SKIN_CELL_MM = 0.06
#: Skin-tied fields cover u in [-19.2, 19.2) mm and w in [0, 38.4) mm.
_SKIN_SIZE = (640, 640)


@dataclass(frozen=True)
class ContactConditions:
    """Conditions of the skin and the sensor during a contact capture; every 0 means "as by
    default" (the default impression, unchanged).

    Attributes
    ----------
    dryness : 0-1, dry skin: crests touch less (thinner, fainter ridges) and break into
        dashes where the skin's ridge tops do not touch (gaps of about 0.15 mm tied to the skin,
        up to 30 % of the ridge area at 1).
    wetness : 0-1, wet skin: moisture fills the valleys (ridges merge) in patches tied to the
        skin (up to half of it at 1), and ink spreads (wider ridges, more blur).
    pressure_scale : multiplies the pressure (below 1: low pressure, small, faint contact).
    smudges : number of latent smudges on the platen (dark, blotchy, fixed on the platen).
    smudge_strength : darkening of a smudge's core, grey levels.
    noise : extra sensor noise, grey levels (Gaussian, plus 1/4 of it as row-wise fixed pattern).
    illumination : 0-1, uneven illumination: extra tilt and vignetting of the prism's light
        (0.3 darkens a corner by about 30 %).
    contrast : 0-1, loss of contrast (ridges lighter, background darker).
    seed : seed of the conditions' own random fields (the default stream is not touched).
    """

    dryness: float = 0.0
    wetness: float = 0.0
    pressure_scale: float = 1.0
    smudges: int = 0
    smudge_strength: float = 60.0
    noise: float = 0.0
    illumination: float = 0.0
    contrast: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("dryness", "wetness", "illumination", "contrast"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise InputError(f"contact condition {name} must be in [0, 1], got {v!r}")
        if not (np.isfinite(self.pressure_scale) and 0.05 <= self.pressure_scale <= 5.0):
            raise InputError(f"pressure_scale must be in [0.05, 5], got {self.pressure_scale!r}")
        if int(self.smudges) != self.smudges or self.smudges < 0:
            raise InputError(f"smudges must be a non-negative integer, got {self.smudges!r}")
        if not (np.isfinite(self.noise) and self.noise >= 0 and self.smudge_strength >= 0):
            raise InputError("noise and smudge_strength must be non-negative")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: Single conditions at a clearly visible level (the realistic mix combines milder ones).
PRESETS = {
    "dry": ContactConditions(dryness=0.7),
    "wet": ContactConditions(wetness=0.7),
    "low-pressure": ContactConditions(pressure_scale=0.4),
    "smudged": ContactConditions(smudges=4),
    "noisy": ContactConditions(noise=14.0),
    "uneven": ContactConditions(illumination=0.6),
}


def realistic_conditions(rng: np.random.Generator) -> ContactConditions:
    """A random mix of conditions for one finger's session, drawn so that the frames' NFIQ 2
    median matches a real optical set (FVC2002 DB1_B; measured by benchmarks/contact_nfiq.py).

    Skin is dry (half of the sessions, dryness 0.4-1), wet (a quarter, 0.4-0.9) or normal;
    pressure 0.5-1.2 of normal; 0-3 smudges; extra noise 0-3 grey levels (afis's NFIQ 2 *rises*
    with noise on these frames, 66 -> 100 at 10 grey levels, so noise is kept low); illumination
    0.05-0.4; contrast loss 0.1-0.5.
    """
    skin = rng.random()
    dry = float(rng.uniform(0.4, 1.0)) if skin < 0.5 else 0.0
    wet = float(rng.uniform(0.4, 0.9)) if 0.5 <= skin < 0.75 else 0.0
    return ContactConditions(dryness=dry, wetness=wet,
                             pressure_scale=float(rng.uniform(0.5, 1.2)),
                             smudges=int(rng.integers(0, 4)),
                             smudge_strength=float(rng.uniform(30.0, 80.0)),
                             noise=float(rng.uniform(0.0, 3.0)),
                             illumination=float(rng.uniform(0.05, 0.4)),
                             contrast=float(rng.uniform(0.1, 0.5)),
                             seed=int(rng.integers(0, 2 ** 31)))


def conditions_from_name(name: str, rng: np.random.Generator | None = None) -> ContactConditions:
    """A preset by name, or ``"realistic"`` (drawn with ``rng``)."""
    if name == "realistic":
        return realistic_conditions(rng if rng is not None else np.random.default_rng(0))
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown contact condition {name!r}; use one of "
                         f"{sorted(PRESETS) + ['realistic']}") from None


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """Gaussian-smoothed white noise scaled to zero mean and unit standard deviation."""
    f = cv2.GaussianBlur(rng.normal(0.0, 1.0, shape).astype(np.float32), (0, 0), sigma)
    return (f - f.mean()) / max(float(f.std()), 1e-6)


class ConditionFields:
    """The random fields of one sequence's conditions: drawn once, used for every frame.

    Parameters
    ----------
    conditions : ContactConditions.
    size_px : (H, W) of the platen image.
    """

    def __init__(self, conditions: ContactConditions, size_px: tuple[int, int]) -> None:
        c = self.conditions = conditions
        rng = np.random.default_rng(c.seed)
        # skin-tied: ridge breaks (pore-size, about 0.1-0.2 mm) and wet patches (2-4 mm)
        self.breaks = _smooth_noise(rng, _SKIN_SIZE, 2.5)
        self.wet = _smooth_noise(rng, _SKIN_SIZE, 25.0)
        h, w = size_px
        # platen-fixed: smudges (blotchy ellipses) and fixed-pattern row noise
        smudge = np.zeros((h, w), np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        for _ in range(int(c.smudges)):      # a handful of smudges
            cx, cy = rng.uniform(0.15 * w, 0.85 * w), rng.uniform(0.15 * h, 0.85 * h)
            a, b = rng.uniform(30, 110), rng.uniform(20, 80)
            th = rng.uniform(0, np.pi)
            dx, dy = xx - cx, yy - cy
            r2 = ((dx * np.cos(th) + dy * np.sin(th)) / a) ** 2 + ((-dx * np.sin(th) + dy * np.cos(th)) / b) ** 2
            smudge += np.exp(-r2).astype(np.float32)
        texture = 0.6 + 0.4 * np.clip(_smooth_noise(rng, (h, w), 3.0), -2.5, 2.5) / 2.5
        self.smudge = (c.smudge_strength * np.clip(smudge, 0.0, 1.5) * texture).astype(np.float32)
        self.rows = rng.normal(0.0, 1.0, (h, 1)).astype(np.float32)
        ty, tx = rng.uniform(-1.0, 1.0, 2)
        yn, xn = np.meshgrid(np.linspace(-1, 1, h, dtype=np.float32),
                             np.linspace(-1, 1, w, dtype=np.float32), indexing="ij")
        self.light = (1.0 - c.illumination * (0.5 * (1 + tx * xn + ty * yn) * 0.6
                                              + 0.4 * (xn * xn + yn * yn) / 2)).astype(np.float32)
        self.noise_rng = np.random.default_rng(rng.integers(0, 2 ** 63))

    def _skin(self, field: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        col = np.clip(np.rint((u + 0.5 * _SKIN_SIZE[1] * _SKIN_CELL_MM) / _SKIN_CELL_MM), 0, _SKIN_SIZE[1] - 1)
        row = np.clip(np.rint(w / _SKIN_CELL_MM), 0, _SKIN_SIZE[0] - 1)
        return field[row.astype(np.int64), col.astype(np.int64)]

    def threshold_shift(self) -> float:
        """Change of the ridge-profile threshold: dry skin touches with thinner crests, wet
        skin with wider ones."""
        c = self.conditions
        return 0.14 * c.dryness - 0.22 * c.wetness

    def ink(self, ink: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Ink (0-1) of contact pixels at skin points (u, w) mm under the skin conditions."""
        c = self.conditions
        out = ink
        if c.dryness > 0:
            # ridge tops that do not touch: gaps (up to 30 % of the skin at dryness 1) where the
            # skin's break field is lowest; what touches prints fainter
            thr = float(ndtri(0.3 * c.dryness))
            gap = np.clip((self._skin(self.breaks, u, w) - thr) / 0.35, 0.0, 1.0)
            out = out * gap * (1.0 - 0.3 * c.dryness)
        if c.wetness > 0:
            # valleys fill with moisture in patches (up to half of the skin at wetness 1)
            thr = float(ndtri(1.0 - 0.5 * c.wetness))
            patch = np.clip((self._skin(self.wet, u, w) - thr) / 0.5, 0.0, 1.0)
            out = out + (1.0 - out) * 0.65 * patch
        return out

    def blur_gain(self) -> float:
        """Extra blur (pixels) of spreading moisture."""
        return 0.9 * self.conditions.wetness

    def image(self, img: np.ndarray, background: float, ridge: float) -> np.ndarray:
        """Sensor-side conditions on the float image before noise: smudges, contrast, light."""
        c = self.conditions
        out = img
        if c.smudges:
            out = out - self.smudge
        if c.contrast > 0:
            mid = 0.5 * (background + ridge)
            out = mid + (out - mid) * (1.0 - 0.6 * c.contrast)
        if c.illumination > 0:
            out = out * self.light
        return out

    def add_noise(self, img: np.ndarray) -> np.ndarray:
        """Extra sensor noise (Gaussian plus row-wise fixed pattern)."""
        c = self.conditions
        if c.noise <= 0:
            return img
        return (img + np.float32(c.noise) * self.noise_rng.standard_normal(img.shape, dtype=np.float32)
                + np.float32(0.25 * c.noise) * self.rows)
