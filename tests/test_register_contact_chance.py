"""The a-contrario acceptance of contact registration (core.register.contact.chance_matches):
the inliers chance alone gives for two templates' sizes and overlap."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import hypergeom

from core.register.align2d import fit_rigid
from core.register.contact import ContactParams, chance_matches

TOL = ContactParams().align_tol_px


def _disc(shape=(400, 400), radius=130):
    r, c = np.mgrid[:shape[0], :shape[1]]
    return (r - shape[0] / 2) ** 2 + (c - shape[1] / 2) ** 2 <= radius ** 2


def _inside(rng, mask, n):
    rows, cols = np.nonzero(mask)
    pick = rng.choice(len(rows), n, replace=False)
    return np.stack([cols[pick], rows[pick]], axis=1).astype(float)


def _chance_pairs(a, b, k):
    """A matcher that knows nothing: each of ``a`` paired with a random one of ``b``."""
    return a[:k], b[np.random.default_rng(1).permutation(len(b))[:k]]


def test_the_number_of_false_alarms_is_the_hypergeometric_tail_times_the_alignments():
    ov = _disc()
    a = _inside(np.random.default_rng(0), ov, 30)
    ch = chance_matches(12, a, a[:25], ov, TOL)
    area = int(ov.sum())
    cells = round(area / (np.pi * TOL ** 2))
    assert (ch.overlap_px, ch.cells, ch.impression_minutiae, ch.image_minutiae) == (area, cells, 30, 25)
    assert ch.expected == pytest.approx(30 * 25 / cells)
    tests = cells * 2 * np.pi * np.sqrt(area / np.pi) / TOL
    assert ch.log10_nfa == pytest.approx(np.log10(tests * hypergeom.sf(11, cells, 30, 25)))
    # minutiae outside the overlap do not count; the inliers always do
    far = np.array([[2.0, 2.0], [398.0, 3.0]])
    assert chance_matches(3, far, far, ov, TOL).impression_minutiae == 3


def test_impostor_like_alignment_is_chance_and_genuine_like_is_not():
    """Many minutiae on both sides with a dozen coinciding (the impostors the 16-inlier limit
    was set against had 10-13 inliers) is what chance gives; two dozen of 30 is not."""
    ov = _disc()
    rng = np.random.default_rng(2)
    imp = _inside(rng, ov, 50)
    img = _inside(rng, ov, 45)
    assert chance_matches(12, imp, img, ov, TOL).log10_nfa > 0.0
    gen = _inside(rng, ov, 30)
    assert chance_matches(22, gen, gen + rng.normal(0, 2, gen.shape), ov, TOL).log10_nfa < -5.0


def test_random_pairs_aligned_by_the_best_rigid_fit_stay_above_the_threshold():
    """Random minutiae, randomly paired and then aligned by the exhaustive two-point RANSAC:
    whatever alignment it finds, the number of false alarms stays above 1."""
    ov = _disc()
    limit = ContactParams().max_log10_nfa
    for seed in range(20):
        rng = np.random.default_rng(seed)
        a, b = _inside(rng, ov, 40), _inside(rng, ov, 40)
        src, dst = _chance_pairs(a, b, 20)
        fit = fit_rigid(src, dst, TOL)
        ch = chance_matches(fit.n_inliers, b, fit.apply(a), ov, TOL)
        assert ch.log10_nfa > limit, (seed, ch)


def test_the_same_minutiae_jittered_and_moved_are_accepted():
    ov = _disc()
    rng = np.random.default_rng(3)
    a = _inside(rng, ov, 30)
    ang = np.radians(12.0)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    b = (a - 200) @ rot.T + 200 + [6.0, -4.0] + rng.normal(0, 2.0, a.shape)
    fit = fit_rigid(a, b, TOL)
    ch = chance_matches(fit.n_inliers, b, fit.apply(a), ov, TOL)
    assert fit.n_inliers >= 28 and ch.log10_nfa < ContactParams().max_log10_nfa - 10
