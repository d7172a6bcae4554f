"""Ridge period of a fingerprint image measured by local Fourier spectra inside its mask.

Independent of any generator setting: it reads only pixels, so it can check phantoms and real prints.
"""
from __future__ import annotations

import numpy as np

from core.errors import ImageError
from core.image import MM_PER_INCH


def block_ridge_periods(image: np.ndarray, mask: np.ndarray | None = None, *, ppi: float = 500.0,
                        block_px: int = 64, min_period_mm: float = 0.25,
                        max_period_mm: float = 1.0, min_fill: float = 0.9) -> np.ndarray:
    """Dominant ridge period (mm) of each block that lies inside the mask.

    Each ``block_px`` x ``block_px`` block (non-overlapping) whose mask coverage is at least
    ``min_fill`` is mean-removed, Hann-windowed and Fourier transformed; the period is the inverse
    frequency of the 2D spectral peak within [1/max_period_mm, 1/min_period_mm], refined by
    Gaussian interpolation along each frequency axis. Blocks are processed as one batched FFT.

    Parameters
    ----------
    image : (H, W) array, grey values.
    mask : (H, W) bool or None (everything).
    ppi : resolution of ``image`` in pixels per inch.

    Returns
    -------
    (K,) float64 periods in millimetres, one per usable block (possibly empty).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise ImageError(f"ridge period needs a grey (H, W) image, got shape {img.shape}")
    m = np.ones(img.shape, bool) if mask is None else np.asarray(mask, bool)
    h, w = (img.shape[0] // block_px) * block_px, (img.shape[1] // block_px) * block_px
    if h == 0 or w == 0:
        return np.zeros(0)
    blocks = img[:h, :w].reshape(h // block_px, block_px, w // block_px, block_px).swapaxes(1, 2)
    fills = m[:h, :w].reshape(h // block_px, block_px, w // block_px, block_px).mean(axis=(1, 3))
    blocks = blocks[fills >= min_fill]
    if len(blocks) == 0:
        return np.zeros(0)
    blocks = blocks - blocks.mean(axis=(1, 2), keepdims=True)
    win = np.outer(np.hanning(block_px), np.hanning(block_px))
    spectra = np.abs(np.fft.fftshift(np.fft.fft2(blocks * win), axes=(1, 2))) ** 2
    mm_per_px = MM_PER_INCH / ppi
    freq = np.fft.fftshift(np.fft.fftfreq(block_px, d=mm_per_px))  # cycles per mm
    radius = np.hypot(*np.meshgrid(freq, freq, indexing="ij"))
    band = (radius >= 1.0 / max_period_mm) & (radius <= 1.0 / min_period_mm)
    # 2D spectral peak inside the band, refined by Gaussian (log-parabolic) interpolation per axis
    flat = np.where(band[None], spectra, 0.0).reshape(len(spectra), -1)
    i, j = np.unravel_index(flat.argmax(axis=1), band.shape)
    i = np.clip(i, 1, block_px - 2)
    j = np.clip(j, 1, block_px - 2)
    rows = np.arange(len(spectra))
    logs = np.log(spectra + 1e-12)

    def refine(c, m, p):
        denom = c - 2 * m + p
        return np.where(np.abs(denom) > 1e-12, 0.5 * (c - p) / denom, 0.0).clip(-0.5, 0.5)

    di = refine(logs[rows, i - 1, j], logs[rows, i, j], logs[rows, i + 1, j])
    dj = refine(logs[rows, i, j - 1], logs[rows, i, j], logs[rows, i, j + 1])
    step = freq[1] - freq[0]
    fi = freq[i] + di * step
    fj = freq[j] + dj * step
    peak_freq = np.hypot(fi, fj)
    valid = peak_freq > 0
    return 1.0 / peak_freq[valid]


def median_ridge_period_mm(image: np.ndarray, mask: np.ndarray | None = None, *, ppi: float = 500.0,
                           block_px: int = 64) -> float:
    """Median of :func:`block_ridge_periods`; NaN when no block is usable."""
    periods = block_ridge_periods(image, mask, ppi=ppi, block_px=block_px)
    return float(np.median(periods)) if len(periods) else float("nan")
