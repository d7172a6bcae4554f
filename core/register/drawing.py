"""Pictures of a contactless registration: pairs and reprojections drawn on the photo.

Used by ``fpstation register-photo`` and the documentation's figures (RGB uint8 in, RGB uint8 out).
"""
from __future__ import annotations

import cv2
import numpy as np

from core.register.contactless import ContactlessRegistration
from core.register.finger3d import Reference3D

GREEN, RED, BLUE, YELLOW, MAGENTA = (40, 220, 40), (230, 40, 40), (40, 90, 255), (250, 220, 30), (230, 40, 230)


def _thick(shape) -> int:
    return max(1, int(round(max(shape[:2]) / 600)))


def draw_pairs(rgb: np.ndarray, reg: ContactlessRegistration) -> np.ndarray:
    """The photo with its minutiae (blue), the inlier photo minutiae (green) joined to the
    reprojections of their 3D minutiae (red) by yellow lines."""
    img = np.ascontiguousarray(rgb[..., :3]).copy()
    t = _thick(img.shape)
    for x, y in reg.photo_minutiae[:, :2]:
        cv2.circle(img, (int(round(x)), int(round(y))), 3 * t, BLUE, t)
    if reg.camera is not None and len(reg.pairs):
        proj, _ = reg.camera.project(reg.pairs_xyz)
        for (x, y), (px, py) in zip(reg.pairs_uv, proj):
            cv2.line(img, (int(round(x)), int(round(y))), (int(round(px)), int(round(py))), YELLOW, t)
            cv2.circle(img, (int(round(x)), int(round(y))), 4 * t, GREEN, t)
            cv2.drawMarker(img, (int(round(px)), int(round(py))), RED, cv2.MARKER_CROSS, 6 * t, t)
    return img


def draw_reprojection(rgb: np.ndarray, reg: ContactlessRegistration, reference: Reference3D,
                      true_px: np.ndarray | None = None) -> np.ndarray:
    """The photo with the 3D finger's outline as the camera sees it (magenta), its 3D minutiae
    reprojected (red crosses) and, when given, the true image positions (green circles)."""
    img = np.ascontiguousarray(rgb[..., :3]).copy()
    t = _thick(img.shape)
    if reg.camera is None:
        return img
    from core.register.bridge import surface_to_photo

    size = (img.shape[1], img.shape[0])
    col, row, visible = surface_to_photo(reference, reg.camera, size)
    foot = np.zeros(img.shape[:2], np.uint8)
    c = np.clip(np.rint(col[visible]).astype(np.int64), 0, size[0] - 1)
    r = np.clip(np.rint(row[visible]).astype(np.int64), 0, size[1] - 1)
    foot[r, c] = 255
    foot = cv2.morphologyEx(foot, cv2.MORPH_CLOSE, np.ones((5 * t, 5 * t), np.uint8))
    contours, _ = cv2.findContours(foot, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, contours, -1, MAGENTA, 2 * t)
    proj, depth = reg.camera.project(reference.points)
    to_cam = reg.camera.centre[None, :] - reference.points
    seen = (depth > 0) & (np.sum(reference.normals * to_cam, axis=1) > 0)
    if true_px is not None:
        for x, y in np.asarray(true_px, float):
            cv2.circle(img, (int(round(x)), int(round(y))), 6 * t, GREEN, t)
    for x, y in proj[seen]:
        if 0 <= x < size[0] and 0 <= y < size[1]:
            cv2.drawMarker(img, (int(round(x)), int(round(y))), RED, cv2.MARKER_CROSS, 8 * t, t)
    return img
