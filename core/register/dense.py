"""Dense ridge alignment of a bridged photo with the 3D finger's unwrapped image.

Once a camera is roughly right (within half a ridge period), the photo resampled through it
shows the 3D image's ridges slightly displaced; block-wise cross-correlation measures that
displacement across the ridges, giving hundreds of precise 2D-3D constraints for the camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from core.register.finger3d import Reference3D


@dataclass(frozen=True)
class DenseConstraints:
    """Across-ridge 2D-3D constraints from the dense alignment.

    Attributes
    ----------
    uv : (K, 2) photo pixels (the bridged block centres' samples).
    xyz : (K, 3) the 3D points those pixels show (cloud frame, mm).
    normal_uv : (K, 2) unit ridge normal as seen in the photo (only the residual along it is
        measured: along the ridges a shift cannot be seen).
    ncc : (K,) normalised correlation of each block at its best shift.
    shift_px : (K,) the measured shift across the ridges (unwrapped pixels).
    """

    uv: np.ndarray
    xyz: np.ndarray
    normal_uv: np.ndarray
    ncc: np.ndarray
    shift_px: np.ndarray

    def __len__(self) -> int:
        return int(len(self.uv))


def _bilinear(grid: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W, C) grid at fractional (col, row); NaN propagates."""
    h, w = grid.shape[:2]
    c0 = np.clip(np.floor(col).astype(np.int64), 0, w - 2)
    r0 = np.clip(np.floor(row).astype(np.int64), 0, h - 2)
    fc = np.clip(col - c0, 0, 1)[:, None]
    fr = np.clip(row - r0, 0, 1)[:, None]
    return ((1 - fr) * ((1 - fc) * grid[r0, c0] + fc * grid[r0, c0 + 1])
            + fr * ((1 - fc) * grid[r0 + 1, c0] + fc * grid[r0 + 1, c0 + 1]))


def dense_constraints(bridged: np.ndarray, visible: np.ndarray, photo_col: np.ndarray,
                      photo_row: np.ndarray, reference: Reference3D, polarity: int, *,
                      block: int = 32, step: int = 16, min_ncc: float = 0.3,
                      max_shift_periods: float = 0.5) -> DenseConstraints:
    """Block-wise shifts between the bridged photo and the 3D image's ridges.

    Each block (``block`` pixels, Hann-windowed, fully visible, coherent ridges in the 3D image)
    is cross-correlated with the 3D image at the same place (one batched FFT); the best shift
    ``d`` within ``max_shift_periods`` ridge periods (beyond, the ridges repeat) says that the
    photo pixel sampled at the block centre ``q`` shows the 3D point at ``q + d``. Only the shift
    across the ridges is kept.

    Parameters
    ----------
    bridged : (H, W) float32 normalised ridges of the bridged photo (bright ridges when
        ``polarity`` is +1).
    visible : (H, W) bool; photo_col, photo_row : (H, W) the photo pixel of each bridged pixel.
    reference : the 3D finger (its ``ridges`` and ``ridge_normal`` maps).
    polarity : +1 or -1, the sign of the photo's ridges against the 3D image's.

    Returns
    -------
    DenseConstraints (possibly empty).
    """
    h, w = visible.shape
    half = block // 2
    rows = np.arange(half, h - half, step)
    cols = np.arange(half, w - half, step)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    # fully visible blocks whose 3D ridges are coherent
    vis = visible.astype(np.float32)
    csum = np.pad(vis, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    frac = (csum[rr + half, cc + half] - csum[rr - half, cc + half] - csum[rr + half, cc - half]
            + csum[rr - half, cc - half]) / float(block * block)
    keep = (frac > 0.97) & (reference.coherence[rr, cc] > 0.5)
    rr, cc = rr[keep], cc[keep]
    empty = DenseConstraints(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    if len(rr) == 0:
        return empty
    off = np.arange(-half, half)
    ri = rr[:, None, None] + off[None, :, None]
    ci = cc[:, None, None] + off[None, None, :]
    hann = np.outer(np.hanning(block), np.hanning(block)).astype(np.float32)
    a = bridged[ri, ci] * hann
    b = reference.ridges[ri, ci] * hann
    a -= a.mean(axis=(1, 2), keepdims=True)
    b -= b.mean(axis=(1, 2), keepdims=True)
    fa = scipy.fft.rfft2(a, workers=1)
    fb = scipy.fft.rfft2(b, workers=1)
    corr = scipy.fft.irfft2(np.conj(fa) * fb, s=(block, block), workers=1)   # sum_x a(x) b(x + d)
    corr = np.fft.fftshift(corr, axes=(1, 2)) * polarity
    norm = np.sqrt(np.sum(a * a, axis=(1, 2)) * np.sum(b * b, axis=(1, 2))) + 1e-12
    lim = max_shift_periods * reference.period_px
    d = np.arange(block) - half
    dy, dx = np.meshgrid(d, d, indexing="ij")
    window = (dx * dx + dy * dy) <= lim * lim
    masked = np.where(window[None], corr, -np.inf)
    best = masked.reshape(len(rr), -1).argmax(axis=1)
    by, bx = np.divmod(best, block)
    ncc = corr.reshape(len(rr), -1)[np.arange(len(rr)), best] / norm

    def parabola(m, p, q):
        den = m - 2 * p + q
        return np.where(np.abs(den) > 1e-12, 0.5 * (m - q) / np.where(den == 0, 1, den), 0.0)

    i = np.arange(len(rr))
    byc, bxc = np.clip(by, 1, block - 2), np.clip(bx, 1, block - 2)
    sy = parabola(corr[i, byc - 1, bxc], corr[i, byc, bxc], corr[i, byc + 1, bxc])
    sx = parabola(corr[i, byc, bxc - 1], corr[i, byc, bxc], corr[i, byc, bxc + 1])
    shift = np.stack([bx - half + np.clip(sx, -0.5, 0.5), by - half + np.clip(sy, -0.5, 0.5)], axis=1)
    nrm = reference.ridge_normal[rr, cc]                                  # (K, 2) (col, row)
    across = np.sum(shift * nrm, axis=1)
    ok = ncc >= min_ncc
    rr, cc, nrm, across, ncc = rr[ok], cc[ok], nrm[ok], across[ok], ncc[ok]
    target = np.stack([cc + across * nrm[:, 0], rr + across * nrm[:, 1]], axis=1)
    xyz = _bilinear(reference.position_map, target[:, 0], target[:, 1]).astype(np.float64)
    uv = np.stack([photo_col[rr, cc], photo_row[rr, cc]], axis=1).astype(np.float64)
    # the ridge normal in the photo: the photo pixels one step along the normal
    ahead_c = _bilinear(photo_col[..., None], cc + 2.0 * nrm[:, 0], rr + 2.0 * nrm[:, 1])[:, 0]
    ahead_r = _bilinear(photo_row[..., None], cc + 2.0 * nrm[:, 0], rr + 2.0 * nrm[:, 1])[:, 0]
    nuv = np.stack([ahead_c - uv[:, 0], ahead_r - uv[:, 1]], axis=1)
    nuv /= np.maximum(np.linalg.norm(nuv, axis=1, keepdims=True), 1e-12)
    good = np.all(np.isfinite(xyz), axis=1) & np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(nuv), axis=1)
    return DenseConstraints(uv[good], xyz[good], nuv[good], ncc[good], across[good])
