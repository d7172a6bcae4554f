"""The extractor against ground truth: a phantom ridge pattern with known minutiae.

Checks positions, types and, above all, the direction convention of core.minutia end to end.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.image import FingerImage, ImageModality
from core.minutia import angle_difference, minutiae_to_array
from core.minutiae import get_extractor

import core.phantom.pattern as phantom   # our own module: an import error is a failure


@pytest.fixture(scope="module")
def truth_and_result():
    p = phantom.generate_ridge_pattern(1, u_range_mm=(-8, 8), w_range_mm=(0, 18),
                                       pixel_mm=25.4 / 500)
    px = np.clip(255 * (1 - p.ridges), 0, 255).astype(np.uint8)      # dark ridges, as FTIR
    r = get_extractor().extract(FingerImage(px, 500, ImageModality.CONTACT))
    tx = (p.minutiae.u_mm - p.origin_mm[0]) / p.pixel_mm
    ty = (p.minutiae.w_mm - p.origin_mm[1]) / p.pixel_mm
    return p, np.stack([tx, ty], 1), r


def test_found_minutiae_are_true_minutiae_with_the_true_direction_and_type(truth_and_result):
    p, txy, r = truth_and_result
    ours = minutiae_to_array(r.minutiae)
    assert len(ours) >= 30
    d = np.linalg.norm(ours[:, None, :2] - txy[None], axis=2)
    j = d.argmin(axis=1)
    near = d[np.arange(len(ours)), j] < 8                              # < 1 ridge period
    assert near.mean() > 0.85                                          # precision
    err = np.rad2deg(angle_difference(ours[near, 2], p.minutiae.direction[j[near]]))
    assert np.median(err) < 8 and np.percentile(err, 90) < 25
    assert np.mean(ours[near, 3] == p.minutiae.type[j[near]]) > 0.9


def test_most_true_minutiae_away_from_the_border_are_found(truth_and_result):
    _, txy, r = truth_and_result
    from core.minutiae.postprocess import border_distance

    dist = border_distance(r.mask)
    h, w = r.shape
    ix = np.clip(np.rint(txy).astype(int), 0, [w - 1, h - 1])
    interior = dist[ix[:, 1], ix[:, 0]] > 20
    ours = minutiae_to_array(r.minutiae)[:, :2]
    d = np.linalg.norm(txy[interior][:, None] - ours[None], axis=2).min(axis=1)
    assert np.mean(d < 8) > 0.75                                       # recall
