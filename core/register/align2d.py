"""Final 2D rigid alignment of an unwrapped image to an impression, and the crop to its frame.

Exhaustive two-point RANSAC over matched minutiae, least-squares (Procrustes) refit, warp and crop.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class Rigid2D:
    """A rotation and translation of image pixels: ``dst = R src + t``.

    Attributes
    ----------
    rotation : (2, 2) float64 proper rotation.
    translation : (2,) float64, pixels.
    inliers : (N,) bool, pairs within the tolerance.
    errors_px : (N,) float64, error of every pair after the fit, pixels.
    rms_px : float, RMS error of the inliers, pixels (NaN without inliers).
    """

    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray
    errors_px: np.ndarray
    rms_px: float

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))

    @property
    def angle_deg(self) -> float:
        """Rotation angle in image pixel coordinates (y down), degrees."""
        return float(np.degrees(np.arctan2(self.rotation[1, 0], self.rotation[0, 0])))

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) pixels."""
        return np.asarray(xy, float) @ self.rotation.T + self.translation

    def matrix(self) -> np.ndarray:
        """The 2x3 affine matrix for ``cv2.warpAffine``."""
        return np.hstack([self.rotation, self.translation[:, None]])


def procrustes_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation (no scale, no reflection) taking src to dst.

    Returns
    -------
    rotation (2, 2), translation (2,).
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return rot, cd - rot @ cs


def fit_rigid(src: np.ndarray, dst: np.ndarray, tol_px: float) -> Rigid2D | None:
    """Rigid 2D alignment robust to wrong pairs.

    Every pair of pairs is a hypothesis (the rotation that turns one segment into the other, the
    translation that then matches their first points): all ``N (N - 1) / 2`` are scored at once
    by the number of pairs within ``tol_px`` (ties by the smaller sum of errors); the best
    inlier set is refitted by least squares (:func:`procrustes_2d`) and its inliers recounted.

    Parameters
    ----------
    src, dst : (N, 2) matched pixel positions (columns, rows) in the two images.
    tol_px : inlier tolerance, pixels.

    Returns
    -------
    Rigid2D, or None with fewer than 2 pairs.
    """
    src = np.asarray(src, float).reshape(-1, 2)
    dst = np.asarray(dst, float).reshape(-1, 2)
    if len(src) != len(dst):
        raise InputError(f"{len(src)} source points for {len(dst)} targets")
    n = len(src)
    if n < 2:
        return None
    i, j = np.triu_indices(n, 1)
    ds, dd = src[j] - src[i], dst[j] - dst[i]
    ang = np.arctan2(dd[:, 1], dd[:, 0]) - np.arctan2(ds[:, 1], ds[:, 0])
    c, s = np.cos(ang), np.sin(ang)
    rot = np.stack([np.stack([c, -s], axis=1), np.stack([s, c], axis=1)], axis=1)   # (H, 2, 2)
    t = dst[i] - np.einsum("hij,hj->hi", rot, src[i])
    err = np.linalg.norm(np.einsum("hij,nj->hni", rot, src) + t[:, None] - dst[None], axis=2)
    inl = err < tol_px
    score = inl.sum(axis=1) - 1e-3 * np.where(inl, err, tol_px).sum(axis=1) / tol_px
    best = inl[int(np.argmax(score))]
    for _ in range(2):                       # refit on the inliers, recount
        if best.sum() < 2:
            break
        r, tr = procrustes_2d(src[best], dst[best])
        e = np.linalg.norm(src @ r.T + tr - dst, axis=1)
        best = e < tol_px
    if best.sum() < 2:
        r, tr = rot[int(np.argmax(score))], t[int(np.argmax(score))]
        e = np.linalg.norm(src @ r.T + tr - dst, axis=1)
        best = e < tol_px
    rms = float(np.sqrt(np.mean(e[best] ** 2))) if best.any() else float("nan")
    return Rigid2D(r, tr, best, e, rms)


def warp_to_frame(pixels: np.ndarray, mask: np.ndarray, transform: Rigid2D,
                  shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Warp an image and its mask into another image's frame (bilinear; nearest for the mask).

    Returns
    -------
    pixels (H, W) uint8 (0 outside), mask (H, W) bool, for ``shape = (H, W)``.
    """
    m = transform.matrix().astype(np.float32)
    size = (int(shape[1]), int(shape[0]))
    out = cv2.warpAffine(np.asarray(pixels, np.uint8), m, size, flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # the mask is warped as a fraction and kept where fully inside (no smearing past its edge)
    frac = cv2.warpAffine(np.asarray(mask, np.float32), m, size, flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out, frac >= 0.999


def crop_region(mask: np.ndarray, margin_px: int) -> np.ndarray:
    """The impression's region grown by ``margin_px`` (elliptic structuring element)."""
    m = np.asarray(mask, np.uint8)
    if margin_px <= 0:
        return m > 0
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1, 2 * margin_px + 1))
    return cv2.dilate(m, k) > 0
