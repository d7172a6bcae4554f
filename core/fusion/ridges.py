"""Ridge-relief maps and their correlation: gap filling, local normalisation, masked NCC, block matching.

The relief (local depth) is a scan's finest geometry; correlating it finds the same skin in two scans.
"""
from __future__ import annotations

import cv2
import numpy as np

#: Gaussian smoothing of the relief before correlating, mm: keeps 60-75 % of a ridge period's
#: amplitude and removes most of the noise of a 5x noisier scan sampled at 0.03 mm.
RIDGE_SMOOTH_MM = 0.06
#: Window of the local normalisation, mm.
RIDGE_WINDOW_MM = 0.3


def fill_gaps(values: np.ndarray, known: np.ndarray, sigma_px: float = 1.0,
              min_weight: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Fill the small gaps of a sparsely sampled map by normalised Gaussian convolution.

    Parameters
    ----------
    values : (H, W) or (H, W, C) float, NaN (or anything) where not ``known``.
    known : (H, W) bool.
    sigma_px : Gaussian sigma, pixels.
    min_weight : a gap pixel is filled where the smoothed ``known`` weight reaches this.

    Returns
    -------
    (filled values, NaN outside the filled region; filled region (H, W) bool).
    """
    k = known.astype(np.float32)
    wgt = cv2.GaussianBlur(k, (0, 0), sigma_px).astype(np.float64)
    region = known | (wgt >= min_weight)
    v = np.asarray(values, np.float64)
    chans = v[..., None] if v.ndim == 2 else v
    out = np.empty(chans.shape)
    for c in range(chans.shape[2]):             # a few channels, each one OpenCV call
        x = np.where(known, np.nan_to_num(chans[..., c]), 0.0).astype(np.float32)
        sm = cv2.GaussianBlur(x, (0, 0), sigma_px).astype(np.float64) / np.maximum(wgt, 1e-9)
        out[..., c] = np.where(known, chans[..., c], np.where(region, sm, np.nan))
    return (out[..., 0] if v.ndim == 2 else out), region


def normalise_ridges(values: np.ndarray, mask: np.ndarray, sigma_px: float,
                     smooth_px: float = 0.0) -> np.ndarray:
    """Local zero-mean, unit-variance ridge signal: ``(v - mean) / std`` over a Gaussian window.

    Removes the slow trends (shape, a scan's depth bias) and equalises the contrast, so that weak
    and strong relief correlate alike; ``smooth_px`` first smooths the values inside the mask
    (Gaussian), which removes the pixel-scale noise of a noisy scan and keeps the ridges.
    (H, W) -> (H, W) float32, 0 outside ``mask``.
    """
    m = mask.astype(np.float32)
    w = cv2.GaussianBlur(m, (0, 0), sigma_px)
    x = np.where(mask, np.nan_to_num(values), 0.0).astype(np.float32)
    if smooth_px > 0:
        ws = cv2.GaussianBlur(m, (0, 0), smooth_px)
        x = np.where(mask, cv2.GaussianBlur(x, (0, 0), smooth_px) / np.maximum(ws, 1e-6), 0.0).astype(np.float32)
    mu = cv2.GaussianBlur(x, (0, 0), sigma_px) / np.maximum(w, 1e-6)
    d = np.where(mask, x - mu, 0.0).astype(np.float32)
    sd = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma_px) / np.maximum(w, 1e-6))
    return np.where(mask, d / np.maximum(sd, 1e-6), 0.0).astype(np.float32)


def masked_ncc(a: np.ndarray, mask_a: np.ndarray, b: np.ndarray, mask_b: np.ndarray,
               min_overlap_px: int) -> np.ndarray:
    """Masked normalised cross-correlation of ``b`` against ``a`` for every shift (Padfield 2012),
    by FFT.

    Entry ``[i, j]`` of the result is the NCC of the two images over their common valid pixels
    when ``b[0, 0]`` lies on ``a[i - (Hb - 1), j - (Wb - 1)]``; 0 where fewer than
    ``min_overlap_px`` pixels are common.

    Parameters
    ----------
    a, b : (Ha, Wa), (Hb, Wb) float.
    mask_a, mask_b : bool masks of the same shapes.

    Returns
    -------
    (Ha + Hb - 1, Wa + Wb - 1) float64 in [-1, 1].
    """
    shape = (cv2.getOptimalDFTSize(a.shape[0] + b.shape[0] - 1),
             cv2.getOptimalDFTSize(a.shape[1] + b.shape[1] - 1))
    fwd = lambda x: np.fft.rfft2(x, shape)           # noqa: E731
    inv = lambda x: np.fft.irfft2(x, shape)[:a.shape[0] + b.shape[0] - 1, :a.shape[1] + b.shape[1] - 1]  # noqa: E731
    ma = mask_a.astype(np.float64)
    mb = mask_b[::-1, ::-1].astype(np.float64)
    av = np.where(mask_a, a, 0.0)
    bv = np.where(mask_b, b, 0.0)[::-1, ::-1]
    f_a, f_ma, f_a2 = fwd(av), fwd(ma), fwd(av * av)
    f_b, f_mb, f_b2 = fwd(bv), fwd(mb), fwd(bv * bv)
    n = np.maximum(np.rint(inv(f_ma * f_mb)), 1.0)
    s_ab = inv(f_a * f_b)
    s_a, s_b = inv(f_a * f_mb), inv(f_ma * f_b)
    s_a2, s_b2 = inv(f_a2 * f_mb), inv(f_ma * f_b2)
    num = s_ab - s_a * s_b / n
    den = np.sqrt(np.maximum(s_a2 - s_a * s_a / n, 0.0) * np.maximum(s_b2 - s_b * s_b / n, 0.0))
    return np.where(n >= min_overlap_px, num / np.maximum(den, 1e-9), 0.0)


def match_blocks(a: np.ndarray, mask_a: np.ndarray, b: np.ndarray, mask_b: np.ndarray, *,
                 block_px: int = 64, stride_px: int = 24, search_px: int = 30):
    """Block matching: where does each block of ``a`` lie in ``b``, within ``search_px``?

    Blocks of ``block_px`` on a grid of ``stride_px`` that lie inside ``mask_a`` (90 %) and half
    inside ``mask_b`` are correlated (NCC, batched FFT over all blocks) with the window of ``b``
    around the same place; the best shift is refined to sub-pixel by a parabola per axis.

    Parameters
    ----------
    a, b : (H, W) float32 normalised ridge maps on the same grid; mask_a, mask_b : (H, W) bool.
    block_px, stride_px, search_px : block size, grid step, largest shift (pixels).

    Returns
    -------
    (centres (K, 2) float (col, row) in ``a``, matches (K, 2) float (col, row) in ``b``,
    peak NCC (K,)).
    """
    h, w = a.shape
    half = block_px // 2
    lo = search_px + half
    rows = np.arange(lo, h - lo, stride_px)
    cols = np.arange(lo, w - lo, stride_px)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    inside_a = cv2.boxFilter(mask_a.astype(np.float32), -1, (block_px, block_px)) > 0.9
    inside_b = cv2.boxFilter(mask_b.astype(np.float32), -1, (block_px, block_px)) > 0.5
    keep = inside_a[rr, cc] & inside_b[rr, cc] if len(rr) else np.zeros(0, bool)
    rr, cc = rr[keep], cc[keep]
    if len(rr) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    win = block_px + 2 * search_px
    ib = np.arange(block_px) - half
    iw = np.arange(win) - half - search_px
    tpl = a[rr[:, None, None] + ib[None, :, None], cc[:, None, None] + ib[None, None, :]].astype(np.float64)
    wnd = b[rr[:, None, None] + iw[None, :, None], cc[:, None, None] + iw[None, None, :]].astype(np.float64)
    tpl -= tpl.mean(axis=(1, 2), keepdims=True)
    tpl /= np.maximum(np.sqrt((tpl * tpl).sum(axis=(1, 2), keepdims=True)), 1e-9)
    shape = (win, win)
    f_w = np.fft.rfft2(wnd, shape)
    f_w2 = np.fft.rfft2(wnd * wnd, shape)
    f_t = np.fft.rfft2(tpl[:, ::-1, ::-1], shape)
    f_1 = np.fft.rfft2(np.ones((block_px, block_px)), shape)
    valid = (slice(None), slice(block_px - 1, win), slice(block_px - 1, win))
    num = np.fft.irfft2(f_w * f_t, shape)[valid]
    s1 = np.fft.irfft2(f_w * f_1, shape)[valid]
    s2 = np.fft.irfft2(f_w2 * f_1, shape)[valid]
    ncc = num / np.sqrt(np.maximum(s2 - s1 * s1 / block_px ** 2, 1e-9))
    k = ncc.shape[1]
    flat = ncc.reshape(len(rr), -1)
    best = flat.argmax(axis=1)
    peak = flat[np.arange(len(rr)), best]
    dy, dx = np.divmod(best, k)
    fy, fx = dy.astype(np.float64), dx.astype(np.float64)
    inner = (dy > 0) & (dy < k - 1) & (dx > 0) & (dx < k - 1)
    i = np.flatnonzero(inner)
    c0 = ncc[i, dy[i], dx[i]]
    ym, yp = ncc[i, dy[i] - 1, dx[i]], ncc[i, dy[i] + 1, dx[i]]
    xm, xp = ncc[i, dy[i], dx[i] - 1], ncc[i, dy[i], dx[i] + 1]
    fy[i] += np.clip(0.5 * (ym - yp) / np.minimum(ym - 2 * c0 + yp, -1e-9), -0.5, 0.5)
    fx[i] += np.clip(0.5 * (xm - xp) / np.minimum(xm - 2 * c0 + xp, -1e-9), -0.5, 0.5)
    centres = np.stack([cc, rr], axis=1).astype(np.float64)
    matches = np.stack([cc + fx - search_px, rr + fy - search_px], axis=1)
    return centres, matches, np.where(inner, peak, 0.0)
