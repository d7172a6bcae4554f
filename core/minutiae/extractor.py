"""The minutiae extractor interface, its registry, and fpstation's open extractor.

Other extractors (an onnxruntime model, a commercial SDK) subclass :class:`MinutiaeExtractor`
and register under a name; callers pick one with :func:`get_extractor`.
"""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace
from typing import Callable

import cv2
import numpy as np

from core.errors import ImageError, InputError, PipelineError
from core.image import FingerImage, ImageModality
from core.minutia import Minutia, MinutiaType
from core.minutiae import postprocess as pp
from core.minutiae.binarize import binarize, thin
from core.minutiae.clarity import ridge_clarity
from core.minutiae.detect import crossing_number, detect
from core.minutiae.enhance import enhance_foreground
from core.minutiae.frequency import ridge_period
from core.minutiae.orientation import orientation_field
from core.minutiae.segmentation import band_ratio, normalise, ridge_foreground, segment


@dataclass(frozen=True)
class ExtractionParams:
    """The documented parameter set of the open extractor, per modality.

    Lengths are pixels at 500 ppi and are scaled by ``ppi / 500`` for other resolutions;
    ratios are relative to the measured ridge period T.

    Attributes
    ----------
    ridges_dark : contact prints have dark ridges (inverted first); 3D renders bright ridges.
    use_image_mask : restrict the foreground to ``FingerImage.mask`` when it is set.
    seg_block, seg_threshold, seg_erode : segmentation (see :func:`segmentation.segment`).
    grad_sigma, orient_sigma : orientation field smoothing (pixels).
    default_period, min_period, max_period : ridge period prior and admissible range (pixels).
    gabor_bins : orientation bins of the Gabor bank.
    gabor_across, gabor_along : Gabor envelope widths as fractions of T.
    min_blob : smallest ridge blob / valley hole kept by binarisation (pixels^2 at 500 ppi).
    border : minutiae closer than this to the foreground border are dropped (pixels).
    border_reach : endings whose ridge, carried on past the ending, leaves the foreground within
        this many ridge periods are dropped (the boundary cuts ridges into such endings);
        0 turns the rule off.
    spur_len, bridge_len, gap_len : false-minutia rules as fractions of T.
    cluster_radius, cluster_max : a minutia with more than ``cluster_max`` others within
        ``cluster_radius`` x T is dropped.
    direction_len : trace length used for directions, fraction of T.
    min_coherence : minutiae where the orientation coherence is below this are dropped.
    min_area : a foreground smaller than this (pixels^2 at 500 ppi) gives no minutiae.
    min_side, max_pixels : smallest image side (pixels at 500 ppi) and the largest image
        (pixels, unscaled) the extractor accepts.
    min_ppi, max_ppi : resolutions the parameter set works at; outside them (a 72 or 96 dpi
        tag written by an image editor, say) the image gets no minutiae and a reason.
    max_candidates : more raw crossing-number candidates than this per 100 000 foreground
        pixels (at 500 ppi) means the image is not a fingerprint (a finger has a few hundred).
    max_minutiae : at most this many minutiae are returned, the best quality first (255 is the
        most an ISO/IEC 19794-2 view can hold).
    seg_band : once the period T is known, the foreground keeps only where the share of the
        local energy at ridge frequencies (:func:`segmentation.band_ratio`, window
        ``seg_band_window`` x T) exceeds this (0: off).
    clarity_sigma : window of the ridge-clarity map (:mod:`clarity`), fraction of T; 0 turns
        the clarity map off.
    seg_clarity : the foreground keeps only areas of smoothed clarity above this (0: off).
    min_clarity : minutiae where the clarity is below this are dropped (-1: off).
    quality_from : "coherence" (quality 100 sqrt(coherence)) or "clarity" (100 x clarity),
        either times the border factor.
    min_response : a mean Gabor response (absolute, over the foreground) below this means
        there are no ridges at the ridge period (a pattern finer than ridges, or flat noise):
        the image gets no minutiae instead of minutiae of numerical noise (0: off). A clean
        unit ridge gives about 1; the weakest of 110 FVC prints sampled over the six sets 0.20.
    """

    ridges_dark: bool = True
    use_image_mask: bool = False
    seg_block: int = 16
    seg_threshold: float = 0.25
    seg_erode: int = 2
    grad_sigma: float = 1.0
    orient_sigma: float = 9.0
    default_period: float = 9.0
    min_period: float = 5.0
    max_period: float = 15.0
    gabor_bins: int = 16
    gabor_across: float = 0.35
    gabor_along: float = 0.7
    min_blob: int = 20
    border: float = 3.0
    border_reach: float = 1.0
    spur_len: float = 1.0
    bridge_len: float = 1.2
    gap_len: float = 1.3
    cluster_radius: float = 1.0
    cluster_max: int = 2
    direction_len: float = 1.6
    min_coherence: float = 0.15
    min_area: int = 4000
    min_side: int = 48
    max_pixels: int = 4_000_000
    min_ppi: float = 250.0
    max_ppi: float = 2000.0
    max_candidates: int = 1500
    max_minutiae: int = 255
    seg_band: float = 0.0
    seg_band_window: float = 1.5
    clarity_sigma: float = 0.0
    seg_clarity: float = 0.0
    min_clarity: float = -1.0
    quality_from: str = "coherence"
    min_response: float = 0.0


CONTACT = ExtractionParams()
UNWRAPPED_3D = replace(CONTACT, ridges_dark=False, use_image_mask=True, border=5.0)
CONTACTLESS = replace(CONTACT, use_image_mask=True, seg_threshold=0.2, min_coherence=0.2)

# Contact prints also drop textured background by the ridge-band share (chosen on the six FVC
# sets, docs/pipeline/minutiae.md). The two sets above keep seg_band 0: it cost recall on the
# phantom's unwrapped scans (fpstation eval extract) and is not measured on contactless photos;
# min_response is likewise measured on contact prints only (ten times below the weakest).
CONTACT = replace(CONTACT, seg_band=0.4, min_response=0.02)

PARAMS_BY_MODALITY: dict[ImageModality, ExtractionParams] = {
    ImageModality.CONTACT: CONTACT,
    ImageModality.OTHER: CONTACT,
    ImageModality.UNWRAPPED_3D: UNWRAPPED_3D,
    ImageModality.VISUALISED_3D: UNWRAPPED_3D,
    ImageModality.CONTACTLESS: CONTACTLESS,
}


@dataclass
class ExtractionResult:
    """What an extractor returns.

    Attributes
    ----------
    minutiae : list of Minutia (pixels of the input image, direction convention of core.minutia).
    quality : overall image quality 0-100 (0 when nothing could be extracted).
    reason : None, or why the list is empty or short (for the operator).
    shape : (H, W) of the input image; ppi : its resolution.
    mask, orientation, coherence, enhanced, skeleton : (H, W) maps, or None (extractors that do
        not make them). orientation is the ridge flow as an image angle modulo pi.
    period : ridge period in pixels (NaN when unknown).
    timings : seconds per step.
    """

    minutiae: list[Minutia]
    quality: float
    reason: str | None
    shape: tuple[int, int]
    ppi: float
    mask: np.ndarray | None = None
    orientation: np.ndarray | None = None
    coherence: np.ndarray | None = None
    enhanced: np.ndarray | None = None
    skeleton: np.ndarray | None = None
    period: float = float("nan")
    timings: dict = field(default_factory=dict)


class MinutiaeExtractor(ABC):
    """Base class of every extractor: validation, timing and error translation live here.

    Subclasses implement :meth:`_extract` only.
    """

    name = "abstract"

    def extract(self, image: FingerImage) -> ExtractionResult:
        """Minutiae of one image.

        Parameters
        ----------
        image : FingerImage.

        Returns
        -------
        ExtractionResult (an empty minutiae list with ``reason`` set when the image has no
        usable ridge area).

        Raises
        ------
        ImageError : not a FingerImage, or an image too large to process.
        PipelineError : the extractor failed on valid input.
        """
        if not isinstance(image, FingerImage):
            raise ImageError(f"extract() takes a FingerImage, got {type(image).__name__}")
        start = time.perf_counter()
        try:
            result = self._extract(image)
        except (InputError, PipelineError):
            raise
        except (cv2.error, MemoryError, ValueError, IndexError) as exc:
            raise PipelineError(f"minutiae extraction ({self.name}) failed: {exc}") from exc
        result.timings.setdefault("total", time.perf_counter() - start)
        return result

    @abstractmethod
    def _extract(self, image: FingerImage) -> ExtractionResult:
        """Extract from a validated FingerImage."""


_REGISTRY: dict[str, Callable[..., MinutiaeExtractor]] = {}


def register_extractor(name: str):
    """Class decorator: make an extractor available to :func:`get_extractor` under ``name``."""
    def deco(cls):
        _REGISTRY[name] = cls
        cls.name = name
        return cls
    return deco


def available_extractors() -> list[str]:
    """Names :func:`get_extractor` knows."""
    return sorted(_REGISTRY)


def get_extractor(name: str = "fpstation", **kwargs) -> MinutiaeExtractor:
    """An extractor by name (``kwargs`` go to its constructor).

    Raises
    ------
    InputError : unknown name.
    """
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise InputError(f"unknown minutiae extractor {name!r}; "
                         f"known: {', '.join(available_extractors())}") from None
    return factory(**kwargs)


def _empty(image: FingerImage, reason: str, **maps) -> ExtractionResult:
    return ExtractionResult([], 0.0, reason, image.shape, image.ppi, **maps)


def refuse_unworkable(image: FingerImage, p: ExtractionParams) -> ExtractionResult | None:
    """The checks every extractor makes before working on ``image`` with the set ``p``: an
    empty result (with its reason) when the resolution is outside ``p``'s range, else None.

    Raises
    ------
    ImageError : more than ``p.max_pixels`` pixels.
    """
    h, w = image.shape
    if h * w > p.max_pixels:
        raise ImageError(f"image of {w}x{h} pixels is larger than the {p.max_pixels} "
                         "pixels a finger image can have; crop it to the finger first")
    if not p.min_ppi <= image.ppi <= p.max_ppi:
        return _empty(image, f"resolution {image.ppi:g} ppi is outside the {p.min_ppi:g}-"
                             f"{p.max_ppi:g} ppi this extractor works at; give the sensor's "
                             "resolution (--ppi) or resample the image")
    return None


@register_extractor("fpstation")
class FpstationExtractor(MinutiaeExtractor):
    """The open extractor: segmentation, orientation, frequency, Gabor enhancement,
    binarisation, thinning, crossing number, false-minutia removal.

    Parameters
    ----------
    params : ExtractionParams to use for every image, or None to choose by the image's
        modality from :data:`PARAMS_BY_MODALITY`.
    keep_maps : keep the intermediate maps in the result (for display and debugging).
    """

    def __init__(self, params: ExtractionParams | None = None, keep_maps: bool = True):
        self.params = params
        self.keep_maps = keep_maps

    def params_for(self, image: FingerImage) -> ExtractionParams:
        """The parameter set used for ``image``."""
        return self.params or PARAMS_BY_MODALITY.get(image.modality, CONTACT)

    def _extract(self, image: FingerImage) -> ExtractionResult:
        p = self.params_for(image)
        s = image.ppi / 500.0
        refused = refuse_unworkable(image, p)
        if refused is not None:
            return refused
        h, w = image.shape
        if min(h, w) < p.min_side * s:
            return _empty(image, f"image of {w}x{h} pixels is too small for minutiae "
                                 f"(at least {int(p.min_side * s)} pixels a side)")
        t = {}
        t0 = time.perf_counter()
        img = normalise(image.pixels, p.ridges_dark)
        prior = image.mask if (p.use_image_mask and image.mask is not None) else None
        mask = segment(img, block=max(4, int(round(p.seg_block * s))), threshold=p.seg_threshold,
                       erode=int(round(p.seg_erode * s)), prior=prior)
        t["segment"] = time.perf_counter() - t0
        if mask.sum() < p.min_area * s * s:
            return _empty(image, "no ridge area found (blank, constant or unfocused image)",
                          mask=mask if self.keep_maps else None)
        t0 = time.perf_counter()
        theta, coh = orientation_field(img, p.grad_sigma * s, p.orient_sigma * s)
        t["orientation"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        period = ridge_period(img, mask, default=p.default_period * s,
                              block=2 * int(round(16 * s)), step=int(round(16 * s)),
                              min_period=p.min_period * s, max_period=p.max_period * s)
        t["frequency"] = time.perf_counter() - t0
        if p.seg_band > 0:
            t0 = time.perf_counter()
            ratio = band_ratio(img, period, p.seg_band_window * period)
            mask = ridge_foreground(mask, ratio, p.seg_band, max(4, int(round(p.seg_block * s))))
            t["segment"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        enhanced = enhance_foreground(img, theta, mask, period, n_bins=p.gabor_bins,
                                      sigma_across=p.gabor_across * period,
                                      sigma_along=p.gabor_along * period)
        t["enhance"] = time.perf_counter() - t0
        if p.min_response > 0 and float(np.mean(np.abs(enhanced[mask]))) < p.min_response:
            return _empty(image, "no ridges at the ridge period (a pattern finer than ridges, "
                                 "or noise): not a fingerprint",
                          mask=mask if self.keep_maps else None)
        clar = None
        if p.clarity_sigma > 0:
            t0 = time.perf_counter()
            clar = ridge_clarity(img, enhanced, p.clarity_sigma * period)
            if p.seg_clarity > 0:
                mask = ridge_foreground(mask, clar, p.seg_clarity,
                                        max(4, int(round(p.seg_block * s))))
            t["clarity"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ridges = binarize(enhanced, mask, min_area=int(p.min_blob * s * s))
        skel = thin(ridges)
        t["thin"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        cn = crossing_number(skel)
        dist = pp.border_distance(mask)
        cand = detect(skel, dist >= 2, cn)
        limit = p.max_candidates * mask.sum() / (1e5 * s * s)
        if len(cand.xy) > limit:
            return _empty(image, f"{len(cand.xy)} minutia candidates: far more ridge breaks than "
                                 "a fingerprint has (noise, text or a pattern that is not a finger)",
                          mask=mask if self.keep_maps else None)
        xy, kind, angle = self._minutiae(skel, cn, cand, dist, theta, coh, period, s, p)
        if clar is not None and p.min_clarity > -1 and len(xy):
            clear = clar[xy[:, 1], xy[:, 0]] >= p.min_clarity
            xy, kind, angle = xy[clear], kind[clear], angle[clear]
        local = clar if (clar is not None and p.quality_from == "clarity") else None
        q = pp.quality(xy, coh, dist, period, clarity=local)
        if len(xy) > p.max_minutiae:
            best = np.argsort(-q, kind="stable")[:p.max_minutiae]
            xy, kind, angle, q = xy[best], kind[best], angle[best], q[best]
        t["minutiae"] = time.perf_counter() - t0
        minutiae = [Minutia(float(x), float(y), float(-a), MinutiaType.ENDING if k == 1
                            else MinutiaType.BIFURCATION, int(qq))
                    for (x, y), k, a, qq in zip(xy, kind, angle, q)]
        overall = float(100 * np.mean(coh[mask])) if mask.any() else 0.0
        reason = None if minutiae else "no minutiae survived the false-minutia filters"
        keep = self.keep_maps
        return ExtractionResult(minutiae, overall, reason, image.shape, image.ppi,
                                mask=mask if keep else None, orientation=theta if keep else None,
                                coherence=coh if keep else None,
                                enhanced=enhanced if keep else None,
                                skeleton=skel if keep else None, period=period, timings=t)

    @staticmethod
    def _minutiae(skel, cn, cand, dist, theta, coh, period, s, p: ExtractionParams):
        """Trace and filter candidates: (N, 2) int xy, (N,) kind (1/3), (N,) image angles."""
        long_len = int(np.ceil(max(p.spur_len, p.bridge_len, p.direction_len) * period))
        tr = pp.trace_candidates(skel, cn, cand, long_len)
        angle = pp.minutia_angles(tr, theta, coh, int(round(p.direction_len * period)))
        xy, kind = tr.xy, tr.kind
        near = dist[xy[:, 1], xy[:, 0]] < p.border * s
        cut = (kind == pp.ENDING) & (near | pp.facing_border(xy, kind, angle, dist,
                                                            p.border_reach * period))
        bad = pp.spur_and_short_ridge(tr, int(round(p.spur_len * period)), cut)
        bad |= pp.bridges(tr, int(round(p.bridge_len * period)))
        bad |= pp.broken_ridges(xy, kind, angle, p.gap_len * period)
        bad |= near | cut
        bad |= coh[xy[:, 1], xy[:, 0]] < p.min_coherence
        keep = ~bad
        xy, kind, angle = xy[keep], kind[keep], angle[keep]
        cl = pp.clusters(xy, p.cluster_radius * period, p.cluster_max)
        return xy[~cl], kind[~cl], angle[~cl]
