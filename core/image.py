"""The FingerImage type: a grey fingerprint image with its resolution, modality and 3D maps.

Images rendered from 3D carry a per-pixel map back to 3D points (NaN where there is none).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from core.errors import ImageError

DEFAULT_PPI = 500.0
MM_PER_INCH = 25.4


class ImageModality(str, Enum):
    """What kind of image a FingerImage is; values are used in files and the database."""

    CONTACT = "contact"              # FTIR / optical contact impression (dark ridges)
    CONTACTLESS = "contactless"      # phone photo (or its preprocessed crop)
    VISUALISED_3D = "visualised-3d"  # orthographic local-depth image of a scan
    UNWRAPPED_3D = "unwrapped-3d"    # nonparametric (or pose-aware) unwrapping of a scan
    OTHER = "other"


@dataclass
class FingerImage:
    """A 2D grey image with resolution and optional maps.

    Attributes
    ----------
    pixels : (H, W) uint8.
    ppi : pixels per inch (500 by default).
    modality : ImageModality.
    mask : (H, W) bool foreground mask, or None (= everything).
    position_map : (H, W, 3) float32 3D point (mm) per pixel, NaN where none; images from 3D only.
    normal_map : (H, W, 3) float32 unit normal per pixel, NaN where none.
    """

    pixels: np.ndarray
    ppi: float = DEFAULT_PPI
    modality: ImageModality = ImageModality.OTHER
    mask: np.ndarray | None = None
    position_map: np.ndarray | None = None
    normal_map: np.ndarray | None = None

    def __post_init__(self) -> None:
        px = np.asarray(self.pixels)
        if px.ndim != 2:
            raise ImageError(f"a FingerImage is grey (H, W); got shape {px.shape}")
        if px.dtype != np.uint8:
            raise ImageError(f"a FingerImage holds uint8 pixels, got {px.dtype}")
        if px.size == 0:
            raise ImageError("the image has no pixels")
        if not (np.isfinite(self.ppi) and self.ppi > 0):
            raise ImageError(f"resolution must be a positive number of pixels per inch, got {self.ppi}")
        self.pixels = px
        self.ppi = float(self.ppi)
        self.modality = ImageModality(self.modality)
        if self.mask is not None:
            m = np.asarray(self.mask, dtype=bool)
            if m.shape != px.shape:
                raise ImageError(f"mask shape {m.shape} does not match image {px.shape}")
            self.mask = m
        for name in ("position_map", "normal_map"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.asarray(arr, dtype=np.float32)
                if arr.shape != px.shape + (3,):
                    raise ImageError(f"{name} shape {arr.shape} does not match image {px.shape} x 3")
                setattr(self, name, arr)

    @property
    def shape(self) -> tuple[int, int]:
        return self.pixels.shape  # type: ignore[return-value]

    @property
    def mm_per_pixel(self) -> float:
        return MM_PER_INCH / self.ppi

    @property
    def foreground(self) -> np.ndarray:
        """The mask, or an all-true mask when none is set."""
        return self.mask if self.mask is not None else np.ones(self.pixels.shape, bool)


def mm_to_pixels(mm, ppi: float = DEFAULT_PPI):
    """Millimetres to pixels at ``ppi``."""
    return np.asarray(mm) * ppi / MM_PER_INCH


def pixels_to_mm(px, ppi: float = DEFAULT_PPI):
    """Pixels at ``ppi`` to millimetres."""
    return np.asarray(px) * MM_PER_INCH / ppi


#: The smallest side of an image that can hold a fingerprint, inches (about 5 mm: a dozen ridges).
MIN_FINGERPRINT_INCH = 0.2


def too_small_for_a_fingerprint(width: int, height: int, ppi: float) -> str | None:
    """Why a ``width`` x ``height`` pixel image at ``ppi`` is too small to hold a fingerprint
    (a side under :data:`MIN_FINGERPRINT_INCH`), or None when it is not."""
    if min(width, height) >= MIN_FINGERPRINT_INCH * ppi:
        return None
    return (f"the image is {width} x {height} pixels at {ppi:g} ppi ({width / ppi:.2f} x "
            f"{height / ppi:.2f} inch); a fingerprint needs at least {MIN_FINGERPRINT_INCH:g} inch "
            f"({MIN_FINGERPRINT_INCH * ppi:.0f} pixels) each way. Check the file, or its "
            "resolution (--ppi)")
