"""Ridge frequency: the spectral peak of overlapping windowed blocks.

One FFT over all blocks at once (sliding windows stacked into one array). The peak is read from
the radial power profile, not from the 2D peak that core.measure.ridges uses: on these 32 px
blocks the 2D peak is noisier (with it, phantom contact recall fell from 0.865 to 0.836 and the
DB2_B cross EER rose from 0 to 0.0067); on its 64 px blocks the 2D peak is the more accurate.
"""
from __future__ import annotations

import numpy as np
import scipy.fft


def block_periods(img: np.ndarray, mask: np.ndarray, block: int = 32, step: int = 16,
                  min_period: float = 4.0, max_period: float = 16.0):
    """Ridge period of every block from the peak of its 2D power spectrum.

    Parameters
    ----------
    img : (H, W) float32 normalised image.
    mask : (H, W) bool foreground.
    block : block side (pixels); step: block spacing (pixels).
    min_period, max_period : admissible ridge periods (pixels).

    Returns
    -------
    periods : (K,) float64 ridge period (pixels) of the blocks whose centre is foreground.
    strength : (K,) float64 fraction of the block's in-band power at the peak radius.
    """
    h, w = img.shape
    if h < block or w < block:
        return np.zeros(0), np.zeros(0)
    win = np.lib.stride_tricks.sliding_window_view(img, (block, block))[::step, ::step]
    cy = np.arange(win.shape[0]) * step + block // 2
    cx = np.arange(win.shape[1]) * step + block // 2
    keep = mask[np.ix_(cy, cx)]
    if not keep.any():
        return np.zeros(0), np.zeros(0)
    blocks = win[keep]                                            # (K, block, block)
    hann = np.hanning(block)
    blocks = (blocks - blocks.mean(axis=(1, 2), keepdims=True)) * np.outer(hann, hann)
    spectra = scipy.fft.rfft2(blocks)                            # (K, block, block//2+1)
    power = (spectra.real ** 2 + spectra.imag ** 2).reshape(len(blocks), -1)
    fy = np.fft.fftfreq(block)[:, None]
    fx = np.fft.rfftfreq(block)[None, :]
    radius = np.hypot(fx, fy) * block                             # cycles per block
    band = (radius >= block / max_period) & (radius <= block / min_period)
    r_bin = np.rint(radius).astype(int)
    nb = int(r_bin.max()) + 1
    # radial power profile per block: the in-band frequencies grouped by radius, summed per
    # group (reduceat), empty radii 0
    freq = np.flatnonzero(band.ravel())
    radii = r_bin.ravel()[freq]
    order = np.argsort(radii, kind="stable")
    freq, radii = freq[order], radii[order]
    first = np.flatnonzero(np.r_[True, radii[1:] != radii[:-1]])
    prof = np.zeros((len(blocks), nb))
    prof[:, radii[first]] = np.add.reduceat(power[:, freq], first, axis=1)
    peak = np.argmax(prof, axis=1)
    # parabolic refinement of the peak radius
    p0 = prof[np.arange(len(blocks)), np.clip(peak - 1, 0, nb - 1)]
    p1 = prof[np.arange(len(blocks)), peak]
    p2 = prof[np.arange(len(blocks)), np.clip(peak + 1, 0, nb - 1)]
    den = p0 - 2 * p1 + p2
    offs = np.where(np.abs(den) > 1e-12, 0.5 * (p0 - p2) / np.where(den == 0, 1, den), 0.0)
    r = np.clip(peak + np.clip(offs, -0.5, 0.5), 1e-3, None)
    strength = p1 / np.maximum(prof.sum(axis=1), 1e-12)
    return block / r, strength


def ridge_period(img: np.ndarray, mask: np.ndarray, default: float = 9.0, **kwargs) -> float:
    """Median ridge period (pixels) over the foreground blocks, ``default`` when unknown.

    Parameters
    ----------
    img : (H, W) float32; mask : (H, W) bool; kwargs : see :func:`block_periods`.

    Returns
    -------
    float, pixels per ridge cycle.
    """
    periods, strength = block_periods(img, mask, **kwargs)
    if periods.size < 3:
        return float(default)
    good = strength >= np.median(strength)
    return float(np.median(periods[good]))
