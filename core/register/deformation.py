"""Deformation fields between an unwrapped 3D image and a contact impression (paper: Fig. deformation).

Rigid part removed by least squares, the rest interpolated by a thin-plate spline from matched minutiae.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import Delaunay

from core.register.align2d import procrustes_2d

#: Smoothing of the thin-plate spline (RBFInterpolator's ``smoothing``): minutiae are located to
#: a pixel or two, so the spline need not pass through each of them exactly.
TPS_SMOOTHING = 1.0
#: Grid step of the field, pixels.
GRID_STEP_PX = 16
#: Fewer matched pairs than this give no field.
MIN_PAIRS = 5


@dataclass(frozen=True)
class DeformationField:
    """The non-rigid displacement taking an unwrapped image onto an impression.

    Attributes
    ----------
    grid_px : (G, 2) float64 grid nodes (col, row) in the impression, inside the hull of the
        matched minutiae and the impression's region.
    displacement_px : (G, 2) float64 displacement at the nodes after the rigid part, pixels.
    pairs_px : (N, 2, 2) the matched minutiae used: [:, 0] in the impression frame after the
        rigid alignment, [:, 1] in the impression.
    mean_mm : float, mean displacement magnitude over the nodes, mm (NaN without a field).
    pitch_mm : pixel size, mm.
    """

    grid_px: np.ndarray
    displacement_px: np.ndarray
    pairs_px: np.ndarray
    mean_mm: float
    pitch_mm: float


def empty_field(pitch_mm: float) -> DeformationField:
    """A field with no nodes (too few pairs); ``mean_mm`` is NaN."""
    return DeformationField(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)), float("nan"),
                            pitch_mm)


def deformation_field(src_px: np.ndarray, dst_px: np.ndarray, region: np.ndarray | None,
                      ppi: float = 500.0, step_px: int = GRID_STEP_PX) -> DeformationField:
    """Thin-plate-spline displacement field from matched minutiae (src image -> impression).

    Parameters
    ----------
    src_px : (N, 2) minutiae in the unwrapped image (col, row).
    dst_px : (N, 2) their mates in the impression.
    region : (H, W) bool impression region (grid nodes outside it are dropped), or None.
    ppi : resolution of both images.
    step_px : grid step, pixels.

    Returns
    -------
    DeformationField (empty, ``mean_mm`` NaN, with fewer than :data:`MIN_PAIRS` pairs).
    """
    pitch = 25.4 / float(ppi)
    src = np.asarray(src_px, float).reshape(-1, 2)
    dst = np.asarray(dst_px, float).reshape(-1, 2)
    if len(src) < MIN_PAIRS:
        return empty_field(pitch)
    rot, t = procrustes_2d(src, dst)
    moved = src @ rot.T + t
    disp = dst - moved
    try:
        hull = Delaunay(dst)
    except Exception:                        # collinear or repeated points: no area to fill
        return empty_field(pitch)
    lo, hi = np.floor(dst.min(axis=0)), np.ceil(dst.max(axis=0))
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1, step_px), np.arange(lo[1], hi[1] + 1, step_px))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    inside = hull.find_simplex(grid) >= 0
    if region is not None:
        c = np.clip(grid[:, 0].astype(int), 0, region.shape[1] - 1)
        r = np.clip(grid[:, 1].astype(int), 0, region.shape[0] - 1)
        inside &= region[r, c]
    grid = grid[inside]
    if len(grid) == 0:
        return empty_field(pitch)
    tps = RBFInterpolator(dst, disp, kernel="thin_plate_spline", smoothing=TPS_SMOOTHING)
    field = tps(grid)
    mean_mm = float(np.mean(np.linalg.norm(field, axis=1)) * pitch)
    return DeformationField(grid, field, np.stack([moved, dst], axis=1), mean_mm, pitch)


def draw_field(background: np.ndarray, field: DeformationField, gain: float = 4.0) -> np.ndarray:
    """A picture of a field: the impression faded, arrows ``gain`` times their length (red),
    the matched minutiae (green: impression, blue: aligned unwrapped image).

    Returns
    -------
    (H, W, 3) uint8 BGR image.
    """
    grey = np.asarray(background, np.uint8)
    img = cv2.cvtColor((128 + grey // 2).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for (x, y), (dx, dy) in zip(field.grid_px, field.displacement_px):   # one arrow per node
        cv2.arrowedLine(img, (int(round(x)), int(round(y))),
                        (int(round(x + gain * dx)), int(round(y + gain * dy))), (0, 0, 220), 1,
                        cv2.LINE_AA, tipLength=0.3)
    for a, b in field.pairs_px:
        cv2.circle(img, (int(round(b[0])), int(round(b[1]))), 3, (0, 160, 0), 1, cv2.LINE_AA)
        cv2.circle(img, (int(round(a[0])), int(round(a[1]))), 2, (200, 80, 0), -1, cv2.LINE_AA)
    return img
