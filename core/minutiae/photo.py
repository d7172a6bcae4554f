"""Preprocessing of contactless finger photos: segmentation, ridge enhancement, polarity and scale.

Turns a phone photo (RGB, any background) into a 500 ppi grey fingerprint image with dark ridges
(the contact convention) that the extractor's CONTACTLESS parameter set reads; see docs/pipeline/registration.md.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.fft
from scipy import ndimage

from core.errors import ImageError
from core.image import DEFAULT_PPI, MM_PER_INCH, FingerImage, ImageModality
from core.minutiae.frequency import block_periods
from core.minutiae.segmentation import fill_mask_holes

#: Ridge period of human fingers (mm): used to set the scale when nothing better is known.
TYPICAL_PERIOD_MM = 0.47
#: Ridge periods (photo pixels) the preprocessing looks for; beyond them the photo is rejected.
MIN_PHOTO_PERIOD_PX = 4.5
MAX_PHOTO_PERIOD_PX = 60.0
#: Long side (pixels) of the coarse image the finger's colour is modelled on.
COARSE_SIDE = 400
#: Short side (pixels) of the image ridge texture is looked for on.
TEXTURE_SIDE = 600
#: A pixel is saturated when all its channels reach this value.
SATURATED = 250
#: More than this fraction of saturated finger pixels: over-exposed.
MAX_SATURATED_FRACTION = 0.5
#: No usable finger and more than this fraction of the photo saturated white: over-exposed (a
#: white finger shows no texture to be found by).
MIN_SATURATED_SCENE = 0.1
#: A textured region whose ridge directions agree more than this (mean resultant length of
#: the doubled angles) is stripes, not a finger (fingers: 0.3-0.8 on the phantoms).
MAX_PARALLEL = 0.92
#: Smallest finger area in the 500 ppi image (pixels): about 6 x 8 mm.
MIN_FINGER_AREA_PX = 12000


@dataclass
class PreprocessedPhoto:
    """A photo made ready for minutiae extraction, with the map back to the photo's pixels.

    Attributes
    ----------
    image : FingerImage at ``ppi`` (500), modality CONTACTLESS, dark ridges, ``mask`` = the finger
        minus saturated highlights; None when the photo was rejected (see ``reason``).
    finger_mask : (H, W) bool, the finger in the photo's pixels (empty when none was found).
    scale : pixels of ``image`` per photo pixel.
    origin_px : (2,) photo (col, row) of the crop's corner: photo pixel
        ``p = origin_px + (q + 0.5) / scale - 0.5`` for a pixel q of ``image``.
    period_px : ridge period measured in the photo (pixels), NaN when unknown.
    scale_method : "period" (the photo's ridge period against ``target_period_px``), "size" (the
        finger's width against its known width) or "typical" (a typical 0.47 mm period).
    saturated_fraction : fraction of the finger's pixels saturated in every channel.
    polarity : "bright" when the photo's ridges were taken as brighter than its valleys.
    reason : None, or why the photo cannot be used ("no finger found ...").
    timings : seconds per step.
    channel_weights : (3,) float32 weights of R, G, B giving the ridge channel
        (:func:`ridge_channel_weights`); ``rgb @ channel_weights`` is the grey a bridge resamples.
    highlights : (H, W) bool saturated highlights in the photo's pixels (:func:`highlight_mask`).
    """

    image: FingerImage | None
    finger_mask: np.ndarray
    scale: float
    origin_px: np.ndarray
    period_px: float
    scale_method: str
    saturated_fraction: float
    polarity: str = "bright"
    reason: str | None = None
    timings: dict = field(default_factory=dict)
    channel_weights: np.ndarray = field(default_factory=lambda: np.array([0.299, 0.587, 0.114], np.float32))
    highlights: np.ndarray | None = None

    @property
    def photo_valid(self) -> np.ndarray:
        """(H, W) bool: the finger without its highlights, photo pixels."""
        if self.highlights is None:
            return self.finger_mask
        return self.finger_mask & ~self.highlights

    def to_photo(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of ``image`` -> (N, 2) photo pixels (col, row)."""
        return self.origin_px + (np.asarray(xy, float) + 0.5) / self.scale - 0.5

    def from_photo(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) photo pixels -> (N, 2) pixels of ``image``."""
        return (np.asarray(uv, float) - self.origin_px + 0.5) * self.scale - 0.5


# ---------------------------------------------------------------------------------- segmentation

def _grey(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def ridge_texture(grey: np.ndarray, block: int = 64, step: int = 16,
                  periods: tuple[float, float] = (3.5, 15.0), with_orientation: bool = False):
    """Where an image holds ridge-like texture, from the radial power spectrum of blocks.

    The radial power density of a natural image falls about as 1/f^2 (edges, lines, shading,
    clutter), as does noise-free skin away from its ridges; the spectrum is whitened by f^2, and
    ridges then stand out as a peak at their period that dominates both the lower frequencies
    (down to half the peak's) and the higher ones (up to twice). The score is
    ``clip(log10(min(low ratio, high ratio)) / 1.2, 0, 1)``: 1 for a peak 16 times above both
    sides, 0 for a spectrum without a peak; blocks whose peak is not 30 times above the image's
    noise floor (the density at the highest frequencies) score 0.

    Parameters
    ----------
    grey : (H, W) float32 (a reduced photo).
    block, step : block side and spacing (pixels).
    periods : admissible ridge periods (pixels of ``grey``).

    Returns
    -------
    score : (h, w) float32 in [0, 1].
    period : (h, w) float32 peak period (pixels).
    centres : (h, w, 2) int (col, row) block centres.
    orientation : (h, w) complex, unit doubled-angle direction of the peak (``with_orientation``).
    """
    h, w = grey.shape
    if h < block or w < block:
        z = np.zeros((0, 0), np.float32)
        out = (z, z, np.zeros((0, 0, 2), int))
        return out + (np.zeros((0, 0), complex),) if with_orientation else out
    win = np.lib.stride_tricks.sliding_window_view(grey, (block, block))[::step, ::step]
    ny, nx = win.shape[:2]
    blocks = win.reshape(-1, block, block)
    hann = np.hanning(block).astype(np.float32)
    blocks = (blocks - blocks.mean(axis=(1, 2), keepdims=True)) * np.outer(hann, hann)
    spec = scipy.fft.rfft2(blocks.astype(np.float32), workers=1)
    power = spec.real ** 2 + spec.imag ** 2
    fy = np.fft.fftfreq(block)[:, None]
    fx = np.fft.rfftfreq(block)[None, :]
    r_bin = np.rint(np.hypot(fx, fy) * block).astype(int)
    nb = block // 2 + 1
    # radial sums as one matrix product: (blocks, cells) @ (cells, radii)
    onehot = (r_bin.ravel()[:, None] == np.arange(nb)[None, :]).astype(np.float32)
    prof = (power.reshape(len(blocks), -1) @ onehot).astype(np.float64)
    counts = onehot.sum(axis=0).astype(np.float64)
    dens = prof / np.maximum(counts, 1)
    radius = np.arange(nb, dtype=np.float64)
    white = dens * radius ** 2
    r_lo = max(2, int(np.floor(block / periods[1])))
    r_hi = min(nb - 1, int(np.ceil(block / periods[0])))
    peak = r_lo + np.argmax(white[:, r_lo:r_hi + 1], axis=1)
    idx = np.arange(len(blocks))
    big = np.inf
    # lowest whitened density between half the peak frequency and the peak (the dip below it)
    lo_mask = (radius[None, :] >= np.maximum(peak // 2, 1)[:, None]) & (radius[None, :] <= peak[:, None] - 1)
    dip_lo = np.where(lo_mask, white, big).min(axis=1)
    hi_mask = (radius[None, :] >= peak[:, None] + 2) & (radius[None, :] <= np.minimum(2 * peak, nb - 1)[:, None])
    dip_hi = np.where(hi_mask, white, 0.0).max(axis=1)
    dip_hi = np.where(hi_mask.any(axis=1), dip_hi, white[idx, peak] / 16.0)
    ratio = white[idx, peak] / np.maximum(np.maximum(np.where(np.isfinite(dip_lo), dip_lo, 0), dip_hi), 1e-12)
    floor = float(np.median(dens[:, int(0.8 * nb):])) + 1e-12
    strong = dens[idx, peak] > 30.0 * floor
    # parabolic refinement of the peak radius (on the whitened density)
    p0, p1, p2 = (white[idx, np.clip(peak + d, 0, nb - 1)] for d in (-1, 0, 1))
    den = p0 - 2 * p1 + p2
    offs = np.where(np.abs(den) > 1e-12, 0.5 * (p0 - p2) / np.where(den == 0, 1, den), 0.0)
    per = block / np.clip(peak + np.clip(offs, -0.5, 0.5), 1e-3, None)
    score = np.where(strong, np.clip(np.log10(np.maximum(ratio, 1e-12)) / 1.2, 0, 1), 0.0)
    cy = np.arange(ny) * step + block // 2
    cx = np.arange(nx) * step + block // 2
    cc, rr = np.meshgrid(cx, cy)
    if not with_orientation:
        return (score.reshape(ny, nx).astype(np.float32), per.reshape(ny, nx).astype(np.float32),
                np.stack([cc, rr], axis=-1))
    # the peak's direction: power-weighted doubled angle over the ring within a bin of the peak
    ring = np.abs(r_bin.ravel()[None, :] - peak[:, None]) <= 1                       # (blocks, cells)
    ang = np.exp(2j * np.arctan2(np.broadcast_to(fy, r_bin.shape), np.broadcast_to(fx, r_bin.shape))).ravel()
    z = (power.reshape(len(blocks), -1) * ring) @ ang
    z = z / np.maximum(np.abs(z), 1e-12)
    return (score.reshape(ny, nx).astype(np.float32), per.reshape(ny, nx).astype(np.float32),
            np.stack([cc, rr], axis=-1), z.reshape(ny, nx))


def _colour_clusters(lab: np.ndarray, k: int, rng_seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """k-means clusters of (N, 3) Lab pixels (at most 4000 of them, deterministic): (k, 3)
    centres and (k,) variances (mean squared distance to the centre, floored)."""
    if len(lab) > 4000:
        lab = lab[np.random.default_rng(rng_seed).choice(len(lab), 4000, replace=False)]
    k = max(1, min(k, len(lab) // 10))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(rng_seed)
    _, labels, centres = cv2.kmeans(lab.astype(np.float32), k, None, crit, 2, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    var = np.array([np.mean(np.sum((lab[labels == i] - centres[i]) ** 2, axis=1)) if np.any(labels == i)
                    else 1.0 for i in range(k)])
    return centres.astype(np.float64), np.maximum(var, 12.0)


def _cluster_distance(lab: np.ndarray, clusters) -> np.ndarray:
    """Smallest variance-normalised squared distance of each pixel to the clusters (plus the log
    of the variance, a Gaussian's normalisation)."""
    centres, var = clusters
    d = np.sum((lab[:, None, :] - centres[None, :, :]) ** 2, axis=2) / var[None, :] + 3 * np.log(var)[None, :]
    return d.min(axis=1)


def _largest(mask: np.ndarray, touching: np.ndarray | None = None) -> np.ndarray:
    """The largest component of ``mask`` (or the one overlapping ``touching`` most), holes filled."""
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros(mask.shape, bool)
    weights = touching if touching is not None else mask
    sizes = ndimage.sum(weights, lab, index=np.arange(1, n + 1))
    return fill_mask_holes(lab == 1 + int(np.argmax(sizes)))


def segment_finger(rgb: np.ndarray, *, coarse_side: int = COARSE_SIDE,
                   min_strength: float = 0.25) -> tuple[np.ndarray, float]:
    """The finger in a photo, against any background.

    1. Ridge texture on a reduced image (:func:`ridge_texture`): the largest group of blocks
       with a clear spectral peak is the seed; its median period is the finger's. A seed whose
       ridges all run one way (:data:`MAX_PARALLEL`) is stripes, not a finger.
    2. The finger's core: blocks with some texture (score >= 0.6 ``min_strength``) at that
       period (within 30 %), closed over gaps of one or two blocks (creases, highlights) and
       joined to the seed.
    3. Colour: the core's unsaturated pixels (3 k-means clusters in Lab) against the pixels far
       from it (6 clusters: a background is many objects) extend the core to the silhouette,
       where foreshortened or blurred ridges lose their texture (within a band of 0.35 of the
       core's size around it).

    Parameters
    ----------
    rgb : (H, W, 3) uint8.
    coarse_side : long side of the image the colour is classified on (pixels).
    min_strength : texture score of a seed block.

    Returns
    -------
    mask : (H, W) bool, all False when no finger was found.
    period : ridge period in photo pixels from the texture (NaN when no finger).
    """
    h, w = rgb.shape[:2]
    empty = np.zeros((h, w), bool), float("nan")
    # texture on an image of short side TEXTURE_SIDE: a finger 20-80 % of the short side wide
    # has ridges 3.5-15 px apart there, whatever the camera's resolution
    g = max(1.0, min(h, w) / float(TEXTURE_SIDE))
    mw, mh = max(1, int(round(w / g))), max(1, int(round(h / g)))
    mid = cv2.resize(_grey(rgb), (mw, mh), interpolation=cv2.INTER_AREA)
    block, step = 64, 32
    score, per, _, orient = ridge_texture(mid, block=block, step=step,
                                          periods=(max(3.0, MIN_PHOTO_PERIOD_PX / g), 16.0),
                                          with_orientation=True)
    if score.size == 0:
        return empty
    seed = _largest(score >= min_strength)
    if seed.sum() < 6:
        return empty
    # ridges curve over a finger (loops, whorls, arches); stripes of cloth, blinds or a keyboard
    # keep one direction: a seed whose directions all agree is not a finger
    if np.abs(np.mean(orient[seed])) > MAX_PARALLEL:
        return empty
    p0 = float(np.median(per[seed]))
    agree = (score >= 0.6 * min_strength) & (np.abs(per / p0 - 1.0) < 0.3)
    closed = ndimage.binary_closing(agree | seed, structure=np.ones((3, 3)), iterations=2,
                                    border_value=0)
    region = _largest(closed | seed, touching=seed)
    # block grid -> the reduced image: block (i, j) owns the step x step cell at its centre
    cells = np.kron(region.astype(np.uint8), np.ones((step, step), np.uint8))
    core_mid = np.zeros((mh, mw), np.uint8)
    o = block // 2 - step // 2
    ch, cw = min(cells.shape[0], mh - o), min(cells.shape[1], mw - o)
    core_mid[o:o + ch, o:o + cw] = cells[:ch, :cw]
    f = max(1.0, max(h, w) / float(coarse_side))
    sw, sh = max(1, int(round(w / f))), max(1, int(round(h / f)))
    small = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA)
    core = cv2.resize(core_mid, (sw, sh), interpolation=cv2.INTER_NEAREST) > 0
    reach = max(2, int(round(0.35 * np.sqrt(core.sum()))))
    band = cv2.distanceTransform((~core).astype(np.uint8), cv2.DIST_L2, 3) <= reach
    lab = cv2.cvtColor(small, cv2.COLOR_RGB2LAB).astype(np.float32).reshape(-1, 3)
    unsat = (_min_channel(small) < SATURATED).ravel()
    fg, bg = core.ravel() & unsat, ~band.ravel()
    finger = core
    if fg.sum() >= 40 and bg.sum() >= 60:
        # several colours each: skin under shading, and a background of many objects
        ring = np.flatnonzero(band.ravel() & ~core.ravel())
        like = _cluster_distance(lab[ring], _colour_clusters(lab[fg], 3)) < \
            _cluster_distance(lab[ring], _colour_clusters(lab[bg], 6))
        finger = core.copy()
        finger.ravel()[ring[like]] = True
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        finger = cv2.morphologyEx(finger.astype(np.uint8), cv2.MORPH_OPEN, k) > 0
        finger = _largest(finger | core, touching=core)
    mask = cv2.resize(finger.astype(np.uint8), (w, h), interpolation=cv2.INTER_LINEAR) > 0
    return mask, p0 * g


# ---------------------------------------------------------------------------------- enhancement

def _min_channel(rgb: np.ndarray) -> np.ndarray:
    r, g, b = cv2.split(rgb)
    return cv2.min(cv2.min(r, g), b)


def highlight_mask(rgb: np.ndarray, grow_px: int = 3) -> np.ndarray:
    """Saturated pixels (every channel >= :data:`SATURATED`: white specular highlights, where the
    photo shows no ridges), grown by ``grow_px``. Bright skin often clips its red channel
    alone; the green and blue channels still carry the ridges there."""
    sat = (_min_channel(rgb) >= SATURATED).astype(np.uint8)
    if grow_px > 0 and sat.any():
        sat = cv2.dilate(sat, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1,) * 2))
    return sat > 0


def crease_mask(grey: np.ndarray, valid: np.ndarray, period_px: float, *, threshold: float = 4.0,
                min_length_periods: float = 6.0) -> np.ndarray:
    """Skin creases: long dark lines that remain once the ridges are blurred away (Gaussian of
    0.6 period leaves 0.1 % of a ridge's contrast). A pixel is on a line where the Hessian of
    the blurred image (at one period) has one large positive eigenvalue, ``threshold`` times
    its median over the finger, and a small other one (at most a third: round blotches of
    skin tone have two); components shorter than ``min_length_periods`` are dropped; the rest
    is grown by half a period. Creases cut ridges into false endings; they are left out like
    highlights.

    Parameters
    ----------
    grey : (H, W) float32 photo grey; valid : (H, W) bool finger pixels; period_px : ridge period.

    Returns
    -------
    (H, W) bool.
    """
    if valid.sum() < 100:
        return np.zeros(valid.shape, bool)
    low = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), period_px)
    gxx = cv2.Sobel(low, cv2.CV_32F, 2, 0, ksize=5)
    gyy = cv2.Sobel(low, cv2.CV_32F, 0, 2, ksize=5)
    gxy = cv2.Sobel(low, cv2.CV_32F, 1, 1, ksize=5)
    tr, det = gxx + gyy, gxx * gyy - gxy * gxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0))
    l1, l2 = tr / 2 + disc, tr / 2 - disc                    # l1 >= l2; a dark line: l1 >> |l2|
    size = int(2 * round(1.5 * period_px) + 1)
    inner = cv2.erode(valid.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))) > 0
    ref = float(np.median(np.abs(l1[inner]))) if inner.sum() > 100 else float(np.median(np.abs(l1[valid])))
    lines = (l1 > threshold * max(ref, 1e-6)) & (np.abs(l2) < l1 / 3) & inner
    n, lab, stats, _ = cv2.connectedComponentsWithStats(lines.astype(np.uint8), connectivity=8)
    if n > 1:
        diag = np.hypot(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT])
        long_enough = np.zeros(n, bool)
        long_enough[1:] = diag >= min_length_periods * period_px
        lines = long_enough[lab]
    grow = max(1, int(round(0.5 * period_px)))
    return cv2.dilate(lines.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1,) * 2)) > 0


def ridge_channel_weights(rgb: np.ndarray, mask: np.ndarray, period_px: float) -> np.ndarray:
    """(3,) weights of R, G, B for the grey image with the most ridge contrast: the first
    principal component of the band-passed channels over the finger (skin tones and lighting
    change which channel carries the ridges), signed to correlate with the luminance.

    Parameters
    ----------
    rgb : (h, w, 3) uint8 (a reduced photo is enough); mask : (h, w) bool finger pixels.
    period_px : ridge period in pixels of ``rgb``.
    """
    lum = np.array([0.299, 0.587, 0.114])
    if mask.sum() < 100:
        return lum.astype(np.float32)
    img = rgb.astype(np.float32)
    bp = (cv2.GaussianBlur(img, (0, 0), max(period_px / 6.0, 0.5))
          - cv2.GaussianBlur(img, (0, 0), max(period_px, 1.0))).reshape(-1, 3)[mask.ravel()]
    _, vecs = np.linalg.eigh(np.cov(bp.T))
    w = vecs[:, -1]
    w = w if w @ lum >= 0 else -w
    return (w / np.abs(w).sum()).astype(np.float32)


def smooth(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur; wide ones (sigma >= 6 px) on a half-size image (8 times fewer operations,
    the result is as smooth as the blur)."""
    if sigma < 6.0 or min(img.shape[:2]) < 16:
        return cv2.GaussianBlur(img, (0, 0), sigma)
    h, w = img.shape[:2]
    half = cv2.resize(img, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
    half = cv2.GaussianBlur(half, (0, 0), sigma / 2.0)
    return cv2.resize(half, (w, h), interpolation=cv2.INTER_LINEAR)


def normalise_contrast(img: np.ndarray, valid: np.ndarray, period_px: float,
                       floor: float = 0.25) -> np.ndarray:
    """Remove shading and equalise the ridge contrast: subtract the local mean (Gaussian of one
    period) and divide by the local standard deviation (two periods), both as normalised
    convolutions over ``valid`` pixels (highlights and the background do not leak in). The
    divisor is at least ``floor`` times its median over ``valid``, so that flat skin or
    background does not become amplified noise.
    Returns float32 (H, W), about unit variance where the ridges are, 0 outside ``valid``."""
    rr, cc = np.nonzero(np.any(valid, axis=1))[0], np.nonzero(np.any(valid, axis=0))[0]
    if len(rr) == 0:
        return np.zeros(valid.shape, np.float32)
    m = int(np.ceil(4 * period_px))
    r0, r1 = max(0, rr[0] - m), min(valid.shape[0], rr[-1] + 1 + m)
    c0, c1 = max(0, cc[0] - m), min(valid.shape[1], cc[-1] + 1 + m)
    if (r1 - r0) * (c1 - c0) < 0.8 * valid.size:      # work on the valid pixels' box only
        out = np.zeros(valid.shape, np.float32)
        out[r0:r1, c0:c1] = normalise_contrast(img[r0:r1, c0:c1], valid[r0:r1, c0:c1], period_px, floor)
        return out
    v = valid.astype(np.float32)
    x = np.where(valid, img, 0).astype(np.float32)

    def nblur(a, s):
        return smooth(a, s) / np.maximum(smooth(v, s), 1e-3)

    hp = np.where(valid, x - nblur(x, period_px), 0).astype(np.float32)
    sd = np.sqrt(np.maximum(nblur(hp * hp, 2.0 * period_px), 1e-6))
    if valid.any():
        sd = np.maximum(sd, floor * float(np.median(sd[valid])))
    return np.where(valid, hp / sd, 0).astype(np.float32)


def photo_period(grey: np.ndarray, mask: np.ndarray, guess_px: float) -> float:
    """Median ridge period (photo pixels) of the strongest half of the blocks over the finger,
    searched within 0.7-1.4 times ``guess_px`` (the segmentation's texture period) on blocks
    of about four periods (4.5-32 px on 64 px blocks when ``guess_px`` is NaN); NaN when fewer
    than 3 blocks."""
    if np.isfinite(guess_px):
        block = int(2 ** np.ceil(np.log2(max(32.0, 4.0 * guess_px))))
        lo, hi = 0.7 * guess_px, 1.4 * guess_px
    else:
        block, lo, hi = 64, MIN_PHOTO_PERIOD_PX, 32.0
    per, strength = block_periods(grey, mask, block=block, step=block // 2, min_period=lo, max_period=hi)
    if per.size < 3:
        return float("nan")
    return float(np.median(per[strength >= np.median(strength)]))


def finger_width_px(mask: np.ndarray) -> float:
    """Median width of the finger across its long axis (pixels), from the mask's principal axes."""
    rr, cc = np.nonzero(mask)
    if len(rr) < 10:
        return float("nan")
    pts = np.stack([cc, rr], axis=1).astype(np.float64)
    pts -= pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(pts.T))
    across = pts @ vecs[:, 0]
    along = pts @ vecs[:, 1]
    bins = np.round(along).astype(np.int64)
    lo = ndimage.minimum(across, bins, np.unique(bins))
    hi = ndimage.maximum(across, bins, np.unique(bins))
    widths = np.asarray(hi) - np.asarray(lo)
    return float(np.median(widths[widths > np.percentile(widths, 50)]))


def preprocess_photo(rgb: np.ndarray, *, target_period_px: float | None = None,
                     finger_width_mm: float | None = None, ppi: float = DEFAULT_PPI,
                     ridges_bright: bool = True, finger_mask: np.ndarray | None = None) -> PreprocessedPhoto:
    """Segment, enhance and rescale a finger photo into a contact-like 500 ppi image.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 photo (or (H, W) grey).
    target_period_px : ridge period the output should have (pixels at ``ppi``), e.g. the one
        measured on the finger's unwrapped 3D image; default 0.47 mm at ``ppi``.
    finger_width_mm : the finger's width (from its 3D model), used for the scale when the photo's
        ridge period cannot be measured.
    ppi : resolution of the output (500).
    ridges_bright : the photo's ridges are brighter than its valleys (true under diffuse light;
        the 3D registration checks it against the 3D finger and corrects the bridged image).
    finger_mask : a known finger mask (photo pixels) to use instead of the segmentation.

    Returns
    -------
    PreprocessedPhoto (``image`` None and ``reason`` set when the photo cannot be used).

    Raises
    ------
    ImageError
        Not an image array.
    """
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    arr = np.asarray(rgb)
    if arr.ndim == 2:
        arr = np.repeat(arr[..., None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.dtype != np.uint8:
        raise ImageError(f"a photo is an (H, W, 3) uint8 RGB array, got {arr.shape} {arr.dtype}")
    arr = np.ascontiguousarray(arr[..., :3])
    h, w = arr.shape[:2]
    nothing = np.zeros((h, w), bool)

    def reject(reason, mask=nothing, period=float("nan"), sat=0.0):
        t["total"] = time.perf_counter() - t0
        return PreprocessedPhoto(None, mask, 1.0, np.zeros(2), period, "none", sat, reason=reason, timings=t)

    if min(h, w) < 64:
        return reject(f"photo of {w}x{h} pixels is too small: a finger needs a few hundred pixels "
                      "across (ridges at least 5 pixels apart)")
    target = float(target_period_px) if target_period_px else TYPICAL_PERIOD_MM * ppi / MM_PER_INCH
    sat_all = highlight_mask(arr, grow_px=0)
    if finger_mask is None:
        mask, tex_period = segment_finger(arr)
    else:
        mask, tex_period = np.asarray(finger_mask, bool), float("nan")
    t["segment"] = time.perf_counter() - t0
    area = int(mask.sum())
    sat_fraction = float(sat_all[mask].mean()) if area else float(sat_all.mean())
    overexposed = (f"over-exposed: {100 * sat_all.mean():.0f} % of the photo is saturated white; "
                   "lower the exposure or the light")
    if area == 0:
        if sat_all.mean() > MIN_SATURATED_SCENE:
            return reject(overexposed, sat=float(sat_all.mean()))
        return reject("no finger found in the photo: no region with ridge texture (an empty or "
                      "unfocused scene, or ridges too fine to resolve)")
    if sat_fraction > MAX_SATURATED_FRACTION:
        return reject(f"over-exposed: {100 * sat_fraction:.0f} % of the finger is saturated; lower "
                      "the exposure or the light", mask, sat=sat_fraction)
    t1 = time.perf_counter()
    ys, xs = np.nonzero(mask)
    pad = 16
    y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + 1 + pad)
    x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + 1 + pad)
    crop, cmask = arr[y0:y1, x0:x1], mask[y0:y1, x0:x1]
    grey = _grey(crop)
    period = photo_period(grey, cmask, tex_period)
    if not np.isfinite(period):
        period = tex_period
    method = "period"
    if np.isfinite(period):
        scale = target / period
    elif finger_width_mm:
        method = "size"
        scale = ppi / MM_PER_INCH * finger_width_mm / finger_width_px(cmask)
    else:
        method = "typical"
        scale = 1.0
    t["period"] = time.perf_counter() - t1
    if np.isfinite(period) and period < MIN_PHOTO_PERIOD_PX:
        return reject(f"ridges too fine: {period:.1f} pixels a period, at least "
                      f"{MIN_PHOTO_PERIOD_PX:g} are needed; come closer or use a higher resolution",
                      mask, period, sat_fraction)
    t1 = time.perf_counter()
    highlights_full = np.zeros((h, w), bool)
    highlights = highlight_mask(crop)
    photo_period_px = period if np.isfinite(period) else target / scale
    highlights |= crease_mask(grey, cmask & ~highlights, photo_period_px)
    highlights_full[y0:y1, x0:x1] = highlights
    valid = cmask & ~highlights
    # channel weights on a half-size crop (the band-pass is linear: weigh first, filter after)
    half = cv2.resize(crop, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    hvalid = cv2.resize(valid.astype(np.uint8), (half.shape[1], half.shape[0]),
                        interpolation=cv2.INTER_NEAREST) > 0
    weights = ridge_channel_weights(half, hvalid, 0.5 * target / scale)
    pchan = crop.astype(np.float32) @ weights
    out_w, out_h = max(1, int(round(crop.shape[1] * scale))), max(1, int(round(crop.shape[0] * scale)))
    if scale < 1.0:
        pchan = cv2.GaussianBlur(pchan, (0, 0), 0.5 / scale)
    # exact similarity (pixel centres): q = scale * (p + 0.5) - 0.5
    warp = np.array([[scale, 0.0, 0.5 * scale - 0.5], [0.0, scale, 0.5 * scale - 0.5]])
    small = cv2.warpAffine(pchan, warp, (out_w, out_h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT)
    smask = cv2.warpAffine(valid.astype(np.uint8), warp, (out_w, out_h), flags=cv2.INTER_NEAREST) > 0
    fmask = cv2.warpAffine(cmask.astype(np.uint8), warp, (out_w, out_h), flags=cv2.INTER_NEAREST) > 0
    norm = normalise_contrast(small, smask, target)
    sign = -1.0 if ridges_bright else 1.0           # output: dark ridges
    pixels = np.clip(128.0 + sign * 42.0 * norm, 0, 255).astype(np.uint8)
    pixels[~smask] = 255 if ridges_bright else 0
    pixels[fmask & ~smask] = 128
    t["enhance"] = time.perf_counter() - t1
    if int(smask.sum()) < MIN_FINGER_AREA_PX * (ppi / DEFAULT_PPI) ** 2:
        if sat_all.mean() > MIN_SATURATED_SCENE:
            return reject(overexposed, mask, period, float(sat_all.mean()))
        return reject(f"the finger is too small in the photo: {int(smask.sum())} usable pixels at "
                      f"{ppi:g} ppi (about {MIN_FINGER_AREA_PX} are needed); come closer",
                      mask, period, sat_fraction)
    image = FingerImage(pixels, ppi=ppi, modality=ImageModality.CONTACTLESS, mask=smask)
    t["total"] = time.perf_counter() - t0
    return PreprocessedPhoto(image, mask, float(scale), np.array([x0, y0], float), float(period),
                             method, sat_fraction, "bright" if ridges_bright else "dark", None, t, weights,
                             highlights_full)
