"""Foreground segmentation of a fingerprint image: where there are ridges.

Local grey-level standard deviation over a block, a threshold relative to the image's own
contrast, morphological clean-up, the largest component with its holes filled.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage


def normalise(pixels: np.ndarray, ridges_dark: bool = True) -> np.ndarray:
    """Grey image to float32 with zero mean and unit variance, ridges positive.

    Parameters
    ----------
    pixels : (H, W) uint8 grey image.
    ridges_dark : True for contact prints (dark ridges on a bright platen): the image is inverted
        so that ridges are bright (positive) in the result.

    Returns
    -------
    (H, W) float32, ridges > 0. A constant image gives all zeros.
    """
    img = pixels.astype(np.float32)
    if ridges_dark:
        img = 255.0 - img
    sd = float(img.std())
    if sd < 1e-6:
        return np.zeros_like(img)
    return (img - float(img.mean())) / sd


def local_std(img: np.ndarray, block: int) -> np.ndarray:
    """Standard deviation of ``img`` over a ``block`` x ``block`` window at every pixel.

    Parameters
    ----------
    img : (H, W) float32.
    block : window side in pixels.

    Returns
    -------
    (H, W) float32, >= 0.
    """
    k = (int(block), int(block))
    mean = cv2.boxFilter(img, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    sq = cv2.boxFilter(img * img, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(sq - mean * mean, 0.0))


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool mask, with its holes filled.

    Parameters
    ----------
    mask : (H, W) bool.

    Returns
    -------
    (H, W) bool (all False when ``mask`` is empty).
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return ndimage.binary_fill_holes(labels == best)


def segment(img: np.ndarray, block: int = 16, threshold: float = 0.25,
            erode: int = 4, prior: np.ndarray | None = None) -> np.ndarray:
    """Foreground mask of a normalised fingerprint image.

    Parameters
    ----------
    img : (H, W) float32 normalised image (see :func:`normalise`).
    block : block side in pixels for the local standard deviation (16 at 500 ppi).
    threshold : a pixel is foreground when its local std exceeds ``threshold`` times the
        95th percentile of the local std over the image.
    erode : pixels eroded from the cleaned mask (keeps the unreliable rim out).
    prior : optional (H, W) bool mask the result is restricted to (e.g. a 3D render's mask).

    Returns
    -------
    (H, W) bool foreground mask; all False for an image without contrast.
    """
    sd = local_std(img, block)
    ref = float(np.percentile(sd, 95))
    if ref < 1e-3:
        return np.zeros(img.shape, bool)
    mask = sd > threshold * ref
    if prior is not None:
        mask &= prior
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (block | 1, block | 1))
    m8 = mask.astype(np.uint8)
    m8 = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, kernel)
    m8 = cv2.morphologyEx(m8, cv2.MORPH_OPEN, kernel)
    mask = largest_component(m8 > 0)
    if erode > 0 and mask.any():
        ek = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode + 1, 2 * erode + 1))
        mask = cv2.erode(mask.astype(np.uint8), ek) > 0
    if prior is not None:
        mask &= prior
    return mask
