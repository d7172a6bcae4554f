"""Contextual Gabor enhancement: one even Gabor filter per orientation bin, chosen per pixel.

Vectorised: the image is filtered once per bin (in the Fourier domain) and every pixel takes the
response of its orientation, linearly interpolated between the two nearest bins.
"""
from __future__ import annotations

import cv2
import numpy as np
import scipy.fft


def mod_pi(angle: np.ndarray) -> np.ndarray:
    """``np.mod(angle, pi)``, the same values, without numpy's slow floor division.

    Parameters
    ----------
    angle : float array (radians).

    Returns
    -------
    Array of ``angle``'s dtype in [0, pi).
    """
    r = np.fmod(angle, np.pi)
    r[r < 0] += np.pi
    return r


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


def gabor_spectrum(shape: tuple[int, int], ridge_angle: float, period: float,
                   sigma_across: float, sigma_along: float) -> np.ndarray:
    """Fourier transform of the even Gabor filter of :func:`gabor_kernel`, on a real-DFT grid.

    The analytic transform of a Gaussian envelope times a cosine is two Gaussians at
    +-1/period across the ridges; subtracting the envelope's share of the DC response (zero
    mean, as in :func:`gabor_kernel`) gives, with E = exp(-2 pi^2 (s_u^2 k_u^2 + s_v^2 k_v^2)),
    ``G = E exp(-2 pi^2 s_u^2 f^2) (cosh(4 pi^2 s_u^2 f k_u) - 1)``, scaled to 1 at k_u = f.

    Parameters
    ----------
    shape : (H, W) of the (padded) image; other parameters as :func:`gabor_kernel`.

    Returns
    -------
    (H, W // 2 + 1) float32, the half spectrum scipy.fft.rfft2 works with (real: the kernel
    is even).
    """
    h, w = shape
    fy = np.fft.fftfreq(h).astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(w).astype(np.float32)[None, :]
    normal = ridge_angle + np.pi / 2
    c, s = np.float32(np.cos(normal)), np.float32(np.sin(normal))
    ku = fx * c + fy * s                              # frequency across the ridges
    kv = fy * c - fx * s                              # along the ridges
    a = 2 * np.pi ** 2 * sigma_across ** 2
    b = 2 * np.pi ** 2 * sigma_along ** 2
    f0 = 1.0 / period
    # E (cosh(x) - 1) as (exp(q + x) + exp(q - x)) / 2 - exp(q), q = log E, x = 2 a f0 k_u:
    # three float32 exps cost less than one cosh, and q + x <= a f0^2 cannot overflow
    q = ku * ku
    q *= np.float32(-a)
    kv *= kv
    kv *= np.float32(b)
    q -= kv
    ku *= np.float32(2 * a * f0)
    g = np.exp(q + ku)
    g += np.exp(q - ku)
    g *= np.float32(0.5)
    g -= np.exp(q)
    peak = np.exp(-a * f0 * f0) * (np.cosh(2 * a * f0 * f0) - 1)   # value at k_u = f, k_v = 0
    g *= np.float32(1.0 / peak)
    return g


def gabor_enhance(img: np.ndarray, theta: np.ndarray, period: float, n_bins: int = 16,
                  sigma_across: float | None = None, sigma_along: float | None = None) -> np.ndarray:
    """Gabor-enhanced image: ridges > 0, valleys < 0, about 1 on a clean unit-amplitude ridge.

    The image is reflected by three envelope widths and transformed once; each orientation bin
    costs one product with :func:`gabor_spectrum` and one inverse transform, and only the
    pixels whose orientation falls next to that bin read its response.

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
    h, w = img.shape
    m = int(np.ceil(3 * max(s_across, s_along)))
    ph, pw = cv2.getOptimalDFTSize(h + 2 * m), cv2.getOptimalDFTSize(w + 2 * m)
    padded = cv2.copyMakeBorder(img.astype(np.float32), m, ph - h - m, m, pw - w - m,
                                cv2.BORDER_REFLECT)
    spectrum = scipy.fft.rfft2(padded)
    step = np.pi / n_bins
    pos = (mod_pi(theta) / step).ravel()               # fractional bin index per pixel
    floor = np.floor(pos)
    lo = (floor.astype(np.intp) % n_bins).astype(np.uint8)   # uint8: a radix sort below
    frac = (pos - floor).astype(np.float32)
    order = np.argsort(lo, kind="stable")               # pixels grouped by their lower bin
    bounds = np.searchsorted(lo[order], np.arange(n_bins + 1))
    w_lo = 1 - frac[order]                             # weights in that grouped order
    w_hi = frac[order]
    flip = (-np.arange(ph)) % ph                        # row of frequency -fy on the DFT grid
    spectra: dict[int, np.ndarray] = {}
    acc = np.zeros(h * w, np.float32)                   # the output, in grouped order
    for b in range(n_bins):                            # loop over bins, not pixels
        lower = slice(bounds[b], bounds[b + 1])                       # lo == b: weight 1 - frac
        upper = slice(bounds[(b - 1) % n_bins], bounds[(b - 1) % n_bins + 1])   # hi == b: frac
        if lower.start == lower.stop and upper.start == upper.stop:
            continue
        # bin n - b is bin b mirrored across the x axis (ridge angle pi - angle): fy -> -fy
        mirror = (n_bins - b) % n_bins
        g = spectra[mirror][flip] if mirror in spectra else \
            gabor_spectrum((ph, pw), b * step, period, s_across, s_along)
        spectra[b] = g
        resp = scipy.fft.irfft2(spectrum * g, s=(ph, pw))[m:m + h, m:m + w].ravel()
        acc[lower] += w_lo[lower] * resp[order[lower]]
        acc[upper] += w_hi[upper] * resp[order[upper]]
    out = np.empty(h * w, np.float32)
    out[order] = acc
    return out.reshape(h, w)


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
