"""Tests of core.unwrap (Alg. 2, eqs. u_int, v_int, map_unwrap) and core.views.

A ridged cylinder has known arc lengths (R * theta) and a known ridge phase in the unwrapped image.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.errors import PipelineError
from core.image import ImageModality
from core.pointcloud import PointCloud
from core.pose import Pose
from core.unwrap import _invert_rows, arc_length_coordinates, unfolding_centre, unwrap
from core.views import generic_view, principal_pose, view_at_pose
from core.visualize import visualize

R_CYL = 8.0
PERIOD = 0.45
AMP = 0.02


def ridged_cylinder(max_deg=75.0, length=3.0, spacing=0.04, noise=0.002, seed=0):
    """Cylinder of radius 8 mm along y, sampled regularly in x, y (a scan seen from +z), with
    ridges along y: radial relief ``AMP * cos(2 pi R theta / PERIOD)``."""
    rng = np.random.default_rng(seed)
    xmax = R_CYL * np.sin(np.radians(max_deg))
    x, y = np.meshgrid(np.arange(-xmax, xmax, spacing), np.arange(0.0, length, spacing))
    theta = np.arcsin(x.ravel() / R_CYL)
    rad = R_CYL + AMP * np.cos(2 * np.pi * R_CYL * theta / PERIOD)
    pts = np.stack([rad * np.sin(theta), y.ravel(), rad * np.cos(theta)], axis=1)
    pts[:, 2] += rng.normal(0, noise, len(pts))
    return pts


@pytest.fixture(scope="module")
def cyl_vis():
    return visualize(ridged_cylinder())


@pytest.fixture(scope="module")
def cyl_unwrap(cyl_vis):
    return unwrap(cyl_vis)


def test_unwrapped_width_is_the_arc_length(cyl_vis, cyl_unwrap):
    uw = cyl_unwrap
    assert uw.image.modality == ImageModality.UNWRAPPED_3D
    assert uw.image.ppi == cyl_vis.image.ppi
    arc = 2 * R_CYL * np.radians(75)                      # 20.9 mm; the orthographic width is 15.5
    width = uw.image.mask.any(axis=0).sum() * uw.pitch_mm
    assert width == pytest.approx(arc, rel=0.015)
    assert cyl_vis.image.mask.any(axis=0).sum() * cyl_vis.pitch_mm < 0.8 * arc
    # along the axis nothing is stretched
    height = uw.image.mask.any(axis=1).sum() * uw.pitch_mm
    assert height == pytest.approx(cyl_vis.image.mask.any(axis=1).sum() * cyl_vis.pitch_mm, abs=0.1)


def test_u_is_the_true_arc_length_from_the_centre(cyl_vis, cyl_unwrap):
    uw = cyl_unwrap
    m = cyl_vis.image.mask
    pm = cyl_vis.image.position_map
    theta = np.arctan2(pm[..., 0], pm[..., 2])
    c_theta = theta[uw.centre[1], uw.centre[0]]
    true_u = R_CYL * (theta - c_theta)
    inner = m & (np.abs(theta) < np.radians(70))
    err = np.abs(uw.u_mm[inner] - true_u[inner])
    assert np.percentile(err, 95) < 0.08                  # mm, over arcs up to 10 mm
    assert np.abs(uw.v_mm[inner] - (pm[..., 1][uw.centre[1], uw.centre[0]] - pm[..., 1][inner])).max() < 0.05


def test_centre_is_at_the_flattest_place(cyl_vis, cyl_unwrap):
    col, row = cyl_unwrap.centre
    x = cyl_vis.image.position_map[row, col, 0]
    assert abs(x) < 0.3                                   # the apex line of the cylinder (x = 0)


def test_unwrapped_ridges_have_constant_period_and_known_phase(cyl_unwrap):
    img = cyl_unwrap.image
    m = img.mask
    pm = img.position_map
    theta = np.arctan2(pm[..., 0], pm[..., 2])
    truth = np.cos(2 * np.pi * R_CYL * theta / PERIOD)
    assert np.corrcoef(img.pixels[m].astype(float), truth[m])[0, 1] > 0.8
    # the period in the image is PERIOD everywhere, also on the flanks
    rows = np.nonzero(m.any(axis=1))[0]
    line = img.pixels[rows[len(rows) // 2]].astype(float)
    cols = np.nonzero(m[rows[len(rows) // 2]])[0]
    seg = line[cols] - line[cols].mean()
    spec = np.abs(np.fft.rfft(seg * np.hanning(len(seg))))
    freq = np.fft.rfftfreq(len(seg), d=cyl_unwrap.pitch_mm)
    assert 1 / freq[np.argmax(spec[1:]) + 1] == pytest.approx(PERIOD, rel=0.03)


def test_every_unwrapped_pixel_maps_onto_the_surface(cyl_unwrap):
    img = cyl_unwrap.image
    m = img.mask
    pm = img.position_map
    assert np.all(np.isfinite(pm[m])) and np.all(np.isnan(pm[~m]))
    rad = np.hypot(pm[m][:, 0], pm[m][:, 2])
    assert np.percentile(np.abs(rad - R_CYL), 95) < AMP + 0.01
    assert np.all(img.pixels[~m] == 0)
    assert np.all(np.isfinite(cyl_unwrap.source_col[m])) and np.all(np.isnan(cyl_unwrap.source_col[~m]))


def test_forward_map_agrees_with_the_remap(cyl_vis, cyl_unwrap):
    uw = cyl_unwrap
    rows, cols = np.nonzero(uw.image.mask)
    pick = np.random.default_rng(0).choice(len(rows), 500, replace=False)
    back = uw.forward(uw.source_col[rows[pick], cols[pick]], uw.source_row[rows[pick], cols[pick]])
    assert np.percentile(np.hypot(back[:, 0] - cols[pick], back[:, 1] - rows[pick]), 95) < 0.6


def test_plane_unwraps_to_itself():
    x, y = np.meshgrid(np.arange(0, 4, 0.03), np.arange(0, 3, 0.03))
    z = 0.02 * np.cos(2 * np.pi * x / PERIOD)
    vis = visualize(np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1))
    uw = unwrap(vis)
    # ridge relief is smoothed away before the arc length: no stretching
    assert uw.image.mask.sum() == pytest.approx(vis.image.mask.sum(), rel=0.02)
    assert abs(uw.image.shape[1] - vis.image.shape[1]) <= 2


def test_sphere_central_row_arc_length():
    rs = 6.0
    x, y = np.meshgrid(np.arange(-rs, rs, 0.04), np.arange(-rs, rs, 0.04))
    keep = x ** 2 + y ** 2 < (rs * np.sin(np.radians(80))) ** 2
    pts = np.stack([x[keep], y[keep], np.sqrt(rs ** 2 - x[keep] ** 2 - y[keep] ** 2)], axis=1)
    vis = visualize(pts)
    uw = unwrap(vis)
    row = uw.centre[1]
    cols = np.nonzero(vis.image.mask[row])[0]
    u = uw.u_mm[row, cols]
    true = rs * np.arcsin(np.clip(vis.image.position_map[row, cols, 0] / rs, -1, 1))
    inner = np.abs(true) < rs * np.radians(70)
    assert np.abs((u - u[np.argmin(np.abs(true))]) - true)[inner].max() < 0.1


def test_arc_length_coordinates_of_a_constant_slope():
    g = np.full((5, 9), 0.75)                            # sqrt(1 + 0.75^2) = 1.25
    u, v = arc_length_coordinates(g, np.zeros_like(g), np.array([4, 2]), 0.1)
    np.testing.assert_allclose(u[0], (np.arange(9) - 4) * 0.125)
    np.testing.assert_allclose(v[:, 0], (np.arange(5) - 2) * 0.1)


def test_unfolding_centre_is_the_gradient_minimum():
    yy, xx = np.mgrid[0:60, 0:80]
    gx = (xx - 50) / 40.0
    gy = (yy - 20) / 40.0
    c = unfolding_centre(gx, gy, np.ones((60, 80), bool), 0.05, smooth_mm=0.0, margin_mm=0.2)
    np.testing.assert_array_equal(c, [50, 20])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), rows=st.integers(1, 6), length=st.integers(2, 40))
def test_batched_row_inversion_matches_interp(seed, rows, length):
    rng = np.random.default_rng(seed)
    f = np.cumsum(rng.uniform(0.2, 3.0, (rows, length)), axis=1) + rng.uniform(-5, 5, (rows, 1))
    targets = np.linspace(f.min() - 1, f.max() + 1, 37)
    inv = _invert_rows(f, targets)
    for i in range(rows):
        inside = (targets >= f[i, 0]) & (targets <= f[i, -1])
        expect = np.interp(targets, f[i], np.arange(length))
        np.testing.assert_allclose(inv[i, inside], expect[inside], atol=1e-9)
        assert np.all(np.isnan(inv[i, ~inside]))


def test_empty_mask_is_a_pipeline_error(cyl_vis):
    import copy

    vis = copy.copy(cyl_vis)
    vis.image = copy.copy(cyl_vis.image)
    vis.image.mask = np.zeros_like(cyl_vis.image.mask)
    with pytest.raises(PipelineError, match="empty mask"):
        unwrap(vis)


# ---------------------------------------------------------------------------- views

def test_generic_view_is_the_cloud_frame_and_view_at_pose_rotates():
    pts = ridged_cylinder(max_deg=80.0, length=2.0)
    cloud = PointCloud(pts)
    gen = generic_view(cloud)
    assert np.allclose(gen.pose.rotation, np.eye(3))
    # rolling the cylinder about its axis moves the apex sideways, the unwrapped width stays
    rolled = view_at_pose(cloud, Pose.from_euler_deg(roll=20.0), depth=gen.depth)
    w_gen = gen.unwrapped.image.mask.any(axis=0).sum()
    w_rol = rolled.unwrapped.image.mask.any(axis=0).sum()
    assert w_rol == pytest.approx(w_gen, rel=0.1)        # 85-degree cut trims a little more
    assert rolled.view.image.mask.any(axis=0).sum() < gen.view.image.mask.any(axis=0).sum()
    # the position maps come back to the cloud frame
    back = rolled.positions_in_cloud_frame(rolled.unwrapped.image.position_map)
    m = rolled.unwrapped.image.mask
    assert np.percentile(np.abs(np.hypot(back[m][:, 0], back[m][:, 2]) - R_CYL), 95) < 0.03


def test_principal_frame_puts_the_long_axis_on_y():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3)) * [3.0, 9.0, 0.5]
    rot = Pose.from_euler_deg(10, 20, 30).rotation
    pose = principal_pose(PointCloud(pts @ rot.T))
    moved = pose.apply(pts @ rot.T)
    sd = moved.std(axis=0)
    assert sd[1] > sd[0] > sd[2]
    np.testing.assert_allclose(moved.mean(axis=0), 0.0, atol=1e-9)


# ---------------------------------------------------------------------------- command line

def test_unwrap_command_writes_image_sidecar_and_view(tmp_path):
    from core.io.image_io import read_image
    from core.io.pointcloud_io import write_ply
    from station.cli import main

    scan = tmp_path / "scan.ply"
    write_ply(scan, PointCloud(ridged_cylinder(max_deg=70.0, length=2.0)))
    out = tmp_path / "finger.png"
    assert main(["unwrap", str(scan), "--out", str(out), "--view", "--ppi", "500"]) == 0
    img = read_image(out)
    assert img.ppi == pytest.approx(500)
    side = np.load(tmp_path / "finger.npz")
    assert side["mask"].shape == img.pixels.shape
    pm = side["position_map"]
    assert np.all(np.isfinite(pm[side["mask"]]))
    rad = np.hypot(pm[side["mask"]][:, 0], pm[side["mask"]][:, 2])
    assert np.percentile(np.abs(rad - R_CYL), 95) < 0.03
    assert (tmp_path / "finger.view.png").exists() and (tmp_path / "finger.view.npz").exists()
    assert str(side["modality"][0]) == "unwrapped-3d" and float(side["ppi"][0]) == 500.0


def test_unwrap_command_reports_bad_input(tmp_path, capsys):
    from core.io.pointcloud_io import write_ply
    from station.cli import main

    scan = tmp_path / "metres.ply"
    write_ply(scan, PointCloud(ridged_cylinder(max_deg=60.0, length=2.0) / 1000.0))
    assert main(["unwrap", str(scan), "--out", str(tmp_path / "x.png")]) == 1
    assert "metres" in capsys.readouterr().err
    assert main(["unwrap", str(scan), "--out", str(tmp_path / "x.jpg2")]) == 1


# ---------------------------------------------------------------------------- evaluation helpers

def test_phantom_scans_are_those_of_simulate_finger():
    from core.phantom.simulate import SimulationProfile, simulate_finger
    from station.evaluation.unwrap import phantom_scans

    tiny = SimulationProfile("tiny", scan_spacing_mm=0.15, photo_size=(64, 64), contact_frames=2,
                             contact_size_px=(64, 64), contact_coarse_mm=0.3)
    finger = simulate_finger(3, "ring", tiny)
    _, minutiae, scans = phantom_scans(3, "ring", 0.15)
    for a, b in zip(finger.scans, scans):
        np.testing.assert_array_equal(a.cloud.points, b.cloud.points)
        np.testing.assert_allclose(a.pose.matrix(), b.pose.matrix())
    np.testing.assert_array_equal(finger.minutiae.positions, minutiae.positions)


def test_grid_geodesics_reproduce_helix_lengths_on_a_cylinder():
    """Validation of the geodesic reference (and of its metrication correction) on a cylinder,
    where the geodesic between (s1, y1) and (s2, y2) is the helix sqrt(ds^2 + dy^2)."""
    from station.evaluation.unwrap import grid_geodesics, stencil_bias

    assert 1.0 < stencil_bias() < 1.003
    h = 0.1
    s, y = np.meshgrid(np.arange(0, 18, h), np.arange(0, 14, h))
    pts = np.stack([R_CYL * np.sin(s / R_CYL), y, R_CYL * np.cos(s / R_CYL)], axis=-1)
    rng = np.random.default_rng(4)
    nodes = np.stack([rng.integers(5, s.shape[0] - 5, 25), rng.integers(5, s.shape[1] - 5, 25)], 1)
    geo = grid_geodesics(pts, np.ones(s.shape, bool), nodes)
    ds = (nodes[:, None, 1] - nodes[None, :, 1]) * h
    dy = (nodes[:, None, 0] - nodes[None, :, 0]) * h
    true = np.hypot(ds, dy)
    far = true > 3.0
    rel = (geo[far] - true[far]) / true[far]
    assert np.abs(rel).max() < 0.004 and abs(np.mean(rel)) < 0.0015


def test_locate_in_image_gives_arc_distances_on_the_unwrapped_cylinder(cyl_unwrap):
    from station.evaluation.unwrap import locate_in_image

    theta = np.radians([-50.0, -20.0, 10.0, 45.0])
    yy = np.array([0.6, 2.2, 1.4, 2.0])
    pts = np.stack([R_CYL * np.sin(theta), yy, R_CYL * np.cos(theta)], 1)
    xy = locate_in_image(cyl_unwrap.image, pts, tol_mm=0.1)
    assert np.all(np.isfinite(xy))
    d_img = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) * cyl_unwrap.pitch_mm
    d_true = np.hypot(R_CYL * (theta[:, None] - theta[None, :]), yy[:, None] - yy[None, :])
    off = ~np.eye(4, dtype=bool)
    assert np.max(np.abs(d_img[off] - d_true[off]) / d_true[off]) < 0.015
    assert np.all(np.isnan(locate_in_image(cyl_unwrap.image, np.array([[0.0, 1.0, 0.0]]))))


def test_eval_unwrap_stage_reports_every_figure(capsys):
    import json

    from station.cli import main

    assert main(["eval", "unwrap", "--seed", "2", "--n", "1", "--kind", "middle", "--spacing", "0.08",
                 "--reference-points", "300", "--pixels", "3000", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    for key in ("points", "depth_corr_reference", "ridge_corr", "geodesic_rel_err_median",
                "ortho_rel_err_median", "map_err_mm_p95", "seconds_visualize", "seconds_unwrap"):
        assert key in figures and np.isfinite(figures[key]), key
    assert figures["scans"] == 2
    assert figures["depth_corr_reference"] > 0.9
    assert figures["geodesic_rel_err_median"] < figures["ortho_rel_err_median"]
