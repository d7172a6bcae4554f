"""The steps of core.fusion on small synthetic inputs whose answer is known.

Kabsch and RANSAC (property tests), projection, seam endpoints, penalties, the Dijkstra seam,
sides, blending, depth discrepancy, the ridge tools, the finger axis and the rolled image.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.fusion.coarse import coarse_rigid_fit, kabsch
from core.fusion.correspondences import Correspondences, sample_position_map
from core.fusion.cylinder import axis_frame
from core.fusion.error import depth_discrepancy
from core.fusion.mosaic import (SIDE_LEFT, SIDE_RIGHT, SOURCE_BLENDED, SOURCE_LEFT, SOURCE_RIGHT,
                                AlignedScan, _ancestors, blend_points, minimum_seam, mosaic,
                                penalty_maps, seam_endpoints, split_sides)
from core.fusion.projection import Grid, bisector_frame, project, shared_grid
from core.fusion.ridges import masked_ncc, match_blocks, normalise_ridges
from core.fusion.rolled import rolled_unwrap
from core.fusion import transforms
from core.pose import Pose

rotations = st.builds(lambda q: Rotation.from_quat(q).as_matrix(),
                      st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
                          lambda q: np.linalg.norm(q) > 0.2))
translations = st.lists(st.floats(-50, 50), min_size=3, max_size=3)


# ---------------------------------------------------------------------------------- rigid fits

@settings(max_examples=40, deadline=None)
@given(rotations, translations, st.integers(0, 10_000))
def test_kabsch_recovers_any_rigid_motion(rot, t, seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(scale=5.0, size=(12, 3))
    q = p @ rot.T + np.asarray(t)
    pose = kabsch(p, q)
    assert np.allclose(pose.rotation, rot, atol=1e-8)
    assert np.allclose(pose.translation, t, atol=1e-7)


def test_kabsch_weights_ignore_a_zero_weight_outlier():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(10, 3))
    rot = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    q = p @ rot.T + [1.0, 2.0, 3.0]
    q[0] += 5.0
    w = np.ones(10)
    w[0] = 0.0
    assert np.allclose(kabsch(p, q, w).rotation, rot, atol=1e-9)
    assert not np.allclose(kabsch(p, q).rotation, rot, atol=1e-3)


@settings(max_examples=15, deadline=None)
@given(rotations, translations, st.integers(0, 10_000))
def test_ransac_fit_finds_the_inliers_among_outliers(rot, t, seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-8, 8, size=(40, 3))
    tgt = src @ rot.T + np.asarray(t) + rng.normal(scale=0.02, size=(40, 3))
    bad = rng.choice(40, 15, replace=False)
    tgt[bad] = rng.uniform(-60, 60, size=(15, 3))
    corr = Correspondences(src, tgt, np.ones(40), np.zeros((40, 2), int), 0.0)
    fit = coarse_rigid_fit(corr, threshold_mm=0.2)
    assert fit is not None and fit.method == "minutiae"
    good = np.ones(40, bool)
    good[bad] = False
    assert np.array_equal(fit.inliers, good)
    assert np.allclose(fit.pose.rotation, rot, atol=5e-3)
    assert fit.residual_mm < 0.06


def test_ransac_fit_needs_four_pairs():
    p = np.eye(3)
    assert coarse_rigid_fit(Correspondences(p, p, np.ones(3), np.zeros((3, 2), int), 0.0)) is None


def test_fast_transforms_equal_pose_apply():
    pose = Pose.from_euler_deg(12, -7, 33, translation=(1, -2, 100))
    pts = np.random.default_rng(0).normal(size=(500, 3))
    assert np.allclose(transforms.apply(pose, pts), pose.apply(pts), atol=1e-12)
    assert np.allclose(transforms.rotate(pose, pts), pose.apply_to_vectors(pts), atol=1e-12)


# ---------------------------------------------------------------------------------- projection

def test_bisector_frame_bisects_the_two_view_axes():
    right_to_left = Pose.from_euler_deg(-80, 3, 2)          # right scanner rolled 80 degrees away
    frame = bisector_frame(right_to_left, np.zeros(3))
    vl = frame.rotation @ [0, 0, 1.0]
    vr = frame.rotation @ right_to_left.rotation @ [0, 0, 1.0]
    assert np.isclose(vl[2], vr[2]) and vl[2] > 0.5          # both views equally tilted from +z
    assert vl[0] < 0 < vr[0]                                 # left view on -x, right on +x
    assert abs(vl[1]) < 1e-9 and abs(vr[1]) < 1e-9


def test_projection_puts_a_tilted_plane_exactly_at_pixel_centres():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 5, size=(20000, 2))
    z = 0.4 * xy[:, 0] - 0.25 * xy[:, 1] + 1.0
    pts = np.column_stack([xy, z])
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    grid = shared_grid([pts], 0.1)
    maps = project(pts, normals, np.zeros(len(pts)), grid)
    full = maps.observed & (maps.count >= 4)
    pos = maps.position[full]
    err = np.abs(pos[:, 2] - (0.4 * pos[:, 0] - 0.25 * pos[:, 1] + 1.0))
    assert np.median(err) < 2e-5 and np.percentile(err, 95) < 1e-3
    # the plain mean height of a pixel's points is off by the slope times the mean's offset
    flat = maps.pixel
    zmean = np.bincount(flat, z, grid.shape[0] * grid.shape[1]) / np.maximum(np.bincount(flat, minlength=grid.shape[0] * grid.shape[1]), 1)
    naive = np.abs(zmean.reshape(grid.shape)[full] - (0.4 * pos[:, 0] - 0.25 * pos[:, 1] + 1.0))
    assert np.median(naive) > 50 * np.median(err)


def test_projection_leaves_out_points_facing_away():
    pts = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    maps = project(pts, normals, np.zeros(2), shared_grid([pts], 0.1))
    assert maps.pixel[0] >= 0 and maps.pixel[1] == -1


# ---------------------------------------------------------------------------------- seam

def _rect(shape, r0, r1, c0, c1):
    m = np.zeros(shape, bool)
    m[r0:r1, c0:c1] = True
    return m


def test_seam_endpoints_are_the_crossings_of_two_overlapping_footprints():
    a = _rect((60, 80), 10, 50, 5, 50)
    b = _rect((60, 80), 5, 55, 30, 75)
    ends = seam_endpoints(a, b)
    assert ends is not None
    # a's top and bottom edges (rows 10 and 49) cross b's left edge (column 30)
    got = sorted(map(tuple, ends))
    assert got[0][0] == 10 and got[1][0] == 49
    assert all(abs(c - 30) <= 1 for _, c in got)


def test_seam_endpoints_none_when_one_footprint_contains_the_other():
    assert seam_endpoints(_rect((60, 60), 5, 55, 5, 55), _rect((60, 60), 20, 40, 20, 40)) is None


def test_penalty_maps_follow_the_equations():
    grid = Grid((0.0, 10.0), 0.1, (40, 40))
    h, w = grid.shape

    def maps_with(z):
        cx, cy = grid.centres()
        pts = np.column_stack([cx.ravel(), cy.ravel(), np.full(h * w, z)])
        return project(pts, np.tile([0, 0, 1.0], (h * w, 1)), np.zeros(h * w), grid)

    pen = penalty_maps(maps_with(0.0), maps_with(0.03), lam=0.5)
    inside = pen.overlap
    assert inside.sum() == h * w
    assert np.allclose(pen.l_dis[inside], 0.03)
    # the centre pixel is 20 pixels (2 mm) from the outside
    assert np.isclose(pen.l_cen[20, 20], np.exp(-0.1 * 20), rtol=0.05)
    assert np.allclose(pen.total[inside], pen.l_dis[inside] + 0.5 * pen.l_cen[inside])


def test_minimum_seam_follows_the_cheap_valley_and_is_8_connected():
    cost = np.full((50, 50), 10.0)
    cols = (25 + 10 * np.sin(np.arange(50) / 8.0)).astype(int)
    cost[np.arange(50), cols] = 0.01
    cost[:, :2] = np.inf
    seam = minimum_seam(cost, np.array([0, cols[0]]), np.array([49, cols[49]]))
    assert seam is not None
    assert tuple(seam[0]) == (0, cols[0]) and tuple(seam[-1]) == (49, cols[49])
    steps = np.abs(np.diff(seam, axis=0))
    assert steps.max() <= 1 and (steps.sum(axis=1) > 0).all()
    assert np.mean(cost[seam[:, 0], seam[:, 1]] < 1) > 0.9


def test_minimum_seam_none_across_an_impassable_wall():
    cost = np.ones((20, 20))
    cost[10, :] = np.inf
    assert minimum_seam(cost, np.array([0, 5]), np.array([19, 5])) is None


def test_pointer_doubling_gives_the_predecessor_chain():
    rng = np.random.default_rng(5)
    n = 300
    pred = np.full(n, -9999)
    order = rng.permutation(n)
    pred[order[1:]] = order[:-1]                       # one chain order[0] -> ... -> order[-1]
    chain = _ancestors(pred, int(order[0]), int(order[150]))
    assert set(chain.tolist()) == set(order[:151].tolist())


def test_split_sides_by_a_vertical_seam():
    a = _rect((40, 60), 0, 40, 0, 40)
    b = _rect((40, 60), 0, 40, 20, 60)
    seam = np.stack([np.arange(40), np.full(40, 30)], axis=1)
    side, separated = split_sides(a, b, seam)
    assert separated
    assert (side[:, :30] == SIDE_LEFT).all() and (side[:, 31:] == SIDE_RIGHT).all()


def test_blend_weights_run_from_one_side_to_the_other():
    xs = np.linspace(-0.3, 0.3, 61)
    v_left = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)])
    v_right = v_left + [0.0, 0.0, 0.01]                  # the right scan 10 um higher
    e_left, e_right = v_left[:1], v_right[-1:]           # band edges at x = -0.3 and +0.3
    cand = v_left[[0, 30, 60]]
    i_l, i_r, w_l, w_r, _ = blend_points(cand, v_left, v_right, e_left, e_right)
    blended = (v_left[i_l] * w_l[:, None] + v_right[i_r] * w_r[:, None]) / (w_l + w_r)[:, None]
    assert np.allclose(blended[:, 2], [0.0, 0.005, 0.01], atol=2e-4)


def _patch(x0, x1, seed, z_offset=0.0):
    """A ridged, gently curved patch of surface sampled at 0.03 mm, x in [x0, x1] mm."""
    rng = np.random.default_rng(seed)
    n = int((x1 - x0) * 8 / 0.03 ** 2)
    x = rng.uniform(x0, x1, n)
    y = rng.uniform(0, 8, n)
    z = 0.01 * x ** 2 + 0.02 * np.sin(2 * np.pi * (x + 0.3 * y) / 0.47) + z_offset
    pts = np.column_stack([x, y, z])
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    depth = 0.02 * np.sin(2 * np.pi * (x + 0.3 * y) / 0.47)
    return pts, normals, depth


def test_mosaic_of_two_overlapping_patches_keeps_one_layer():
    pa, na, da = _patch(0.0, 6.0, 1)
    pb, nb, db = _patch(3.0, 9.0, 2)
    grid = shared_grid([pa, pb], 0.1)
    a = AlignedScan(pa, na, da, project(pa, na, da, grid))
    b = AlignedScan(pb, nb, db, project(pb, nb, db, grid))
    mos = mosaic(a, b)
    assert mos.skipped is None and mos.seam is not None
    assert set(np.unique(mos.source)) == {SOURCE_LEFT, SOURCE_RIGHT, SOURCE_BLENDED}
    # the seam runs through the overlap (x in 3..6 mm), from bottom to top
    x_seam = grid.origin_mm[0] + mos.seam[:, 1] * grid.pitch_mm
    assert x_seam.min() > 3.0 and x_seam.max() < 6.0
    assert abs(mos.seam[0, 0] - mos.seam[-1, 0]) > 60
    # no double layer: the fused density is about one scan's, not two
    fused_in_overlap = np.count_nonzero((mos.points[:, 0] > 3.5) & (mos.points[:, 0] < 5.5))
    one_scan = np.count_nonzero((pa[:, 0] > 3.5) & (pa[:, 0] < 5.5))
    assert 0.8 * one_scan < fused_in_overlap < 1.3 * one_scan
    # left points only on the left of the seam band, right points only on its right
    assert mos.points[mos.source == SOURCE_LEFT, 0].max() < x_seam.max() + 0.05
    assert mos.points[mos.source == SOURCE_RIGHT, 0].min() > x_seam.min() - 0.05


def test_mosaic_skipped_when_one_scan_contains_the_other():
    pa, na, da = _patch(0.0, 9.0, 1)
    sel = (pa[:, 0] > 3) & (pa[:, 0] < 6) & (pa[:, 1] > 2) & (pa[:, 1] < 6)
    pb, nb, db = pa[sel], na[sel], da[sel]
    grid = shared_grid([pa, pb], 0.1)
    mos = mosaic(AlignedScan(pa, na, da, project(pa, na, da, grid)),
                 AlignedScan(pb, nb, db, project(pb, nb, db, grid)))
    assert mos.seam is None and "contains" in mos.skipped
    assert np.count_nonzero(mos.source == SOURCE_LEFT) == len(pa)
    assert np.count_nonzero(mos.source == SOURCE_RIGHT) < 0.01 * len(pb)


def test_depth_discrepancy_of_two_offset_surfaces():
    pa, na, da = _patch(0.0, 6.0, 1)
    pb, nb, db = _patch(0.0, 6.0, 2, z_offset=0.02)
    grid = shared_grid([pa, pb], 0.1)
    disc = depth_discrepancy(project(pa, na, da, grid), project(pb, nb, db, grid))
    assert abs(disc.mean_abs_mm - 0.02) < 0.003
    assert disc.ridge_correlation > 0.9
    pc, nc, dc = _patch(0.0, 6.0, 3)
    dc = np.random.default_rng(0).permutation(dc)          # unrelated relief
    assert abs(depth_discrepancy(project(pa, na, da, grid), project(pc, nc, dc, grid)).ridge_correlation) < 0.1


# ---------------------------------------------------------------------------------- ridge tools

def _ridge_image(shape, shift=(0, 0), seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    yy, xx = yy - shift[1], xx - shift[0]
    phase = 2 * np.pi * (xx + 6 * np.sin(yy / 17.0)) / 9.0 + 0.3 * np.sin(xx / 13.0 + yy / 29.0)
    return np.cos(phase) + 0.1 * rng.normal(size=shape)


def test_masked_ncc_finds_the_shift_of_a_ridge_pattern():
    big = _ridge_image((160, 200))
    a, b = big[:, :140], big[20:150, 60:200]              # b starts 60 columns and 20 rows into a
    ncc = masked_ncc(a, np.ones(a.shape, bool), b, np.ones(b.shape, bool), 2000)
    i, j = np.unravel_index(np.argmax(ncc), ncc.shape)
    assert (i - (b.shape[0] - 1), j - (b.shape[1] - 1)) == (20, 60)
    assert ncc.max() > 0.95


def test_match_blocks_finds_a_subpixel_shift():
    from scipy.ndimage import gaussian_filter, shift

    texture = gaussian_filter(np.random.default_rng(1).normal(size=(200, 200)), 2.0)
    a = texture
    b = shift(texture, (-2.3, 3.4), order=3, mode="wrap")     # b(x + 3.4, y - 2.3) = a(x, y)
    m = np.ones(a.shape, bool)
    centres, matches, peak = match_blocks(normalise_ridges(a, m, 6.0), m, normalise_ridges(b, m, 6.0), m,
                                          block_px=48, stride_px=40, search_px=8)
    assert len(peak) >= 4 and (peak > 0.8).all()
    assert np.allclose(matches - centres, [3.4, -2.3], atol=0.25)


def test_sample_position_map_is_nan_next_to_a_hole():
    pm = np.zeros((5, 5, 3))
    pm[..., 0] = np.arange(5)[None, :]
    pm[2, 3] = np.nan
    out = sample_position_map(pm, np.array([[1.5, 1.0], [2.5, 2.5]]))
    assert np.isclose(out[0, 0], 1.5) and np.isnan(out[1]).all()


# ---------------------------------------------------------------------------------- axis, rolled

def _shell(radius=8.0, half_angle_deg=120.0, length=24.0, spacing=0.06, tilt=None):
    th = np.radians(np.arange(-half_angle_deg, half_angle_deg, spacing / radius * 180 / np.pi))
    y = np.arange(0.0, length, spacing)
    tt, yy = np.meshgrid(th, y)
    pts = np.column_stack([radius * np.sin(tt).ravel(), yy.ravel(), radius * np.cos(tt).ravel()])
    normals = np.column_stack([np.sin(tt).ravel(), np.zeros(tt.size), np.cos(tt).ravel()])
    return pts, normals


def test_axis_frame_of_a_partial_cylinder():
    pts, _ = _shell(half_angle_deg=80.0)
    pose = Pose.from_euler_deg(0, 4, -3, translation=(2.0, -1.0, -100.0))
    frame = axis_frame(pose.apply(pts))
    back = frame.apply(pose.apply(pts))
    r = np.hypot(back[:, 0], back[:, 2])
    assert np.std(r) < 0.05 and abs(np.mean(r) - 8.0) < 0.05


def test_rolled_image_of_a_240_degree_shell_is_its_arc_length_wide():
    pts, normals = _shell(half_angle_deg=120.0, spacing=0.04)
    depth = 0.01 * np.cos(pts[:, 1] * 13.0)
    rolled = rolled_unwrap(pts, normals, depth, Pose())
    cols = np.flatnonzero(rolled.image.mask.any(axis=0))
    width_mm = (cols[-1] - cols[0] + 1) * 25.4 / 500
    assert abs(width_mm - 8.0 * np.radians(240.0)) < 0.4     # 33.5 mm, beyond any single view
    assert abs(rolled.area_mm2 - 8.0 * np.radians(240.0) * 24.0) / (8.0 * np.radians(240.0) * 24.0) < 0.03


def test_sides_without_a_seam_give_shared_pixels_to_the_container():
    a = _rect((30, 30), 0, 30, 0, 30)
    b = _rect((30, 30), 10, 20, 10, 20)
    side, separated = split_sides(a, b, None, SIDE_LEFT)
    assert not separated and (side[a] == SIDE_LEFT).all()


@pytest.mark.parametrize("peak", [0.0, 0.02])
def test_smooth_displacement_peak(peak):
    from core.phantom.scan import smooth_displacement

    pts = np.random.default_rng(0).uniform(-10, 10, size=(2000, 3))
    d = smooth_displacement(pts, np.random.default_rng(1), peak)
    assert np.isclose(np.linalg.norm(d, axis=1).max(), peak)


def test_unknown_fallback_is_refused():
    from core.errors import PipelineError
    from core.fusion import FusionParams

    with pytest.raises(PipelineError, match="ridge"):
        FusionParams(fallback=("ransac-everything",))
