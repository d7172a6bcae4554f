"""Tests of the phantom ridge pattern generator: determinism, period, minutiae, singular points, sampling.

Most tests use small domains (a few hundred pixels a side) so the module runs in a few seconds.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.spatial import cKDTree

from core.errors import InputError
from core.minutia import MinutiaType
from core.phantom.orientation import find_singular_points, poincare_index_map, zero_pole_orientation
from core.phantom.pattern import (
    CLASS_FREQUENCIES,
    PatternClass,
    RidgeMinutiae,
    RidgePattern,
    draw_pattern_class,
    generate_ridge_pattern,
)

PERIODS = (0.42, 0.52)
SMALL = dict(u_range_mm=(-6.0, 6.0), w_range_mm=(8.0, 20.0))          # 240 x 240 px
MEDIUM = dict(u_range_mm=(-9.0, 9.0), w_range_mm=(6.0, 24.0))         # 360 x 360 px, 324 mm^2
WIDE = dict(u_range_mm=(-10.0, 10.0), w_range_mm=(5.0, 27.0), core_mm=(0.0, 12.0))  # deltas inside


@pytest.fixture(scope="module")
def loop() -> RidgePattern:
    return generate_ridge_pattern(7, pattern_class=PatternClass.LEFT_LOOP, **MEDIUM)


@pytest.fixture(scope="module")
def by_class() -> dict[PatternClass, RidgePattern]:
    return {c: generate_ridge_pattern(11, pattern_class=c, **WIDE) for c in PatternClass}


def _grid(p: RidgePattern):
    h, w = p.ridges.shape
    u = p.origin_mm[0] + p.pixel_mm * np.arange(w)
    v = p.origin_mm[1] + p.pixel_mm * np.arange(h)
    return np.meshgrid(u, v)


def _cn_candidates(binary: np.ndarray, thinning: int):
    """Independent crossing-number detector: (col, row, type) of raw candidates (clusters merged)."""
    skel = cv2.ximgproc.thinning(binary.astype(np.uint8) * 255, thinningType=thinning) > 0
    s = np.pad(skel.astype(np.int16), 1)
    h, w = skel.shape
    ring = [s[0:h, 1:w + 1], s[0:h, 2:], s[1:h + 1, 2:], s[2:, 2:], s[2:, 1:w + 1], s[2:, 0:w],
            s[1:h + 1, 0:w], s[0:h, 0:w]]
    cn = sum(np.abs(ring[i] - ring[(i + 1) % 8]) for i in range(8)) // 2
    cn = np.where(skel, cn, 0)
    out = []
    for t, val in ((1, 1), (2, 3)):
        lab, n = ndimage.label(cn == val, structure=np.ones((3, 3)))
        if n:
            rc = np.array(ndimage.center_of_mass(np.ones_like(lab), lab, np.arange(1, n + 1))).reshape(-1, 2)
            out.append(np.column_stack([rc[:, 1], rc[:, 0], np.full(n, t)]))
    return np.concatenate(out) if out else np.zeros((0, 3)), cn


# ---------------------------------------------------------------------------------------------


def test_shapes_types_and_range(loop):
    p = loop
    assert p.ridges.shape == (360, 360) and p.ridges.dtype == np.float32
    assert p.orientation.shape == p.ridges.shape and p.orientation.dtype == np.float32
    assert p.period_mm.shape == p.ridges.shape and p.period_mm.dtype == np.float32
    assert 0.0 <= p.ridges.min() and p.ridges.max() <= 1.0
    # it uses the range: crests near 1, valley bottoms near 0
    assert np.percentile(p.ridges, 99) > 0.9 and np.percentile(p.ridges, 1) < 0.1
    assert np.all((p.orientation >= 0) & (p.orientation < np.pi))
    assert PERIODS[0] <= p.period_mm.min() and p.period_mm.max() <= PERIODS[1]
    assert p.origin_mm == (-9.0, 6.0) and p.pixel_mm == 0.05
    assert p.pattern_class is PatternClass.LEFT_LOOP
    m = p.minutiae
    assert isinstance(m, RidgeMinutiae)
    assert m.u_mm.shape == m.w_mm.shape == m.direction.shape == m.type.shape
    assert set(np.unique(m.type)) <= {int(MinutiaType.ENDING), int(MinutiaType.BIFURCATION)}
    assert np.all((m.direction >= 0) & (m.direction < 2 * np.pi))


def test_grid_size_is_span_over_pixel():
    # round(span / pixel_mm) columns and rows (so 34 x 44 mm at 0.05 mm is 680 x 880 px)
    p = generate_ridge_pattern(3, u_range_mm=(-4.0, 4.5), w_range_mm=(0.0, 6.0), pattern_class="arch")
    assert p.ridges.shape == (120, 170)
    assert p.u_range_mm == pytest.approx((-4.0, 4.45)) and p.w_range_mm == pytest.approx((0.0, 5.95))


def test_deterministic_by_seed_and_generator():
    a = generate_ridge_pattern(5, **SMALL)
    b = generate_ridge_pattern(np.random.default_rng(5), **SMALL)
    for name in ("ridges", "orientation", "period_mm"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    for name in ("u_mm", "w_mm", "direction", "type"):
        assert np.array_equal(getattr(a.minutiae, name), getattr(b.minutiae, name))
    assert a.pattern_class == b.pattern_class and a.singular_points == b.singular_points


def test_different_seeds_differ():
    a = generate_ridge_pattern(1, pattern_class="whorl", **SMALL)
    b = generate_ridge_pattern(2, pattern_class="whorl", **SMALL)
    assert not np.array_equal(a.ridges, b.ridges)
    assert abs(np.corrcoef(a.ridges.ravel(), b.ridges.ravel())[0, 1]) < 0.3


def test_period_by_fft_inside_range_and_follows_map(loop):
    p = loop
    n = 72
    win = np.outer(np.hanning(n), np.hanning(n))
    freqs = np.fft.fftfreq(512)
    radius = np.hypot(*np.meshgrid(freqs, freqs, indexing="ij"))
    measured, expected = [], []
    for r in range(0, p.ridges.shape[0] - n + 1, n):
        for c in range(0, p.ridges.shape[1] - n + 1, n):
            a = p.ridges[r:r + n, c:c + n]
            spec = np.abs(np.fft.fft2((a - a.mean()) * win, s=(512, 512))) ** 2
            spec[radius < 0.05] = 0  # below 1 / (20 px) = 1 cycle per mm
            measured.append(p.pixel_mm / radius.ravel()[np.argmax(spec)])
            expected.append(float(p.period_mm[r:r + n, c:c + n].mean()))
    measured, expected = np.array(measured), np.array(expected)
    assert PERIODS[0] - 0.01 <= np.median(measured) <= PERIODS[1] + 0.01
    inside = (measured >= PERIODS[0] - 0.03) & (measured <= PERIODS[1] + 0.03)
    assert inside.mean() >= 0.8
    assert abs(np.median(measured / expected) - 1.0) < 0.05


def test_period_map_is_smooth_and_varies(loop):
    per = loop.period_mm.astype(float)
    assert per.max() - per.min() > 0.02  # it varies
    step = np.max(np.abs(np.diff(per, axis=0))) + np.max(np.abs(np.diff(per, axis=1)))
    assert step < 0.002  # mm per 0.05 mm pixel: smooth


def test_profile_is_smooth_and_band_limited(loop):
    a = loop.ridges.astype(float)
    spec = np.abs(np.fft.fft2(a - a.mean())) ** 2
    f = np.fft.fftfreq(a.shape[0]) / loop.pixel_mm
    radius = np.hypot(*np.meshgrid(f, f, indexing="ij"))  # cycles per mm
    total = spec.sum()
    assert spec[(radius > 1.5) & (radius < 2.9)].sum() / total > 0.85  # fundamental (0.34-0.67 mm)
    assert spec[radius > 6.0].sum() / total < 0.02  # little above the 3rd harmonic, no aliasing
    # no flat-topped clipping: few pixels at the extremes
    assert np.mean((a > 0.995) | (a < 0.005)) < 0.02


def test_minutia_density_realistic_and_monotone():
    area = 18.0 * 18.0
    counts = {d: len(generate_ridge_pattern(21, pattern_class="right-loop", minutia_density=d, **MEDIUM).minutiae)
              for d in (0.5, 1.0, 2.0)}
    assert 0.2 <= counts[1.0] / area <= 0.35
    assert counts[0.5] < counts[1.0] < counts[2.0]


def test_true_minutiae_are_real_crossing_number_points(loop):
    """Around each true minutia the binarised pattern's skeleton has an ending/bifurcation."""
    p = loop
    cands, _ = _cn_candidates(p.ridges > 0.5, cv2.ximgproc.THINNING_ZHANGSUEN)
    m = p.minutiae
    col = (m.u_mm - p.origin_mm[0]) / p.pixel_mm
    row = (m.w_mm - p.origin_mm[1]) / p.pixel_mm
    assert len(m) > 40
    for t in (1, 2):
        tree = cKDTree(cands[cands[:, 2] == t, :2])
        d, _ = tree.query(np.column_stack([col, row])[m.type == t])
        assert np.all(d <= 2.0), f"type {t}: {np.sum(d > 2)} true minutiae without a CN point"


def test_independent_detector_on_resampled_pattern_finds_true_minutiae(loop):
    """Resample (finer, shifted grid), re-binarise, other thinning: true minutiae are found."""
    p = loop
    px = 0.04
    u = np.arange(p.u_range_mm[0] + 0.013, p.u_range_mm[1], px)
    w = np.arange(p.w_range_mm[0] + 0.021, p.w_range_mm[1], px)
    U, W = np.meshgrid(u, w)
    cands, _ = _cn_candidates(p.sample(U, W) > 0.5, cv2.ximgproc.THINNING_GUOHALL)
    cu = u[0] + px * cands[:, 0]
    cw = w[0] + px * cands[:, 1]
    m = p.minutiae
    # recall: a detected candidate of the same type within 0.25 mm (half a period) of each true one
    found = np.zeros(len(m), bool)
    for t in (1, 2):
        sel = cands[:, 2] == t
        d, _ = cKDTree(np.column_stack([cu[sel], cw[sel]])).query(np.column_stack([m.u_mm, m.w_mm])[m.type == t])
        found[m.type == t] = d < 0.25
    assert found.mean() >= 0.95
    # precision: raw candidates away from the border are true minutiae (the generator heals the
    # breaks, dots, spurs and bridges that the truth would leave out, so few remain)
    inner = ((cu > p.u_range_mm[0] + 1) & (cu < p.u_range_mm[1] - 1)
             & (cw > p.w_range_mm[0] + 1) & (cw < p.w_range_mm[1] - 1))
    d, _ = cKDTree(np.column_stack([m.u_mm, m.w_mm])).query(np.column_stack([cu, cw])[inner])
    assert np.mean(d < 0.25) >= 0.88


def test_true_minutiae_are_stable_under_threshold_shifts(loop):
    """Necks and gaps are firm: a slightly different binarisation level finds the same minutiae."""
    p = loop
    m = np.column_stack([p.minutiae.u_mm, p.minutiae.w_mm])
    for level in (0.45, 0.55):
        cands, _ = _cn_candidates(p.ridges > level, cv2.ximgproc.THINNING_ZHANGSUEN)
        q = np.column_stack([p.origin_mm[0] + p.pixel_mm * cands[:, 0], p.origin_mm[1] + p.pixel_mm * cands[:, 1]])
        d, _ = cKDTree(q).query(m)
        assert np.mean(d < 0.25) >= 0.93, level


def test_minutia_directions_follow_the_convention(loop):
    """Ending: ridge ahead (its body), valley behind; bifurcation: valley ahead (between branches)."""
    p = loop
    m = p.minutiae
    period = p.period_mm.mean()
    vu, vw = np.cos(m.direction), -np.sin(m.direction)  # core.minutia: (cos d, -sin d) in (x, y)
    ahead = p.sample(m.u_mm + 0.5 * period * vu, m.w_mm + 0.5 * period * vw)
    behind = p.sample(m.u_mm - 0.5 * period * vu, m.w_mm - 0.5 * period * vw)
    end = m.type == MinutiaType.ENDING
    bif = m.type == MinutiaType.BIFURCATION
    assert end.sum() > 10 and bif.sum() > 10
    assert np.mean(ahead[end] > behind[end]) > 0.9
    assert np.mean(ahead[bif] < behind[bif]) > 0.9


def test_minutiae_avoid_the_border_and_each_other(loop):
    p = loop
    m = p.minutiae
    assert np.all(m.u_mm >= p.u_range_mm[0] + 0.5) and np.all(m.u_mm <= p.u_range_mm[1] - 0.5)
    assert np.all(m.w_mm >= p.w_range_mm[0] + 0.5) and np.all(m.w_mm <= p.w_range_mm[1] - 0.5)
    pts = np.column_stack([m.u_mm, m.w_mm])
    d, _ = cKDTree(pts).query(pts, k=2)
    assert d[:, 1].min() >= 0.5 * PERIODS[0]


@pytest.mark.parametrize("sign, kind", [(1, "core"), (-1, "delta")])
def test_poincare_index_of_a_known_field(sign, kind):
    # theta = +-0.5 arg(z) around (30, 20) px (angles counter-clockwise as displayed, y down)
    rows, cols = np.mgrid[0:48, 0:64]
    theta = np.mod(0.5 * sign * np.arctan2(-(rows - 20.3), cols - 30.3), np.pi)
    idx = np.round(poincare_index_map(theta, step=4) * 2) / 2
    assert idx.sum() == 0.5 * sign and np.count_nonzero(idx) == 1
    (k, c, r), = find_singular_points(theta, step=4)
    assert k == kind and abs(c - 30.3) <= 2 and abs(r - 20.3) <= 2
    # the zero-pole model agrees: one core gives the same field
    model = np.mod(0.5 * zero_pole_orientation(cols, rows, [(30.3, 20.3)] if sign > 0 else [],
                                               [] if sign > 0 else [(30.3, 20.3)]), np.pi)
    assert np.allclose(np.cos(2 * model), np.cos(2 * theta)) and np.allclose(np.sin(2 * model), np.sin(2 * theta))


EXPECTED_SINGULAR = {
    PatternClass.ARCH: (0, 0),
    PatternClass.TENTED_ARCH: (1, 1),
    PatternClass.LEFT_LOOP: (1, 1),
    PatternClass.RIGHT_LOOP: (1, 1),
    PatternClass.WHORL: (2, 2),
}


@pytest.mark.parametrize("cls", list(PatternClass))
def test_singular_points_by_poincare_index(by_class, cls):
    p = by_class[cls]
    found = find_singular_points(p.orientation, step=4)
    cores = [(c, r) for k, c, r in found if k == "core"]
    deltas = [(c, r) for k, c, r in found if k == "delta"]
    assert (len(cores), len(deltas)) == EXPECTED_SINGULAR[cls]
    assert len(p.singular_points) == sum(EXPECTED_SINGULAR[cls])
    # the reported singular points are where the Poincare index says
    for kind, u, w in p.singular_points:
        pts = np.array(cores if kind == "core" else deltas)
        d = np.hypot(p.origin_mm[0] + p.pixel_mm * pts[:, 0] - u, p.origin_mm[1] + p.pixel_mm * pts[:, 1] - w)
        assert d.min() < 0.5
    # total index: +1/2 per core, -1/2 per delta, 0 for the arch
    idx = np.round(poincare_index_map(p.orientation, 4) * 2) / 2
    assert idx.sum() == 0.5 * (len(cores) - len(deltas))


def test_loop_sides(by_class):
    """A left loop's delta is on the right of its core (+u), a right loop's on the left."""
    left = dict((k, (u, w)) for k, u, w in by_class[PatternClass.LEFT_LOOP].singular_points)
    right = dict((k, (u, w)) for k, u, w in by_class[PatternClass.RIGHT_LOOP].singular_points)
    assert left["delta"][0] > left["core"][0] and left["delta"][1] > left["core"][1]
    assert right["delta"][0] < right["core"][0] and right["delta"][1] > right["core"][1]


def test_ridges_run_across_the_finger_far_from_singular_points(by_class):
    p = by_class[PatternClass.RIGHT_LOOP]
    rows = slice(int(0.85 * p.ridges.shape[0]), None)  # near the base (w > 23.7 mm)
    th = p.orientation[rows].astype(float)
    mean_dir = 0.5 * np.angle(np.mean(np.exp(2j * th)))
    assert abs(np.mod(mean_dir + np.pi / 2, np.pi) - np.pi / 2) < np.radians(20)


def test_class_frequencies():
    rng = np.random.default_rng(0)
    draws = [draw_pattern_class(rng) for _ in range(4000)]
    for c, f in CLASS_FREQUENCIES.items():
        assert abs(draws.count(c) / len(draws) - f) < 0.025
    assert generate_ridge_pattern(4, **SMALL).pattern_class in set(PatternClass)


def test_pixel_size_changes_sampling_not_the_pattern():
    fine = generate_ridge_pattern(9, pattern_class="whorl", **SMALL)
    coarse = generate_ridge_pattern(9, pattern_class="whorl", pixel_mm=0.1, **SMALL)
    U, W = _grid(coarse)
    assert np.corrcoef(fine.sample(U, W).ravel(), coarse.ridges.ravel())[0, 1] > 0.95
    assert abs(len(fine.minutiae) - len(coarse.minutiae)) <= 0.15 * len(fine.minutiae) + 2


def _known_pattern(arr: np.ndarray) -> RidgePattern:
    empty = RidgeMinutiae(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))
    z = np.zeros_like(arr, dtype=np.float32)
    return RidgePattern(ridges=arr.astype(np.float32), pixel_mm=0.1, origin_mm=(2.0, -1.0), orientation=z,
                        period_mm=z + 0.45, pattern_class=PatternClass.ARCH, singular_points=(),
                        minutiae=empty)


def test_sample_is_bilinear_on_a_known_array():
    rng = np.random.default_rng(3)
    arr = rng.random((5, 7))
    p = _known_pattern(arr)
    # at pixel centres: the array itself
    cols, rows = np.meshgrid(np.arange(7), np.arange(5))
    assert np.allclose(p.sample(2.0 + 0.1 * cols, -1.0 + 0.1 * rows), arr.astype(np.float32))
    # between: the bilinear formula, for an arbitrary-shaped query
    c = rng.uniform(0, 6, (3, 4, 2))
    r = rng.uniform(0, 4, (3, 4, 2))
    c0, r0 = np.floor(c).astype(int), np.floor(r).astype(int)
    fc, fr = c - c0, r - r0
    a32 = arr.astype(np.float32).astype(float)
    c1, r1 = np.minimum(c0 + 1, 6), np.minimum(r0 + 1, 4)
    expect = ((1 - fr) * ((1 - fc) * a32[r0, c0] + fc * a32[r0, c1])
              + fr * ((1 - fc) * a32[r1, c0] + fc * a32[r1, c1]))
    got = p.sample(2.0 + 0.1 * c, -1.0 + 0.1 * r)
    assert got.shape == (3, 4, 2)
    assert np.allclose(got, expect, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 16), du=st.floats(-0.5, 1.2), dw=st.floats(-0.5, 0.9))
def test_sample_property_bounded_by_neighbours_or_mid_level(seed, du, dw):
    arr = np.random.default_rng(seed).random((5, 7))
    p = _known_pattern(arr)  # domain u in [2.0, 2.6], w in [-1.0, -0.6]
    edge = 1e-6  # mm: the border itself is inside within a float tolerance; don't probe it
    assume(min(abs(du), abs(du - 0.6), abs(dw), abs(dw - 0.4)) > edge)
    u, w = 2.0 + du, -1.0 + dw
    v = float(p.sample(u, w))
    if not (0.0 <= du <= 0.6 and 0.0 <= dw <= 0.4):
        assert v == 0.5
        return
    c, r = du / 0.1, dw / 0.1
    c0, r0 = min(int(np.floor(c)), 5), min(int(np.floor(r)), 3)
    block = arr[r0:r0 + 2, c0:c0 + 2].astype(np.float32)
    assert block.min() - 1e-6 <= v <= block.max() + 1e-6


def test_sample_outside_is_mid_level():
    p = _known_pattern(np.ones((5, 7)))
    u = np.array([1.99, 2.61, 2.3, 2.3, np.nan, 2.0, 2.6])
    w = np.array([-0.8, -0.8, -1.01, -0.59, -0.8, -1.0, -0.6])
    assert np.allclose(p.sample(u, w), [0.5, 0.5, 0.5, 0.5, 0.5, 1.0, 1.0])
    gu, gw = p.sample_gradient(u, w)
    assert np.allclose(gu[:5], 0.0) and np.allclose(gw[:5], 0.0)
    assert p.sample(3.0, 5.0).shape == ()


def test_sample_gradient_signs_and_units():
    cols, rows = np.meshgrid(np.arange(7), np.arange(5))
    p = _known_pattern(0.05 * cols - 0.02 * rows)  # per pixel of 0.1 mm: +0.5 / mm along u, -0.2 / mm along w
    gu, gw = p.sample_gradient(np.array([2.25, 2.4]), np.array([-0.85, -0.7]))
    assert np.allclose(gu, 0.5, atol=1e-5) and np.allclose(gw, -0.2, atol=1e-5)


def test_sample_gradient_matches_finite_differences(loop):
    p = loop
    rng = np.random.default_rng(1)
    u = rng.uniform(-8, 8, 400)
    w = rng.uniform(7, 23, 400)
    h = 0.01
    fu = (p.sample(u + h, w) - p.sample(u - h, w)) / (2 * h)
    fw = (p.sample(u, w + h) - p.sample(u, w - h)) / (2 * h)
    gu, gw = p.sample_gradient(u, w)
    assert np.corrcoef(fu, gu)[0, 1] > 0.95 and np.corrcoef(fw, gw)[0, 1] > 0.95
    assert np.mean(np.sign(fu) == np.sign(gu)) > 0.9


@pytest.mark.parametrize("kwargs", [
    dict(u_range_mm=(5, 5), w_range_mm=(0, 10)),
    dict(u_range_mm=(0, 10), w_range_mm=(0, np.nan)),
    dict(u_range_mm=(0, 10), w_range_mm=(0, 10), pixel_mm=0.0),
    dict(u_range_mm=(0, 10), w_range_mm=(0, 10), pixel_mm=0.3),
    dict(u_range_mm=(0, 10), w_range_mm=(0, 10), minutia_density=0.0),
    dict(u_range_mm=(0, 10), w_range_mm=(0, 10), period_range_mm=(0.5, 0.4)),
    dict(u_range_mm=(0, 10), w_range_mm=(0, 10), pattern_class="spiral"),
    dict(u_range_mm=(0, 0.2), w_range_mm=(0, 10)),
])
def test_bad_arguments_raise_input_error(kwargs):
    with pytest.raises(InputError):
        generate_ridge_pattern(0, **kwargs)


def test_bad_rng_raises_input_error():
    with pytest.raises(InputError):
        generate_ridge_pattern("seed", u_range_mm=(0, 10), w_range_mm=(0, 10))
