"""Orthographic projection of aligned clouds onto one grid (paper: "Seam-Aware Mosaicking", step 1).

The mosaic frame looks along the bisector of the two scanners' view directions; per pixel a cloud
gives its mean 3D position (moved to the pixel centre), mean local depth, a count and masks.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import binary_fill_holes

from core.errors import PipelineError
from core.fusion.ridges import fill_gaps
from core.pose import Pose

#: Points whose normal is farther than this from the view axis are left out of the maps (the
#: visibility limit of the visualisation, docs/pipeline/unwrap.md).
DEFAULT_MAX_ANGLE_DEG = 85.0
#: Largest grid the projection accepts (pixels): a finger at 0.1 mm is about 300 x 350.
_MAX_PIXELS = 2e7


def bisector_frame(right_to_left: Pose, centre: np.ndarray) -> Pose:
    """The mosaic frame: left scanner frame -> a frame whose +z is the bisector of both view axes.

    Each scanner looks along -z of its own frame, so the direction toward the left viewer is
    ``e_z`` and toward the right viewer ``R e_z`` (in the left frame). The new +z is their
    bisector, +x points from the left viewer's side to the right one's (``R e_z - e_z``), so the
    left scan lies at -x and the right scan at +x; +y = z x x (the finger's long axis, roughly).

    Parameters
    ----------
    right_to_left : Pose, right scanner frame -> left scanner frame (rigid).
    centre : (3,) point of the left frame put at the origin, mm.

    Returns
    -------
    Pose, left frame -> mosaic frame.
    """
    vl = np.array([0.0, 0.0, 1.0])
    vr = right_to_left.rotation @ vl
    ez = vl + vr
    if np.linalg.norm(ez) < 1e-6:
        raise PipelineError("the two scans look at the finger from opposite sides: no common view "
                            "direction for the mosaic")
    ez /= np.linalg.norm(ez)
    ex = vr - vl
    ex -= ez * (ex @ ez)
    if np.linalg.norm(ex) < 1e-9:           # the same view direction: any x across it
        ex = np.array([1.0, 0.0, 0.0]) - ez * ez[0]
    ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    rot = np.stack([ex, ey, ez])
    return Pose(rot, -rot @ np.asarray(centre, float))


@dataclass(frozen=True)
class Grid:
    """An orthographic pixel grid of the mosaic frame.

    Pixel ``(col, row)`` has its centre at ``x = x0 + col * pitch``, ``y = y0 - row * pitch``
    (the convention of core.visualize: rows go down while y goes up).

    Attributes
    ----------
    origin_mm : (2,) (x0, y0), mm.
    pitch_mm : pixel size, mm (the paper's projection grid size k).
    shape : (H, W).
    """

    origin_mm: tuple[float, float]
    pitch_mm: float
    shape: tuple[int, int]

    def pixel_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer (col, row) of the pixel containing each (N, 2 or 3) point."""
        col = np.rint((points[:, 0] - self.origin_mm[0]) / self.pitch_mm).astype(np.int64)
        row = np.rint((self.origin_mm[1] - points[:, 1]) / self.pitch_mm).astype(np.int64)
        return col, row

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) x and y of every pixel centre, mm."""
        h, w = self.shape
        x = self.origin_mm[0] + np.arange(w) * self.pitch_mm
        y = self.origin_mm[1] - np.arange(h) * self.pitch_mm
        return np.broadcast_to(x[None, :], (h, w)), np.broadcast_to(y[:, None], (h, w))


def shared_grid(point_sets, pitch_mm: float, margin_px: int = 3) -> Grid:
    """The smallest grid holding every (N, 3) point set (mosaic-frame x, y), with a margin.

    Raises
    ------
    PipelineError : the grid would be implausibly large (wrong units).
    """
    pts = [np.asarray(p)[:, :2] for p in point_sets if len(p)]
    if not pts:
        raise PipelineError("nothing to project: both clouds are empty in the mosaic view")
    lo = np.min([p.min(axis=0) for p in pts], axis=0)
    hi = np.max([p.max(axis=0) for p in pts], axis=0)
    x0 = float(lo[0]) - margin_px * pitch_mm
    y0 = float(hi[1]) + margin_px * pitch_mm
    w = int(np.ceil((hi[0] - x0) / pitch_mm)) + margin_px + 1
    h = int(np.ceil((y0 - lo[1]) / pitch_mm)) + margin_px + 1
    if w * h > _MAX_PIXELS:
        raise PipelineError(f"the mosaic grid would be {w} x {h} pixels ({w * pitch_mm:.0f} x "
                            f"{h * pitch_mm:.0f} mm): the clouds are not aligned or not in mm")
    return Grid((x0, y0), float(pitch_mm), (h, w))


@dataclass(frozen=True, eq=False)
class OrthoMaps:
    """One cloud projected onto a :class:`Grid` (the paper's ``pos`` map, visualisation and mask).

    Attributes
    ----------
    grid : Grid.
    position : (H, W, 3) float64, mosaic frame, mm: the pixel centre's (x, y) and the height z of
        a plane fitted to the pixel's points, evaluated at the centre (the mean position moved
        along the local surface to the centre, so that two clouds sampling the pixel at different
        places agree); NaN where the pixel has no point.
    depth : (H, W) float64, mean local depth (ridge relief signal) of the pixel's points, mm; NaN
        where empty.
    count : (H, W) int64, points per pixel.
    observed : (H, W) bool, pixels with at least one point, and one-pixel gaps between such
        pixels (their values are their neighbours' Gaussian-weighted mean).
    mask : (H, W) bool, the foreground: ``observed`` closed, enclosed holes filled, largest
        connected region (the mask whose outer boundary gives the seam endpoints).
    pixel : (N,) int64, flat pixel index of each input point, -1 for points left out (facing
        away from the view by more than the visibility limit).
    """

    grid: Grid
    position: np.ndarray
    depth: np.ndarray
    count: np.ndarray
    observed: np.ndarray
    mask: np.ndarray
    pixel: np.ndarray

    @property
    def covered(self) -> np.ndarray:
        """(H, W) bool, ``observed`` with one-pixel gaps of the sampling closed (holes stay)."""
        return _close(self.observed, 1)

    @property
    def z(self) -> np.ndarray:
        """(H, W) height toward the viewer at each pixel centre, mm (NaN where empty)."""
        return self.position[:, :, 2]


def project(points: np.ndarray, normals: np.ndarray, depth: np.ndarray, grid: Grid, *,
            max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG) -> OrthoMaps:
    """Project one cloud (already in the mosaic frame) onto ``grid``.

    Parameters
    ----------
    points : (N, 3) mosaic-frame points, mm.
    normals : (N, 3) unit outward normals in the mosaic frame.
    depth : (N,) local depth per point, mm (the ridge signal of core.visualize.local_depth).
    grid : Grid.
    max_angle_deg : visibility limit between a normal and the view axis (+z).

    Returns
    -------
    OrthoMaps
    """
    h, w = grid.shape
    col, row = grid.pixel_of(points)
    visible = (normals[:, 2] >= np.cos(np.radians(max_angle_deg))) & (col >= 0) & (col < w) \
        & (row >= 0) & (row < h)
    flat = np.where(visible, row * w + col, -1)
    sel = np.flatnonzero(visible)
    f = flat[sel]
    n_px = h * w
    cx, cy = grid.centres()
    dx = points[sel, 0] - cx.ravel()[f]
    dy = points[sel, 1] - cy.ravel()[f]
    z = points[sel, 2]
    cnt = np.bincount(f, minlength=n_px).astype(np.float64)
    inv = 1.0 / np.maximum(cnt, 1.0)
    zm = np.bincount(f, z, n_px) * inv
    zc = z - zm[f]                                   # heights about the pixel mean: well conditioned
    sums = [np.bincount(f, v, n_px) for v in (dx, dy, dx * dx, dx * dy, dy * dy, dx * zc, dy * zc)]
    sx, sy, sxx, sxy, syy, sxz, syz = sums
    z_centre = _plane_at_centre(cnt, sx, sy, sxx, sxy, syy, sxz, syz, grid.pitch_mm) + zm
    depth_mean = np.bincount(f, depth[sel], n_px) * inv
    known = (cnt > 0).reshape(h, w)
    # one-pixel gaps between samples (a sparse scan, or one seen obliquely) take their
    # neighbours' mean, so that two clouds' pixels overlap where their surfaces do
    gaps = _close(known, 1) & ~known
    values = np.stack([z_centre.reshape(h, w), depth_mean.reshape(h, w)], axis=-1)
    if gaps.any():
        filled, region = fill_gaps(values, known, 0.7, min_weight=0.05)
        values = np.where(gaps[..., None], filled, values)
        observed = known | (gaps & region)
    else:
        observed = known
    values[~observed] = np.nan
    position = np.stack([cx, cy, values[..., 0]], axis=-1)
    position[~observed] = np.nan
    return OrthoMaps(grid, position, values[..., 1], cnt.astype(np.int64).reshape(h, w), observed,
                     foreground_mask(observed), flat)


def _plane_at_centre(n, sx, sy, sxx, sxy, syy, sxz, syz, pitch) -> np.ndarray:
    """Per pixel, the value at the pixel centre (offset 0) of the least-squares plane
    ``z = a + b dx + c dy`` through the pixel's points (z about their mean), vectorised.

    Solves the 3x3 normal equations in closed form; a small ridge on the slopes (relative to the
    pixel size) makes pixels with fewer than three points, or collinear ones, fall back to the
    mean (a = 0).
    """
    eps = 1e-4 * pitch * pitch * np.maximum(n, 1.0)
    a11, a12, a13 = n, sx, sy
    a22, a23, a33 = sxx + eps, sxy, syy + eps
    b1, b2, b3 = np.zeros_like(n), sxz, syz          # sum of (z - mean) over the pixel is 0
    # Cramer's rule for a = first unknown
    det = (a11 * (a22 * a33 - a23 * a23) - a12 * (a12 * a33 - a23 * a13) + a13 * (a12 * a23 - a22 * a13))
    num = (b1 * (a22 * a33 - a23 * a23) - a12 * (b2 * a33 - a23 * b3) + a13 * (b2 * a23 - a22 * b3))
    ok = (n >= 3) & (np.abs(det) > 1e-30)
    return np.where(ok, num / np.where(ok, det, 1.0), 0.0)


def _close(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Morphological closing with a disc, padded so that the image border does not clip it."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    pad = radius_px + 1
    m = cv2.copyMakeBorder(mask.astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    return cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)[pad:-pad, pad:-pad] > 0


def foreground_mask(observed: np.ndarray, close_px: int = 2) -> np.ndarray:
    """The footprint of a projected cloud: closed, enclosed holes filled, largest 8-connected
    region kept. (H, W) bool -> (H, W) bool."""
    filled = binary_fill_holes(_close(observed, close_px))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(filled.astype(np.uint8), connectivity=8)
    if n <= 2:
        return filled
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
