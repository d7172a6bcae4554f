"""Tests of core.visualize: local surface depth (Alg. 1, signed) and the orthographic visualisation.

Synthetic inputs with known answers: cylinders and planes with sinusoidal ridges of known phase.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import cKDTree

from core.errors import PointCloudError
from core.image import ImageModality
from core.pointcloud import PointCloud
from core.pose import Pose
from core.visualize import (LocalDepth, equalize_grey, fill_holes, finger_mask, local_depth,
                            normalise_depth, smallest_eigenvector, visible_points, visualize)

R_CYL = 8.0
PERIOD = 0.45
AMP = 0.02


def ridged_cylinder(max_deg=60.0, length=2.5, spacing=0.04, noise=0.0, seed=0, hole=None):
    """Scanner-like sampling (regular in x, y) of a cylinder of radius 8 mm along y, seen from +z,
    with ridges along y: radial relief ``AMP * cos(2 pi R theta / PERIOD)`` (phase known).

    Returns (points (N, 3), relief (N,), theta (N,)).
    """
    rng = np.random.default_rng(seed)
    xmax = R_CYL * np.sin(np.radians(max_deg))
    xs = np.arange(-xmax, xmax, spacing)
    ys = np.arange(0.0, length, spacing)
    x, y = np.meshgrid(xs, ys)
    x = x.ravel()
    y = y.ravel()
    theta = np.arcsin(x / R_CYL)
    relief = AMP * np.cos(2 * np.pi * R_CYL * theta / PERIOD)
    rad = R_CYL + relief
    pts = np.stack([rad * np.sin(theta), y, rad * np.cos(theta)], axis=1)
    if noise:
        pts[:, 2] += rng.normal(0, noise, len(pts))
    if hole is not None:
        cx, cy, r = hole
        keep = (pts[:, 0] - cx) ** 2 + (pts[:, 1] - cy) ** 2 > r * r
        pts, relief, theta = pts[keep], relief[keep], theta[keep]
    return pts, relief, theta


def literal_depth(points, radius, index):
    """Alg. 1 point by point (radius query, mean, SVD), normals toward +z (the viewer)."""
    tree = cKDTree(points)
    out = np.empty(len(index))
    for k, i in enumerate(index):
        nb = points[tree.query_ball_point(points[i], radius)]
        c = nb.mean(axis=0)
        n = np.linalg.svd(nb - c)[2][-1]
        if n[2] < 0:
            n = -n
        out[k] = (points[i] - c) @ n
    return out


@pytest.fixture(scope="module")
def cylinder():
    return ridged_cylinder(max_deg=75.0, noise=0.002)


# ---------------------------------------------------------------------------- local depth

def test_exact_method_is_the_literal_definition(cylinder):
    pts, _, _ = cylinder
    idx = np.random.default_rng(1).choice(len(pts), 300, replace=False)
    ld = local_depth(pts, 0.15, method="exact")
    assert ld.method == "exact"
    np.testing.assert_allclose(ld.depth[idx], literal_depth(pts, 0.15, idx), atol=1e-12)


def test_grid_method_agrees_with_exact_ball_even_on_steep_flanks(cylinder):
    pts, _, theta = cylinder
    exact = local_depth(pts, 0.15, method="exact")
    grid = local_depth(pts, 0.15, method="grid")
    assert grid.method == "grid"
    assert np.corrcoef(grid.depth, exact.depth)[0, 1] >= 0.98
    steep = np.abs(theta) > np.radians(50)            # slope > 1.2: a plain xy disc fails here
    assert np.corrcoef(grid.depth[steep], exact.depth[steep])[0, 1] >= 0.97
    # normals agree too (PCA of nearly the same neighbourhood)
    assert np.median(np.sum(grid.normals * exact.normals, axis=1)) > 0.999
    assert np.median(np.abs(grid.counts - exact.counts) / exact.counts) < 0.1


def test_depth_is_positive_on_ridges_and_negative_in_valleys(cylinder):
    pts, relief, _ = cylinder
    ld = local_depth(pts, 0.15)
    assert np.corrcoef(ld.depth, relief)[0, 1] > 0.9
    assert np.mean(ld.depth[relief > 0.8 * AMP] > 0) > 0.99
    assert np.mean(ld.depth[relief < -0.8 * AMP] < 0) > 0.99


def test_normals_are_pca_normals_toward_viewer(cylinder):
    pts, _, theta = cylinder
    ld = local_depth(pts, 0.15)
    assert np.all(ld.normals[:, 2] > 0)
    np.testing.assert_allclose(np.linalg.norm(ld.normals, axis=1), 1.0, atol=1e-9)
    radial = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    # ridges tilt the local plane by at most atan(2 pi AMP / PERIOD) ~ 16 degrees
    assert np.min(np.sum(ld.normals * radial, axis=1)) > np.cos(np.radians(20))


def test_normalised_depth_is_eq_dn():
    d = np.array([-2.0, 0.0, 2.0, 6.0])
    np.testing.assert_allclose(normalise_depth(d), [0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(normalise_depth(np.full(3, 0.1)), 0.5)


def test_smallest_eigenvector_matches_eigh():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(500, 3, 3)) * [1.0, 0.7, 0.05]
    c = a @ a.transpose(0, 2, 1)
    v = smallest_eigenvector(c[:, 0, 0], c[:, 0, 1], c[:, 0, 2], c[:, 1, 1], c[:, 1, 2], c[:, 2, 2])
    ref = np.linalg.eigh(c)[1][:, :, 0]
    np.testing.assert_allclose(np.abs(np.sum(v * ref, axis=1)), 1.0, atol=1e-9)


@settings(max_examples=12, deadline=None)
@given(tilt=st.floats(0.0, 60.0), azimuth=st.floats(0.0, 360.0), phase=st.floats(0.0, 6.28))
def test_grid_matches_exact_on_tilted_ridged_planes(tilt, azimuth, phase):
    """Property: on a ridged plane at any tilt up to 60 degrees (seen from +z, sampled regularly
    in x, y every 0.04 mm) the grid method reproduces the exact ball neighbourhood. Steeper, the
    ball holds fewer than ~20 points and the cell quantisation shows (documented: corr ~0.9 at
    66 degrees, ~0.8 at 72 degrees on this sampling)."""
    rng = np.random.default_rng(0)
    t = np.radians(tilt)
    a = np.radians(azimuth)
    gdir = np.array([np.cos(a), np.sin(a)])
    slope = np.tan(t)
    n = 55
    x, y = np.meshgrid(np.arange(n) * 0.04, np.arange(n) * 0.04)
    x, y = x.ravel(), y.ravel()
    # distance along the tilted plane in the slope direction, then ridges in it
    along = (x * gdir[0] + y * gdir[1]) * np.sqrt(1 + slope ** 2)
    z = slope * (x * gdir[0] + y * gdir[1]) + AMP * np.cos(2 * np.pi * along / PERIOD + phase) / np.cos(t)
    pts = np.stack([x, y, z], axis=1) + rng.normal(0, 0.001, (n * n, 3))
    exact = local_depth(pts, 0.15, method="exact")
    grid = local_depth(pts, 0.15, method="grid")
    inner = (x > 0.3) & (x < n * 0.04 - 0.3) & (y > 0.3) & (y < n * 0.04 - 0.3)
    assert np.corrcoef(grid.depth[inner], exact.depth[inner])[0, 1] > 0.97


@settings(max_examples=10, deadline=None)
@given(roll=st.floats(-40, 40), pitch=st.floats(-40, 40), yaw=st.floats(-180, 180),
       shift=st.tuples(*[st.floats(-50, 50)] * 3))
def test_exact_depth_is_invariant_under_rigid_motion(roll, pitch, yaw, shift):
    # spacing 0.047: no pair of points sits exactly at r (ties are decided by rounding)
    pts, _, _ = ridged_cylinder(max_deg=30.0, length=1.0, spacing=0.047)
    ref = local_depth(pts, 0.15, method="exact")
    pose = Pose.from_euler_deg(roll, pitch, yaw, translation=shift)
    moved = local_depth(pose.apply(pts), 0.15, method="exact")
    np.testing.assert_allclose(moved.depth, ref.depth, atol=1e-9)
    carried = ref.transformed(pose)
    np.testing.assert_allclose(np.abs(np.sum(carried.normals * moved.normals, 1)), 1.0, atol=1e-6)


# ---------------------------------------------------------------------------- bad input

def test_empty_cloud_is_refused():
    with pytest.raises(PointCloudError, match="at least"):
        local_depth(np.zeros((0, 3)))


def test_too_few_points_is_refused():
    with pytest.raises(PointCloudError, match="at least"):
        local_depth(np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates_are_refused(bad):
    pts, _, _ = ridged_cylinder(max_deg=20, length=0.5)
    pts[7, 1] = bad
    with pytest.raises(PointCloudError, match="NaN or infinite"):
        local_depth(pts)
    with pytest.raises(PointCloudError, match="NaN or infinite"):
        visualize(pts)


def test_cloud_in_metres_is_detected_by_its_size():
    pts, _, _ = ridged_cylinder(max_deg=60, length=2.0, spacing=0.05)
    with pytest.raises(PointCloudError, match="metres"):
        local_depth(pts / 1000.0)


def test_too_sparse_for_the_radius_is_refused_with_advice():
    pts, _, _ = ridged_cylinder(max_deg=40, length=3.0, spacing=0.3)
    with pytest.raises(PointCloudError, match="larger radius"):
        local_depth(pts, 0.15)


@pytest.mark.parametrize("method", ["exact", "grid"])
def test_duplicated_points_leave_the_depth_unchanged(method):
    """Duplicating every point scales every neighbourhood sum by 2: centroid, covariance and
    depth are unchanged (the documented result for duplicates)."""
    pts, _, _ = ridged_cylinder(max_deg=40, length=1.5)
    # off the lattice: points exactly on grid-cell borders would fall either way on rounding
    pts[:, :2] += np.random.default_rng(5).uniform(-0.01, 0.01, (len(pts), 2))
    once = local_depth(pts, 0.15, method=method)
    twice = local_depth(np.concatenate([pts, pts]), 0.15, method=method)
    np.testing.assert_allclose(twice.depth[:len(pts)], once.depth, atol=1e-9)
    np.testing.assert_allclose(twice.counts[:len(pts)], 2 * once.counts, atol=1)


def test_flat_plane_gives_zero_depth_and_uniform_grey():
    x, y = np.meshgrid(np.arange(0, 6, 0.04), np.arange(0, 5, 0.04))
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, 3.0)], axis=1)
    ld = local_depth(pts)
    np.testing.assert_allclose(ld.depth, 0.0, atol=1e-12)
    np.testing.assert_allclose(ld.normalised, 0.5)
    vis = visualize(pts, depth=ld)
    assert vis.image.mask.mean() > 0.8
    inside = vis.image.pixels[vis.image.mask]
    assert inside.max() - inside.min() <= 1       # nothing to show: one grey level


def test_sphere_is_seen_as_a_disc_up_to_85_degrees():
    rng = np.random.default_rng(2)
    rs = 6.0
    x, y = np.meshgrid(np.arange(-rs, rs, 0.05), np.arange(-rs, rs, 0.05))
    keep = x ** 2 + y ** 2 < (rs * np.sin(np.radians(88))) ** 2
    x, y = x[keep], y[keep]
    pts = np.stack([x, y, np.sqrt(rs ** 2 - x ** 2 - y ** 2)], axis=1)
    pts[:, 2] += rng.normal(0, 0.001, len(pts))
    vis = visualize(pts)
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.median(np.sum(vis.depth.normals * radial, 1)) > 0.999
    angle = np.degrees(np.arccos(np.clip(radial[:, 2], -1, 1)))
    # near the rim the xy-regular sampling leaves 2-4 points per ball (in a row): PCA normals are
    # poor there with the exact definition too, so only the well-sampled part is checked strictly
    assert vis.visible[angle > 87.0].mean() < 0.2
    assert vis.visible[angle < 75.0].mean() > 0.999
    area = vis.image.mask.sum() * vis.pitch_mm ** 2
    expected = np.pi * (rs * np.sin(np.radians(85))) ** 2
    assert abs(area - expected) / expected < 0.03


# ---------------------------------------------------------------------------- visualisation

def test_visualisation_geometry_and_maps(cylinder):
    pts, relief, _ = cylinder
    vis = visualize(pts, ppi=500)
    img = vis.image
    assert img.modality == ImageModality.VISUALISED_3D and img.ppi == 500
    assert vis.pitch_mm == pytest.approx(25.4 / 500)
    width_mm = img.mask.any(axis=0).sum() * vis.pitch_mm
    assert width_mm == pytest.approx(2 * R_CYL * np.sin(np.radians(75)), abs=0.15)
    m = img.mask
    pm = img.position_map
    assert np.all(np.isfinite(pm[m])) and np.all(np.isnan(pm[~m]))
    rad = np.hypot(pm[m][:, 0], pm[m][:, 2])
    assert np.percentile(np.abs(rad - R_CYL), 95) < AMP + 0.01
    # each pixel's 3D point projects back onto that pixel
    rows, cols = np.nonzero(m)
    pix = vis.pixel_of(pm[m])
    assert np.percentile(np.hypot(pix[:, 0] - cols, pix[:, 1] - rows), 95) < 0.75
    assert np.all(img.normal_map[m][:, 2] > 0)


def test_visualisation_shows_ridges_bright_at_their_known_phase(cylinder):
    pts, _, _ = cylinder
    vis = visualize(pts)
    m = vis.image.mask & vis.observed
    pm = vis.image.position_map[m]
    theta = np.arctan2(pm[:, 0], pm[:, 2])
    phase_truth = np.cos(2 * np.pi * R_CYL * theta / PERIOD)
    assert np.corrcoef(vis.image.pixels[m].astype(float), phase_truth)[0, 1] > 0.8


def test_holes_are_filled_inside_the_finger():
    pts, _, _ = ridged_cylinder(max_deg=50, length=4.0, hole=(0.5, 2.0, 0.5))
    vis = visualize(pts)
    col, row = np.rint(vis.pixel_of(np.array([[0.5, 2.0]]))[0]).astype(int)
    assert not vis.observed[row, col] and vis.image.mask[row, col]
    p = vis.image.position_map[row, col]
    assert abs(np.hypot(p[0], p[2]) - R_CYL) < 0.03          # interpolated onto the surface


def test_view_at_the_viewer_only_visibility():
    n = np.array([[0, 0, 1.0], [np.sin(np.radians(84)), 0, np.cos(np.radians(84))],
                  [np.sin(np.radians(86)), 0, np.cos(np.radians(86))], [0, 0, -1.0]])
    np.testing.assert_array_equal(visible_points(n), [True, True, False, False])


def test_mask_closes_sampling_gaps_and_fills_enclosed_holes():
    obs = np.zeros((40, 40), bool)
    obs[5:35:2, 5:35] = True                # every other row sampled
    obs[15:20, 15:20] = False
    m = finger_mask(obs, close_px=2)
    assert m[5:34, 5:35].all() and not m[:4].any() and not m[36:].any()


def test_fill_holes_interpolates_linear_fields_exactly():
    yy, xx = np.mgrid[0:30, 0:30].astype(float)
    vals = np.dstack([2 * xx + 3 * yy])
    known = np.ones((30, 30), bool)
    known[10:14, 12:16] = False
    out = fill_holes(np.where(known[..., None], vals, 0), known, np.ones_like(known))
    np.testing.assert_allclose(out[10:14, 12:16, 0], vals[10:14, 12:16, 0], atol=1e-9)


def test_equalisation_spreads_grey_levels_over_the_mask_only():
    rng = np.random.default_rng(0)
    g = rng.uniform(0.4, 0.6, (50, 50))
    mask = np.zeros((50, 50), bool)
    mask[10:40, 10:40] = True
    out = equalize_grey(g, mask, "hist")
    assert out[~mask].max() == 0
    assert out[mask].min() <= 2 and out[mask].max() >= 253
    assert abs(np.median(out[mask]) - 128) < 6
    assert equalize_grey(g, mask, "clahe")[mask].std() > 0
    with pytest.raises(PointCloudError):
        visualize(np.zeros((10, 3)) + np.arange(10)[:, None], equalize="bogus")
