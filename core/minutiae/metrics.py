"""Verification error rates from genuine and impostor scores: FMR/FNMR curves, EER, FMR100.

Scores are similarities (higher = more alike); a comparison is accepted when score >= t.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError


@dataclass
class DET:
    """Error rates at every distinct threshold.

    Attributes
    ----------
    thresholds : (T,) float64 ascending (the distinct scores, then +inf).
    fmr : (T,) fraction of impostor scores >= threshold (non-increasing).
    fnmr : (T,) fraction of genuine scores < threshold (non-decreasing).
    """

    thresholds: np.ndarray
    fmr: np.ndarray
    fnmr: np.ndarray


def _scores(x, name: str) -> np.ndarray:
    a = np.asarray(x, float).ravel()
    if a.size == 0:
        raise InputError(f"no {name} scores")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} scores must be finite")
    return a


def det_curve(genuine, impostor) -> DET:
    """FMR and FNMR at every distinct threshold (vectorised with searchsorted).

    Parameters
    ----------
    genuine, impostor : (G,), (I,) similarity scores.

    Returns
    -------
    DET.
    """
    g = np.sort(_scores(genuine, "genuine"))
    i = np.sort(_scores(impostor, "impostor"))
    t = np.concatenate([np.unique(np.concatenate([g, i])), [np.inf]])
    fnmr = np.searchsorted(g, t, side="left") / g.size
    fmr = 1.0 - np.searchsorted(i, t, side="left") / i.size
    return DET(t, fmr, fnmr)


def eer(genuine, impostor) -> float:
    """Equal error rate as FVC defines it (Maio et al. 2002).

    With t1 the highest threshold where FNMR <= FMR and t2 the lowest where FNMR >= FMR,
    EER is the mean of FMR and FNMR at whichever of the two has the smaller sum.

    Returns
    -------
    float in [0, 1].
    """
    d = det_curve(genuine, impostor)
    le = np.nonzero(d.fnmr <= d.fmr)[0]
    ge = np.nonzero(d.fnmr >= d.fmr)[0]
    t1, t2 = le[-1], ge[0]                       # both exist: fnmr starts at 0, ends at 1
    s1 = d.fnmr[t1] + d.fmr[t1]
    s2 = d.fnmr[t2] + d.fmr[t2]
    return float(min(s1, s2) / 2)


def fnmr_at_fmr(genuine, impostor, target: float) -> float:
    """Lowest FNMR over the thresholds whose FMR is at most ``target``.

    FMR100 is ``fnmr_at_fmr(g, i, 0.01)``; FMR1000 uses 0.001.

    Returns
    -------
    float in [0, 1].
    """
    d = det_curve(genuine, impostor)
    ok = d.fmr <= target
    return float(d.fnmr[ok].min())


def fmr100(genuine, impostor) -> float:
    """FNMR at FMR <= 1% (FVC's FMR100)."""
    return fnmr_at_fmr(genuine, impostor, 0.01)
