"""Rolled-equivalent unwrapping of a fused cloud by arc length about the finger's axis.

A fused finger spans more than the 170 degrees one orthographic view can show, so the paper's
arc-length integration is done in cylindrical coordinates (angle, height) instead of (x, y).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import PipelineError
from core.fusion import transforms
from core.fusion.cylinder import axis_frame
from core.fusion.ridges import fill_gaps
from core.image import DEFAULT_PPI, MM_PER_INCH, FingerImage, ImageModality
from core.pose import Pose
from core.visualize import _bilinear, _fill_nearest, equalize_grey, fill_holes, finger_mask, normalise_depth

#: Grid of the radius map the arc lengths are integrated on, mm (the shape, not the ridges).
_COARSE_MM = 0.2
#: Smoothing of the radius map before differentiation, mm.
_SMOOTH_MM = 0.6


@dataclass(frozen=True, eq=False)
class RolledImage:
    """The rolled-equivalent image of a cloud.

    Attributes
    ----------
    image : FingerImage, modality UNWRAPPED_3D, mask, position_map (H, W, 3) in the cloud's frame
        (mm, NaN outside), normal_map.
    frame : Pose, cloud frame -> axis frame (y along the finger, z toward the view).
    area_mm2 : finger area of the image (mask pixels times the pixel area), mm^2.
    pixel_of_point : (N,) int64 flat pixel of each input point (-1: not mapped).
    """

    image: FingerImage
    frame: Pose
    area_mm2: float
    pixel_of_point: np.ndarray


def rolled_unwrap(points: np.ndarray, normals: np.ndarray, depth: np.ndarray, view: Pose, *,
                  ppi: float = DEFAULT_PPI, frame: Pose | None = None, margin_px: int = 4) -> RolledImage:
    """Unwrap a (fused) finger cloud into one rolled-equivalent image.

    1. The finger's axis (:func:`core.fusion.cylinder.axis_frame`, seen from ``view``'s +z);
       cylindrical coordinates (angle phi, height y, radius r) of every point.
    2. The radius map r(phi, y) on a 0.2 mm grid, holes filled, smoothed (0.6 mm).
    3. Arc lengths from the centre (phi = 0, the view's side; the middle height), eqs. u_int and
       v_int in cylindrical form: ``u = integral sqrt(r^2 + r_phi^2) dphi`` along the angle,
       ``v = integral sqrt(1 + r_y^2) dy`` along the height.
    4. Every point is placed at its (u, v) and rasterised at ``ppi`` (mean local depth and 3D
       position per pixel, the visualisation's mask, hole filling and equalisation).

    Parameters
    ----------
    points, normals : (N, 3) mm and unit normals, in the cloud's frame; depth : (N,) local depth.
    view : Pose, cloud frame -> a frame whose +z faces the middle of the finger's pad (for a
        fused pair, the mosaic frame).
    ppi : output resolution.
    frame : the axis frame (cloud frame -> axis frame) to use instead of fitting one (to unwrap
        several clouds of one finger about the same axis).

    Returns
    -------
    RolledImage

    Raises
    ------
    PipelineError : the cloud is too small to unwrap.
    """
    if len(points) < 100:
        raise PipelineError(f"a rolled image needs a finger cloud, got {len(points)} points")
    if frame is None:
        frame = axis_frame(transforms.apply(view, points)) @ view
    q = transforms.apply(frame, points)
    phi = np.arctan2(q[:, 0], q[:, 2])
    r = np.hypot(q[:, 0], q[:, 2])
    y = q[:, 1]
    u, v = _arc_lengths(phi, y, r)
    pitch = MM_PER_INCH / ppi
    x0 = float(u.min()) - margin_px * pitch
    y0 = float(v.max()) + margin_px * pitch
    col = np.rint((u - x0) / pitch).astype(np.int64)
    row = np.rint((y0 - v) / pitch).astype(np.int64)
    w = int(col.max()) + margin_px + 1
    h = int(row.max()) + margin_px + 1
    if w * h > 6e7:
        raise PipelineError(f"the rolled image would be {w} x {h} pixels: check the cloud's units")
    flat = row * w + col
    cnt = np.bincount(flat, minlength=w * h).astype(np.float64)
    inv = 1.0 / np.maximum(cnt, 1.0)
    grey_pt = normalise_depth(depth)
    chans = (grey_pt, *(points[:, k] for k in range(3)), *(normals[:, k] for k in range(3)))
    stack = np.stack([np.bincount(flat, c, w * h) * inv for c in chans], axis=-1).reshape(h, w, 7)
    observed = (cnt > 0).reshape(h, w)
    mask = finger_mask(observed, close_px=max(1, int(round(0.3 / pitch))))
    stack = fill_holes(stack, observed, mask)
    stack[~mask] = np.nan
    nrm = stack[:, :, 4:7]
    nrm /= np.maximum(np.linalg.norm(np.nan_to_num(nrm), axis=2), 1e-12)[:, :, None]
    image = FingerImage(equalize_grey(stack[:, :, 0], mask), ppi=ppi, modality=ImageModality.UNWRAPPED_3D,
                        mask=mask, position_map=stack[:, :, 1:4].astype(np.float32),
                        normal_map=nrm.astype(np.float32))
    return RolledImage(image, frame, float(mask.sum()) * pitch * pitch, flat)


def _arc_lengths(phi: np.ndarray, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) arc-length coordinates (mm) of points given their cylindrical coordinates."""
    dphi = _COARSE_MM / max(float(np.median(r)), 1.0)
    p0, ytop = float(phi.min()), float(y.max())
    ci = (phi - p0) / dphi
    ri = (ytop - y) / _COARSE_MM
    w = int(ci.max()) + 2
    h = int(ri.max()) + 2
    flat = np.rint(ri).astype(np.int64) * w + np.rint(ci).astype(np.int64)
    cnt = np.bincount(flat, minlength=w * h)
    rmap = (np.bincount(flat, r, w * h) / np.maximum(cnt, 1)).reshape(h, w)
    known = (cnt > 0).reshape(h, w)
    rmap, region = fill_gaps(rmap, known, 1.5)
    rmap = np.where(region, rmap, np.nan)
    filled = _fill_nearest(rmap, np.isfinite(rmap))
    sigma = _SMOOTH_MM / _COARSE_MM
    rs = cv2.GaussianBlur(filled.astype(np.float32), (0, 0), sigma).astype(np.float64)
    r_phi = np.gradient(rs, dphi, axis=1)
    r_y = np.gradient(rs, _COARSE_MM, axis=0)                     # per row, y decreases
    du = np.sqrt(rs ** 2 + r_phi ** 2) * dphi                      # arc per column step
    dv = np.sqrt(1.0 + r_y ** 2) * _COARSE_MM                      # arc per row step
    cu = np.zeros((h, w))
    cu[:, 1:] = np.cumsum(0.5 * (du[:, 1:] + du[:, :-1]), axis=1)
    cv_ = np.zeros((h, w))
    cv_[1:] = np.cumsum(0.5 * (dv[1:] + dv[:-1]), axis=0)
    c_centre = int(np.clip(np.rint(-p0 / dphi), 0, w - 1))        # phi = 0: the view's side
    r_centre = h // 2
    umap = cu - cu[:, c_centre:c_centre + 1]
    vmap = -(cv_ - cv_[r_centre:r_centre + 1, :])                  # v grows toward the tip
    return _bilinear(umap, ci, ri), _bilinear(vmap, ci, ri)
