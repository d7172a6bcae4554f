"""Foreground segmentation of a fingerprint image: where there are ridges.

Local grey-level standard deviation over a block, a threshold relative to the image's own
contrast, morphological clean-up, the largest component with its holes filled; then, once the
ridge period is known, the share of the local signal at ridge frequencies (:func:`band_ratio`)
removes textured background (sensor noise, stripes, residue) that has contrast but no ridges.
"""
from __future__ import annotations

import cv2
import numpy as np
import scipy.fft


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


def fill_mask_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with its holes filled: background not 4-connected to the image border becomes
    foreground (what ``scipy.ndimage.binary_fill_holes`` gives, by one OpenCV flood fill of the
    background from a frame around the image instead of scipy's iterated dilation, which took
    about 23 ms a call on a 500 ppi print).

    Parameters
    ----------
    mask : (H, W) bool.

    Returns
    -------
    (H, W) bool.
    """
    h, w = mask.shape
    outside = np.ones((h + 2, w + 2), np.uint8)
    outside[1:-1, 1:-1] = ~np.asarray(mask, bool)
    # floodFill's own mask must be 2 px larger than the image; fill value 2 marks the outside
    cv2.floodFill(outside, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2, flags=4)
    return outside[1:-1, 1:-1] != 2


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
    return fill_mask_holes(labels == best)


def clean(mask: np.ndarray, block: int) -> np.ndarray:
    """``mask`` closed then opened by a ``block`` disc, its largest component, holes filled."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (block | 1, block | 1))
    m8 = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, kernel)
    m8 = cv2.morphologyEx(m8, cv2.MORPH_OPEN, kernel)
    return largest_component(m8 > 0)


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
    mask = clean(mask, block)
    if erode > 0 and mask.any():
        ek = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode + 1, 2 * erode + 1))
        mask = cv2.erode(mask.astype(np.uint8), ek) > 0
    if prior is not None:
        mask &= prior
    return mask


def band_ratio(img: np.ndarray, period: float, sigma: float, lo: float = 0.6,
               hi: float = 1.6) -> np.ndarray:
    """Share of the local signal energy at ridge frequencies.

    The image, its local mean removed (Gaussian of 2 periods), is band-passed by an isotropic
    annulus of spatial frequencies between ``lo / period`` and ``hi / period`` (one FFT); the
    ratio of the local energies (Gaussian window ``sigma``) of the band-passed and of the
    zero-mean image is near 1 on ridges of any orientation, and low on noise, grain and
    stripes at other frequencies.

    Parameters
    ----------
    img : (H, W) float32 normalised image; period : ridge period (pixels).
    sigma : window of the local energies (pixels).
    lo, hi : the band, in multiples of the ridge frequency.

    Returns
    -------
    (H, W) float32 >= 0 (undefined, possibly large, where the image is flat: combine with a
    contrast test).
    """
    x = img.astype(np.float32)
    x = x - cv2.GaussianBlur(x, (0, 0), 2 * period)
    h, w = x.shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    r = np.hypot(fx, fy) * period
    band = scipy.fft.irfft2(scipy.fft.rfft2(x) * ((r >= lo) & (r <= hi)), s=(h, w)).astype(np.float32)
    blur = lambda a: cv2.GaussianBlur(a, (0, 0), sigma)  # noqa: E731
    return blur(band * band) / np.maximum(blur(x * x), 1e-6)


def ridge_foreground(mask: np.ndarray, ratio: np.ndarray, threshold: float,
                     block: int) -> np.ndarray:
    """``mask`` restricted to where a map exceeds ``threshold``, cleaned as in :func:`segment`
    (:func:`clean`: close, open, largest component, holes filled).

    Parameters
    ----------
    mask : (H, W) bool foreground from :func:`segment`.
    ratio : (H, W) map: :func:`band_ratio`, or the ridge clarity (:mod:`core.minutiae.clarity`).
    threshold : the map's value below which an area is dropped.
    block : structuring element size (pixels).

    Returns
    -------
    (H, W) bool, a subset of ``mask``; ``mask`` itself when nothing would be left.
    """
    out = clean(mask & (ratio > threshold), block) & mask
    return out if out.any() else mask
