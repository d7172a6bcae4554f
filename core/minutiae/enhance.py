"""Contextual Gabor enhancement: one even Gabor filter per orientation bin, chosen per pixel.

Vectorised: the image is filtered once per bin (cv2.filter2D) and every pixel takes the response
of its orientation, linearly interpolated between the two nearest bins.
"""
from __future__ import annotations

import cv2
import numpy as np


def gabor_kernel(ridge_angle: float, period: float, sigma_across: float,
                 sigma_along: float) -> np.ndarray:
    """Zero-mean even-symmetric Gabor kernel tuned to ridges along ``ridge_angle``.

    Parameters
    ----------
    ridge_angle : image angle (radians, +x toward +y down) of the ridge flow.
    period : ridge period in pixels (the cosine runs across the ridges).
    sigma_across, sigma_along : Gaussian envelope widths in pixels.

    Returns
    -------
    (K, K) float32 kernel, K = 2 * ceil(3 * max(sigma)) + 1, sum 0, unit L1 norm of its
    positive part.
    """
    half = int(np.ceil(3 * max(sigma_across, sigma_along)))
    y, x = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float64)
    normal = ridge_angle + np.pi / 2
    u = x * np.cos(normal) + y * np.sin(normal)       # across the ridges
    v = -x * np.sin(normal) + y * np.cos(normal)      # along the ridges
    env = np.exp(-0.5 * (u * u / sigma_across ** 2 + v * v / sigma_along ** 2))
    g = env * np.cos(2 * np.pi * u / period)
    g -= env * (g.sum() / env.sum())                  # remove the DC response
    g /= np.abs(g).sum() / 2
    return g.astype(np.float32)


def gabor_enhance(img: np.ndarray, theta: np.ndarray, period: float, n_bins: int = 16,
                  sigma_across: float | None = None, sigma_along: float | None = None) -> np.ndarray:
    """Gabor-enhanced image: ridges > 0, valleys < 0.

    Parameters
    ----------
    img : (H, W) float32 normalised image (ridges positive).
    theta : (H, W) ridge orientation, image angle modulo pi.
    period : ridge period in pixels.
    n_bins : number of orientation bins over [0, pi).
    sigma_across, sigma_along : envelope widths in pixels (default 0.45 and 0.9 x period).

    Returns
    -------
    (H, W) float32 enhanced image.
    """
    s_across = sigma_across if sigma_across is not None else 0.45 * period
    s_along = sigma_along if sigma_along is not None else 0.9 * period
    step = np.pi / n_bins
    pos = np.mod(theta, np.pi) / step                  # fractional bin index
    lo = np.floor(pos).astype(np.intp) % n_bins
    frac = (pos - np.floor(pos)).astype(np.float32)
    hi = (lo + 1) % n_bins
    out = np.zeros(img.shape, np.float32)
    for b in range(n_bins):                            # loop over bins, not pixels
        sel_lo = lo == b
        sel_hi = hi == b
        if not (sel_lo.any() or sel_hi.any()):
            continue
        resp = cv2.filter2D(img, cv2.CV_32F, gabor_kernel(b * step, period, s_across, s_along),
                            borderType=cv2.BORDER_REFLECT)
        out += np.where(sel_lo, (1 - frac) * resp, 0) + np.where(sel_hi, frac * resp, 0)
    return out


def enhance_foreground(img: np.ndarray, theta: np.ndarray, mask: np.ndarray, period: float,
                       n_bins: int = 16, sigma_across: float | None = None,
                       sigma_along: float | None = None) -> np.ndarray:
    """:func:`gabor_enhance` on the bounding box of the foreground (plus the kernel's reach).

    Parameters
    ----------
    img, theta : (H, W) float32; mask : (H, W) bool foreground (not empty); period : pixels;
    n_bins, sigma_across, sigma_along : see :func:`gabor_enhance`.

    Returns
    -------
    (H, W) float32, 0 outside the box.
    """
    h, w = img.shape
    ys, xs = np.nonzero(mask)
    out = np.zeros((h, w), np.float32)
    if ys.size == 0:
        return out
    s_max = max(sigma_across or 0.45 * period, sigma_along or 0.9 * period)
    m = int(np.ceil(3 * s_max))
    y0, y1 = max(0, ys.min() - m), min(h, ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(w, xs.max() + m + 1)
    out[y0:y1, x0:x1] = gabor_enhance(img[y0:y1, x0:x1], theta[y0:y1, x0:x1], period, n_bins,
                                      sigma_across, sigma_along)
    return out
