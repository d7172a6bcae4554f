"""3D-guided unwrapping of a registered photo (paper: "Contactless-to-Contact Registration via 3D Bridging").

Every pixel of the 3D finger's unwrapped image is projected into the photo with the estimated
camera (visible surface only) and the photo is resampled there: a contact-compatible image.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.image import FingerImage, ImageModality
from core.minutiae.photo import normalise_contrast
from core.register.camera import Camera
from core.register.finger3d import Reference3D

#: A surface point is visible when its normal is within this angle of the direction to the
#: camera (the 3D visualisation keeps normals within 85 degrees; photos lose the ridges earlier).
MAX_VIEW_ANGLE_DEG = 75.0
#: Points farther than this behind the front-most surface seen through a photo pixel are hidden.
OCCLUSION_TOL_MM = 0.5


@dataclass(frozen=True, eq=False)
class BridgedImage:
    """The photo seen through the 3D finger: the unwrapped image's geometry, the photo's ridges.

    Attributes
    ----------
    image : FingerImage at the unwrapped image's ppi, modality CONTACTLESS, dark ridges, mask =
        visible surface inside the photo's finger, position_map and normal_map (cloud frame).
    photo_col, photo_row : (H, W) float32 photo pixel each bridged pixel samples (NaN where none).
    visible : (H, W) bool, surface facing the camera, unoccluded, inside the photo.
    polarity : +1 when the photo's ridges are bright (they correlate with the 3D relief), -1 else.
    correlation : correlation of the bridged ridges with the 3D image's over the mask (0 if none).
    """

    image: FingerImage
    photo_col: np.ndarray
    photo_row: np.ndarray
    visible: np.ndarray
    polarity: int
    correlation: float


def _upsample(values: np.ndarray, factor: int, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear upsampling of a map sampled at pixels ``factor * k`` (NaN where a neighbour is NaN)."""
    h, w = shape
    rows = np.arange(h, dtype=np.float32) / factor
    cols = np.arange(w, dtype=np.float32) / factor
    mx, my = np.meshgrid(cols, rows)
    return cv2.remap(values.astype(np.float32), mx, my, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))


def surface_to_photo(reference, camera: Camera, photo_size: tuple[int, int], *,
                     max_angle_deg: float = MAX_VIEW_ANGLE_DEG,
                     occlusion_tol_mm: float = OCCLUSION_TOL_MM,
                     subsample: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Photo pixel of every unwrapped pixel, and which of them the camera sees.

    Visible: inside the unwrapped mask, in front of the camera, normal within ``max_angle_deg``
    of the direction to the camera centre, inside the photo, and not behind a nearer surface
    (a z-buffer on a grid of 4 x 4 photo pixels, vectorised with ``np.minimum.at``). With
    ``subsample`` > 1 every subsample-th pixel is projected and the maps are interpolated.

    Returns
    -------
    col, row : (H, W) float32 photo pixels (NaN outside the mask).
    visible : (H, W) bool.
    """
    width, height = photo_size
    if subsample > 1:
        # the maps are smooth: project every subsample-th pixel and interpolate the rest
        sub = reference.subsampled(subsample)
        col_s, row_s, vis_s = surface_to_photo(sub, camera, photo_size, max_angle_deg=max_angle_deg,
                                               occlusion_tol_mm=occlusion_tol_mm, subsample=1)
        h, w = reference.mask.shape
        col = _upsample(col_s, subsample, (h, w))
        row = _upsample(row_s, subsample, (h, w))
        vis = cv2.resize(vis_s.astype(np.uint8), (vis_s.shape[1] * subsample, vis_s.shape[0] * subsample),
                         interpolation=cv2.INTER_NEAREST)[:h, :w] > 0
        vis &= reference.mask & np.isfinite(col) & np.isfinite(row)
        return col, row, vis
    mask = reference.mask
    pts = reference.position_map[mask].astype(np.float64)
    nrm = reference.normal_map[mask].astype(np.float64)
    px, depth = camera.project(pts)
    to_cam = camera.centre[None, :] - pts
    to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1, keepdims=True), 1e-12)
    facing = np.sum(nrm * to_cam, axis=1) >= np.cos(np.radians(max_angle_deg))
    ok = (depth > 0) & facing & np.all(np.isfinite(px), axis=1)
    ok &= (px[:, 0] >= 0) & (px[:, 0] <= width - 1) & (px[:, 1] >= 0) & (px[:, 1] <= height - 1)
    cell = 4
    gw, gh = width // cell + 1, height // cell + 1
    idx = np.flatnonzero(ok)
    flat = (px[idx, 1] // cell).astype(np.int64) * gw + (px[idx, 0] // cell).astype(np.int64)
    front = np.full(gw * gh, np.inf)
    np.minimum.at(front, flat, depth[idx])
    ok[idx] = depth[idx] <= front[flat] + occlusion_tol_mm
    h, w = mask.shape
    col = np.full((h, w), np.nan, np.float32)
    row = np.full((h, w), np.nan, np.float32)
    col[mask], row[mask] = px[:, 0], px[:, 1]
    visible = np.zeros((h, w), bool)
    visible[mask] = ok
    return col, row, visible


def bridge_photo(photo_grey: np.ndarray, photo_mask: np.ndarray | None, reference: Reference3D,
                 camera: Camera, *, photo_scale: float = 1.0, min_visible_px: int = 2000) -> BridgedImage | None:
    """Unwrap a registered photo onto the 3D finger (the paper's bridge).

    Parameters
    ----------
    photo_grey : (H, W) float32 photo grey (e.g. its ridge channel), full resolution.
    photo_mask : (H, W) bool, the finger in the photo (None: the whole photo).
    reference : the 3D finger the camera was estimated against.
    camera : the photo's Camera (cloud frame -> photo pixels).
    photo_scale : unwrapped pixels per photo pixel at the finger (the preprocessing's scale):
        the photo is low-passed by ``0.5 / photo_scale`` pixels before it is resampled.
    min_visible_px : fewer visible pixels than this gives None.

    Returns
    -------
    BridgedImage, or None when the camera sees too little of the finger.
    """
    height, width = photo_grey.shape
    col, row, visible = surface_to_photo(reference, camera, (width, height))
    if photo_mask is not None:
        c = np.clip(np.rint(np.nan_to_num(col)).astype(np.int64), 0, width - 1)
        r = np.clip(np.rint(np.nan_to_num(row)).astype(np.int64), 0, height - 1)
        visible &= photo_mask[r, c]
    if visible.sum() < min_visible_px:
        return None
    src = photo_grey.astype(np.float32)
    if photo_scale < 1.0:
        src = cv2.GaussianBlur(src, (0, 0), 0.5 / photo_scale)
    mx = np.where(visible, col, -10).astype(np.float32)
    my = np.where(visible, row, -10).astype(np.float32)
    sampled = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    norm = normalise_contrast(sampled, visible, reference.period_px)
    ref = normalise_contrast(reference.image.pixels.astype(np.float32), visible, reference.period_px)
    corr = float(np.mean(norm[visible] * ref[visible]) /
                 max(np.std(norm[visible]) * np.std(ref[visible]), 1e-9))
    polarity = 1 if corr >= 0 else -1
    pixels = np.clip(128.0 - polarity * 42.0 * norm, 0, 255).astype(np.uint8)
    pixels[~visible] = 255
    pos = np.where(visible[..., None], reference.position_map, np.nan).astype(np.float32)
    nrm = np.where(visible[..., None], reference.normal_map, np.nan).astype(np.float32)
    image = FingerImage(pixels, ppi=reference.image.ppi, modality=ImageModality.CONTACTLESS,
                        mask=visible, position_map=pos, normal_map=nrm)
    return BridgedImage(image, np.where(visible, col, np.nan).astype(np.float32),
                        np.where(visible, row, np.nan).astype(np.float32), visible, polarity, corr)
