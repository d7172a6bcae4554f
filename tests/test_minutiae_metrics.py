"""EER, FMR100 and DET points on small score sets whose answers are worked out by hand.

Scores are similarities; a comparison is accepted when score >= threshold.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.minutiae.metrics import det_curve, eer, fmr100, fnmr_at_fmr


def test_perfect_separation():
    g, i = [0.6, 0.7, 0.9], [0.1, 0.2, 0.3]
    assert eer(g, i) == 0.0 and fmr100(g, i) == 0.0


def test_identical_distributions_give_one_half():
    s = np.linspace(0, 1, 11)
    assert eer(s, s) == pytest.approx(0.5, abs=0.05)


def test_worked_example():
    # genuine 0.2 0.5 0.6 0.9; impostor 0.1 0.3 0.4 0.55
    g, i = [0.2, 0.5, 0.6, 0.9], [0.1, 0.3, 0.4, 0.55]
    d = det_curve(g, i)
    k = np.searchsorted(d.thresholds, 0.5)
    assert d.fnmr[k] == 0.25 and d.fmr[k] == 0.25          # at t = 0.5: one of each wrong
    assert eer(g, i) == 0.25
    assert fmr100(g, i) == 0.5                            # FMR 0 needs t > 0.55: 0.2, 0.5 lost
    assert fnmr_at_fmr(g, i, 0.25) == 0.25


def test_det_curve_is_monotone_and_spans_0_to_1():
    rng = np.random.default_rng(0)
    d = det_curve(rng.normal(1, 1, 200), rng.normal(0, 1, 300))
    assert d.fmr[0] == 1.0 and d.fnmr[0] == 0.0 and d.fmr[-1] == 0.0 and d.fnmr[-1] == 1.0
    assert np.all(np.diff(d.fmr) <= 0) and np.all(np.diff(d.fnmr) >= 0)


def test_ties_between_genuine_and_impostor_scores():
    assert eer([0.5, 0.5], [0.5, 0.5]) == pytest.approx(0.5)


def test_bad_scores_are_a_typed_error():
    with pytest.raises(InputError):
        eer([], [0.1])
    with pytest.raises(InputError):
        eer([np.nan], [0.1])
