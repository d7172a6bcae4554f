"""Steps of the open minutiae extractor, each on a small synthetic input whose answer is known.

Segmentation, orientation, frequency, Gabor enhancement, crossing number, tracing, false-minutia rules.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.minutia import direction_vector
from core.minutiae import postprocess as pp
from core.minutiae.binarize import binarize, thin
from core.minutiae.detect import Candidates, branch_starts, crossing_number, detect, trace
from core.minutiae.enhance import gabor_enhance, gabor_kernel
from core.minutiae.frequency import block_periods, ridge_period
from core.minutiae.orientation import orientation_field
from core.minutiae.segmentation import band_ratio, local_std, normalise, ridge_foreground, segment


def ridges(shape=(128, 128), period=9.0, ridge_angle=0.0):
    """Sinusoidal ridges (positive = ridge) along ``ridge_angle`` (image angle, radians)."""
    y, x = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    normal = ridge_angle + np.pi / 2
    return np.cos(2 * np.pi * (x * np.cos(normal) + y * np.sin(normal)) / period).astype(np.float32)


def test_normalise_inverts_dark_ridges_and_handles_constant_images():
    px = np.full((10, 10), 200, np.uint8)
    px[5] = 20                                      # one dark ridge row
    out = normalise(px, ridges_dark=True)
    assert out[5].mean() > 0 > out[0].mean()
    assert abs(out.mean()) < 1e-5 and abs(out.std() - 1) < 1e-4
    assert not normalise(px, ridges_dark=False)[5].mean() > 0
    assert np.all(normalise(np.full((8, 8), 7, np.uint8)) == 0)


def test_local_std_of_a_constant_is_zero_and_of_a_checkerboard_is_one():
    assert np.allclose(local_std(np.full((20, 20), 3.0, np.float32), 5), 0, atol=1e-3)
    cb = (np.indices((20, 20)).sum(0) % 2 * 2 - 1).astype(np.float32)
    assert np.allclose(local_std(cb, 4)[4:-4, 4:-4], 1.0, atol=1e-3)


def test_segment_finds_the_ridge_patch_and_not_the_flat_background():
    img = np.zeros((200, 200), np.float32)
    img[50:150, 60:160] = ridges((100, 100))
    mask = segment(img, block=16, threshold=0.25, erode=4)
    assert mask[100, 110] and not mask[10, 10] and not mask[190, 20]
    inside = mask[50:150, 60:160].mean()
    assert inside > 0.8 and mask.sum() < 1.2 * 100 * 100   # spills at most ~block/4
    assert not segment(np.zeros((50, 50), np.float32)).any()


@pytest.mark.parametrize("deg", [0, 50, 90, 140])
def test_band_ratio_keeps_ridges_and_drops_textured_background(deg):
    rng = np.random.default_rng(deg)
    img = rng.normal(0, 1, (200, 240)).astype(np.float32)             # grain: contrast, no ridges
    img[:, 200:] += 1.5 * np.cos(2 * np.pi * np.arange(40) / 3.0)       # fine stripes (3 px)
    img[40:160, 40:160] = ridges((120, 120), 9.0, np.radians(deg)) \
        + 0.3 * rng.normal(0, 1, (120, 120)).astype(np.float32)
    r = band_ratio(img, 9.0, sigma=13.5)
    assert np.median(r[60:140, 60:140]) > 0.7                         # ridges of any angle
    assert np.median(r[170:, 10:190]) < 0.3 and np.median(r[10:190, 210:]) < 0.3
    everything = np.ones(img.shape, bool)                              # a contrast mask fooled
    fg = ridge_foreground(everything, r, 0.4, 16)
    assert fg[100, 100] and not fg[185, 100] and not fg[100, 225]
    assert 0.85 < fg[40:160, 40:160].mean() and fg.sum() < 1.15 * 120 * 120
    # nothing above the threshold: the contrast mask is kept rather than emptied
    assert np.array_equal(ridge_foreground(everything, np.zeros_like(r), 0.4, 16), everything)


@pytest.mark.parametrize("deg", [0, 30, 60, 90, 135, 170])
def test_orientation_field_recovers_the_ridge_angle(deg):
    theta, coh = orientation_field(ridges(ridge_angle=np.deg2rad(deg)), 1.0, 5.0)
    c = theta[40:90, 40:90]
    err = np.abs(np.mod(c - np.deg2rad(deg) + np.pi / 2, np.pi) - np.pi / 2)
    assert np.rad2deg(err.max()) < 2.0
    assert coh[40:90, 40:90].min() > 0.9


def test_coherence_of_noise_is_low():
    rng = np.random.default_rng(0)
    _, coh = orientation_field(rng.normal(size=(100, 100)).astype(np.float32), 1.0, 5.0)
    assert coh[20:80, 20:80].mean() < 0.3


@pytest.mark.parametrize("period", [6.0, 9.0, 12.0])
def test_ridge_period_recovers_the_synthetic_period(period):
    img = ridges((160, 160), period, ridge_angle=0.4)
    mask = np.ones(img.shape, bool)
    assert ridge_period(img, mask) == pytest.approx(period, rel=0.06)
    periods, strength = block_periods(img, mask)
    assert periods.size > 10 and np.all(strength > 0)


def test_ridge_period_falls_back_to_the_default_without_foreground():
    img = ridges((100, 100))
    assert ridge_period(img, np.zeros(img.shape, bool), default=8.5) == 8.5


def test_gabor_kernel_has_no_dc_response_and_is_tuned_across_ridges():
    k = gabor_kernel(0.3, 9.0, 3.0, 6.0)
    assert abs(k.sum()) < 1e-4
    assert k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
    assert k[k.shape[0] // 2, k.shape[1] // 2] == k.max()


def test_gabor_enhancement_restores_noisy_ridges():
    clean = ridges((128, 128), 9.0, 0.5)
    rng = np.random.default_rng(1)
    noisy = clean + rng.normal(scale=1.5, size=clean.shape).astype(np.float32)
    theta = np.full(clean.shape, 0.5, np.float32)
    enh = gabor_enhance(noisy, theta, 9.0, 16, 3.2, 6.3)
    inner = (slice(20, -20), slice(20, -20))
    before = np.corrcoef(noisy[inner].ravel(), clean[inner].ravel())[0, 1]
    after = np.corrcoef(enh[inner].ravel(), clean[inner].ravel())[0, 1]
    assert after > 0.9 > before


def test_binarize_and_thin_give_one_pixel_ridges():
    img = ridges((80, 80), 10.0, 0.0)                # horizontal ridges every 10 px
    mask = np.ones(img.shape, bool)
    sk = thin(binarize(img, mask, min_area=5))
    col = sk[10:70, 40]
    assert 5 <= col.sum() <= 7                     # one pixel per ridge crossed
    assert crossing_number(sk)[20:60, 20:60].max() <= 2


def skeleton_y():
    """A Y: a horizontal stem from x=5 to 30 at y=30 splitting into two diagonal arms."""
    sk = np.zeros((60, 60), bool)
    sk[30, 5:31] = True
    for k in range(1, 20):
        sk[30 - k, 30 + k] = True
        sk[30 + k, 30 + k] = True
    return sk


def test_crossing_number_finds_the_ending_and_the_bifurcation():
    sk = skeleton_y()
    cand = detect(sk)
    kinds = {(int(x), int(y)): int(k) for (x, y), k in zip(cand.xy, cand.kind)}
    assert kinds[(5, 30)] == 1 and kinds[(30, 30)] == 3
    assert kinds[(49, 11)] == 1 and kinds[(49, 49)] == 1
    assert len(kinds) == 4


def test_branch_starts_gives_three_branches_at_a_bifurcation():
    sk = skeleton_y()
    owner, start = branch_starts(sk, np.array([[30, 30], [5, 30]]))
    assert np.bincount(owner).tolist() == [3, 1]
    assert {tuple(s) for s in start[owner == 0]} == {(29, 30), (31, 29), (31, 31)}


def test_trace_follows_a_ridge_to_the_next_minutia():
    sk = skeleton_y()
    cn = crossing_number(sk)
    tr = trace(sk, cn, np.array([[6, 30]]), np.array([[5, 30]]), max_steps=50)
    assert tr.stop[0] == 2 and tuple(tr.end[0]) == (30, 30) and tr.steps[0] == 24
    tr = trace(sk, cn, np.array([[6, 30]]), np.array([[5, 30]]), max_steps=10)
    assert tr.stop[0] == 0 and tuple(tr.end[0]) == (16, 30)


def test_trace_goes_round_staircase_corners():
    sk = np.zeros((20, 20), bool)
    pts = [(2, 2), (3, 2), (3, 3), (4, 3), (4, 4), (5, 4), (5, 5), (6, 5), (6, 6)]
    for x, y in pts:
        sk[y, x] = True
    cn = crossing_number(sk)
    tr = trace(sk, cn, np.array([[3, 2]]), np.array([[2, 2]]), max_steps=20)
    # a dead end: at the ending, or one pixel short where the last step would cut a corner
    assert tr.stop[0] == 1 and np.abs(tr.end[0] - [6, 6]).max() <= 1 and 3 <= tr.steps[0] <= 5  # shortcuts past corners


def _traced(sk, length=40):
    cn = crossing_number(sk)
    return pp.trace_candidates(sk, cn, detect(sk), length)


def test_ending_directions_point_along_the_ridge_in_the_project_convention():
    sk = np.zeros((40, 60), bool)
    sk[20, 10:50] = True                            # horizontal ridge, endings at x=10 and 49
    t = _traced(sk)
    theta = np.zeros(sk.shape, np.float32)
    coh = np.ones(sk.shape, np.float32)
    ang = pp.minutia_angles(t, theta, coh, 10)
    by_x = dict(zip(t.xy[:, 0].tolist(), ang))
    # image angle 0 at the left end (ridge runs to +x), pi at the right end
    assert by_x[10] == pytest.approx(0.0, abs=1e-6)
    assert by_x[49] == pytest.approx(np.pi, abs=1e-6)
    # in the core.minutia convention the direction is the negated image angle
    assert np.allclose(direction_vector(-by_x[10]), [1, 0], atol=1e-6)


def test_bifurcation_direction_bisects_its_two_closest_branches():
    t = _traced(skeleton_y())
    ang = pp.minutia_angles(t, np.zeros((60, 60), np.float32), np.zeros((60, 60), np.float32), 8)
    bif = np.nonzero(t.kind == pp.BIFURCATION)[0][0]
    assert ang[bif] == pytest.approx(0.0, abs=0.05)     # between the two arms, toward +x


def test_spur_and_its_bifurcation_are_removed_but_long_ridges_kept():
    sk = np.zeros((60, 80), bool)
    sk[30, 5:75] = True
    for k in range(1, 5):                           # a 4-pixel spur off the ridge at x=40
        sk[30 - k, 40] = True
    t = _traced(sk)
    bad = pp.spur_and_short_ridge(t, 8)
    removed = {tuple(p) for p in t.xy[bad]}
    assert (40, 26) in removed and (40, 30) in removed
    assert (5, 30) not in removed and (74, 30) not in removed


def test_a_ridge_cut_by_the_boundary_does_not_take_its_bifurcation_with_it():
    sk = np.zeros((60, 80), bool)
    sk[30, 5:75] = True
    for k in range(1, 5):                           # a branch off the ridge, cut 4 px on
        sk[30 - k, 40] = True
    t = _traced(sk)
    cut = np.array([tuple(p) == (40, 26) for p in t.xy])
    bad = pp.spur_and_short_ridge(t, 8, cut)
    removed = {tuple(p) for p in t.xy[bad]}
    assert (40, 30) not in removed                  # the bifurcation stays
    assert (40, 26) not in removed                  # the cut ending is the border rules' to drop


def test_endings_facing_the_border_are_found_and_others_kept():
    mask = np.zeros((60, 60), bool)
    mask[10:50, 10:50] = True
    dist = pp.border_distance(mask)
    # an ending's angle points along its ridge, away from the gap ahead of it
    xy = np.array([[14, 30], [14, 30], [30, 30], [14, 30]])
    kind = np.array([pp.ENDING, pp.ENDING, pp.ENDING, pp.BIFURCATION])
    angle = np.array([0.0, np.pi / 2, 0.0, 0.0])  # ridge runs in from the left border; along it
    hit = pp.facing_border(xy, kind, angle, dist, reach=8.0)
    assert hit.tolist() == [True, False, False, False]
    assert not pp.facing_border(xy, kind, angle, dist, reach=3.0)[0]
    assert not pp.facing_border(xy, kind, angle, dist, reach=0.0).any()
    # off the image counts as outside
    assert pp.facing_border(np.array([[2, 30]]), np.array([pp.ENDING]), np.array([0.0]),
                            np.ones((60, 60), np.float32) * 5, reach=4.0)[0]


def test_short_ridge_and_bridge_rules():
    sk = np.zeros((60, 80), bool)
    sk[10, 30:36] = True                            # a 6-pixel island
    t = _traced(sk)
    assert pp.spur_and_short_ridge(t, 8).all()
    sk = np.zeros((60, 80), bool)
    sk[20, 5:75] = True
    sk[28, 5:75] = True
    sk[21:28, 40] = True                            # a bridge between two parallel ridges
    t = _traced(sk)
    bad = pp.bridges(t, 10)
    assert {tuple(p) for p in t.xy[bad]} == {(40, 20), (40, 28)}


def test_broken_ridge_endings_facing_each_other_are_removed():
    xy = np.array([[10, 20], [16, 20], [40, 40], [60, 20]])
    kind = np.array([1, 1, 1, 1])
    ang = np.array([np.pi, 0.0, 0.0, np.pi])        # 0 and 1 face each other across 6 px
    bad = pp.broken_ridges(xy, kind, ang, max_dist=10)
    assert bad.tolist() == [True, True, False, False]


def test_clusters_and_border_distance():
    xy = np.array([[10, 10], [12, 10], [10, 12], [12, 12], [50, 50]])
    assert pp.clusters(xy, 4.0, 2).tolist() == [True, True, True, True, False]
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    d = pp.border_distance(mask)
    assert d[0, 0] == 0 and d[10, 10] >= 4 and d[5, 10] == pytest.approx(1, abs=0.1)
    q = pp.quality(np.array([[10, 10]]), np.ones((20, 20), np.float32), d, 2.0)
    assert 50 < q[0] <= 100


def test_enhance_foreground_equals_the_full_filter_inside_the_box():
    from core.minutiae.enhance import enhance_foreground

    img = ridges((160, 160), 9.0, 0.2)
    theta = np.full(img.shape, 0.2, np.float32)
    mask = np.zeros(img.shape, bool)
    mask[60:100, 50:110] = True
    part = enhance_foreground(img, theta, mask, 9.0, 16, 3.2, 6.3)
    full = gabor_enhance(img, theta, 9.0, 16, 3.2, 6.3)
    assert np.allclose(part[60:100, 50:110], full[60:100, 50:110], atol=2e-3)
    assert np.all(part[:5] == 0)
    assert not enhance_foreground(img, theta, np.zeros(img.shape, bool), 9.0).any()


@pytest.mark.parametrize("angle", [0.0, 0.7, 1.9])
def test_fourier_gabor_equals_the_spatial_kernel(angle):
    import cv2

    from core.minutiae.enhance import gabor_spectrum

    rng = np.random.default_rng(5)
    img = rng.normal(size=(96, 110)).astype(np.float32)
    k = gabor_kernel(angle, 9.0, 3.2, 6.3)
    spatial = cv2.filter2D(img, cv2.CV_32F, k, borderType=cv2.BORDER_WRAP)
    g = gabor_spectrum(img.shape, angle, 9.0, 3.2, 6.3)
    fourier = np.fft.irfft2(np.fft.rfft2(img) * g, s=img.shape)
    inner = (slice(20, -20), slice(20, -20))
    assert np.corrcoef(spatial[inner].ravel(), fourier[inner].ravel())[0, 1] > 0.995
    # tuned: a clean unit ridge pattern comes out with unit amplitude
    clean = ridges((128, 128), 9.0, angle)
    resp = np.fft.irfft2(np.fft.rfft2(clean) * gabor_spectrum(clean.shape, angle, 9.0, 3.2, 6.3),
                         s=clean.shape)
    assert np.abs(resp[30:-30, 30:-30]).max() == pytest.approx(1.0, abs=0.1)
    assert abs(gabor_spectrum((64, 64), angle, 9.0, 3.2, 6.3)[0, 0]) < 1e-6



from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 40), st.integers(1, 40))))
def test_fill_mask_holes_is_scipys_binary_fill_holes(mask):
    """segmentation.fill_mask_holes (one OpenCV flood fill) against the outside reference,
    scipy.ndimage.binary_fill_holes: the same mask for any input, edges and 1-pixel images
    included."""
    from scipy import ndimage
    from core.minutiae.segmentation import fill_mask_holes
    assert np.array_equal(fill_mask_holes(mask), ndimage.binary_fill_holes(mask))


def test_fill_mask_holes_fills_a_hole_and_keeps_a_bay_open_to_the_border():
    from core.minutiae.segmentation import fill_mask_holes
    ring = np.zeros((9, 9), bool)
    ring[2:7, 2:7] = True
    ring[4, 4] = False                          # a hole: filled
    filled = fill_mask_holes(ring)
    assert filled[4, 4] and filled.sum() == 25
    bay = ring.copy()
    bay[4, 4:] = False                          # the hole opened to the border: kept
    assert not fill_mask_holes(bay)[4, 4] and fill_mask_holes(bay).sum() == 25 - 3


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 40), st.integers(1, 40))))
def test_thin_is_opencvs_guo_hall_thinning(ridges):
    """binarize.thin (a 3x3 filter and a table per sub-iteration) against the outside
    reference, OpenCV's cv2.ximgproc.thinning with THINNING_GUOHALL: the same skeleton for any
    input, border pixels and 1-pixel images included."""
    import cv2
    expected = cv2.ximgproc.thinning(ridges.astype(np.uint8) * 255,
                                     thinningType=cv2.ximgproc.THINNING_GUOHALL) > 0
    assert np.array_equal(thin(ridges), expected)


def test_thin_equals_opencv_on_a_real_print():
    import cv2
    img = ridges((200, 180), 9.0, 0.4) + 0.6 * ridges((200, 180), 13.0, 1.3)
    mask = np.zeros(img.shape, bool)
    mask[10:190, 15:170] = True
    r = binarize(gabor_enhance(img, np.full(img.shape, 0.4, np.float32), 9.0), mask)
    expected = cv2.ximgproc.thinning(r.astype(np.uint8) * 255,
                                     thinningType=cv2.ximgproc.THINNING_GUOHALL) > 0
    assert r.sum() > 5000 and np.array_equal(thin(r), expected)


@pytest.mark.parametrize("period", [4.0, 9.0, 20.0])
def test_gabor_spectrum_is_finite_and_mirrors_across_the_x_axis(period):
    """Wide envelopes and short periods do not overflow; the filter of ridge angle pi - a is
    the filter of a with the vertical frequency negated (what gabor_enhance reuses)."""
    from core.minutiae.enhance import gabor_spectrum
    h, w = 90, 64
    flip = (-np.arange(h)) % h
    for a in (0.0, 0.3, 1.2, np.pi / 2):
        g = gabor_spectrum((h, w), a, period, 1.0 * period, 1.5 * period)
        assert np.isfinite(g).all() and g.max() <= 1.05
        mirrored = gabor_spectrum((h, w), np.pi - a, period, 1.0 * period, 1.5 * period)
        assert np.allclose(mirrored, g[flip], atol=1e-6)


def test_gabor_enhance_interpolates_between_the_two_nearest_bins():
    """Against a direct reference: every bin's filter computed on its own (no mirrored
    spectra, no grouping of pixels), each pixel taking its two nearest bins linearly."""
    import scipy.fft
    from core.minutiae.enhance import gabor_spectrum
    rng = np.random.default_rng(11)
    img = rng.normal(size=(70, 83)).astype(np.float32)
    theta = rng.uniform(0, np.pi, img.shape).astype(np.float32)
    period, sa, sl, n = 8.0, 2.8, 5.6, 16
    out = gabor_enhance(img, theta, period, n, sa, sl)
    m = int(np.ceil(3 * sl))
    import cv2
    ph, pw = cv2.getOptimalDFTSize(70 + 2 * m), cv2.getOptimalDFTSize(83 + 2 * m)
    padded = cv2.copyMakeBorder(img, m, ph - 70 - m, m, pw - 83 - m, cv2.BORDER_REFLECT)
    spec = scipy.fft.rfft2(padded)
    resp = np.stack([scipy.fft.irfft2(spec * gabor_spectrum((ph, pw), b * np.pi / n, period,
                                                            sa, sl), s=(ph, pw))[m:m + 70, m:m + 83]
                     for b in range(n)])
    pos = theta / (np.pi / n)
    lo = np.floor(pos).astype(int) % n
    frac = pos - np.floor(pos)
    yy, xx = np.mgrid[:70, :83]
    expected = (1 - frac) * resp[lo, yy, xx] + frac * resp[(lo + 1) % n, yy, xx]
    assert np.allclose(out, expected, atol=1e-4)


@settings(max_examples=300, deadline=None)
@given(arrays(bool, st.tuples(st.integers(1, 30), st.integers(1, 30))))
def test_crossing_number_counts_transitions_around_each_pixel(skel):
    """The table lookup against the definition: half the 0/1 changes going round the 8
    neighbours (outside the image = background), 0 off the skeleton."""
    from core.minutiae.detect import RING
    h, w = skel.shape
    pad = np.pad(skel, 1).astype(int)
    ring = np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy, dx in RING])
    expected = np.abs(ring - np.roll(ring, -1, axis=0)).sum(axis=0) // 2 * skel
    got = crossing_number(skel)
    assert got.dtype == np.int8 and np.array_equal(got, expected)
