"""Fusion error: mean absolute depth discrepancy of the two aligned scans in their overlap (paper:
"3D Fusion Accuracy"), after orthographic projection along the mosaic view.

Also the ridge agreement in the overlap (correlation of the two local-depth maps) used to accept a fit.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.fusion.projection import OrthoMaps
from core.fusion.ridges import RIDGE_SMOOTH_MM

#: Overlap pixels this close to the overlap's border are left out of the figures (a pixel there
#: holds a cloud's last, grazing samples).
DEFAULT_BORDER_PX = 2


@dataclass(frozen=True, eq=False)
class DepthDiscrepancy:
    """Per-pixel depth discrepancy of two projected clouds and its summary.

    Attributes
    ----------
    per_pixel : (H, W) float64, ``z_a - z_b`` at the pixel centres along the view, mm; NaN
        outside the (eroded) overlap.
    mean_abs_mm : mean of ``|z_a - z_b|`` over the overlap, mm (the paper's fusion error).
    median_abs_mm : its median, mm.
    pixels : number of overlap pixels measured.
    area_mm2 : their area, mm^2.
    ridge_correlation : Pearson correlation of the two clouds' mean local depth (ridge relief,
        smoothed by :data:`core.fusion.ridges.RIDGE_SMOOTH_MM` against pixel noise) over the same
        pixels: about 1 when the ridges coincide, about 0 for unrelated skin.
    """

    per_pixel: np.ndarray
    mean_abs_mm: float
    median_abs_mm: float
    pixels: int
    area_mm2: float
    ridge_correlation: float


def overlap_region(maps_a: OrthoMaps, maps_b: OrthoMaps, border_px: int = DEFAULT_BORDER_PX) -> np.ndarray:
    """(H, W) bool: pixels both clouds observe, eroded by ``border_px``."""
    both = (maps_a.observed & maps_b.observed).astype(np.uint8)
    if border_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * border_px + 1, 2 * border_px + 1))
        both = cv2.erode(both, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return both > 0


def depth_discrepancy(maps_a: OrthoMaps, maps_b: OrthoMaps,
                      border_px: int = DEFAULT_BORDER_PX) -> DepthDiscrepancy:
    """The fusion error of two aligned clouds projected on the same grid.

    Parameters
    ----------
    maps_a, maps_b : OrthoMaps of the two clouds (mosaic frame, same grid).
    border_px : erosion of the overlap before measuring.

    Returns
    -------
    DepthDiscrepancy (NaN figures when the overlap is empty).
    """
    region = overlap_region(maps_a, maps_b, border_px)
    diff = np.where(region, maps_a.z - maps_b.z, np.nan)
    vals = np.abs(diff[region])
    n = int(region.sum())
    corr = float("nan")
    if n >= 10:
        sigma = RIDGE_SMOOTH_MM / maps_a.grid.pitch_mm
        da, db = _smoothed(maps_a.depth, maps_a.observed, sigma)[region], _smoothed(maps_b.depth, maps_b.observed, sigma)[region]
        if da.std() > 0 and db.std() > 0:
            corr = float(np.corrcoef(da, db)[0, 1])
    mean = float(vals.mean()) if n else float("nan")
    med = float(np.median(vals)) if n else float("nan")
    return DepthDiscrepancy(diff, mean, med, n, n * maps_a.grid.pitch_mm ** 2, corr)


def _smoothed(values: np.ndarray, known: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian smoothing of a map over its known pixels (normalised convolution)."""
    w = cv2.GaussianBlur(known.astype(np.float32), (0, 0), sigma_px)
    x = cv2.GaussianBlur(np.where(known, np.nan_to_num(values), 0.0).astype(np.float32), (0, 0), sigma_px)
    return (x / np.maximum(w, 1e-6)).astype(np.float64)
