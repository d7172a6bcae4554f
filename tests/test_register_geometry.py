"""Geometry of the contact registration: the scaled orthographic pose (minimal solver, RANSAC,
robust refit, boundary term), the 2D rigid alignment, deformation fields, frame choice."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.pose import Pose
from core.register.align2d import crop_region, fit_rigid, procrustes_2d
from core.register.deformation import deformation_field
from core.register.rolling import choose_frames, contact_area_mm2
from core.register.scaled_ortho import (platen_mm, project, ransac_pose, refine_pose,
                                        rotation_error_deg, solve_minimal)


def _random_pose(rng, max_deg=60.0):
    rv = rng.normal(size=3)
    rv *= np.radians(rng.uniform(0, max_deg)) / np.linalg.norm(rv)
    return Pose(Rotation.from_rotvec(rv).as_matrix(), np.array([*rng.uniform(-5, 5, 2), 0.0]),
                float(rng.uniform(0.8, 1.25)))


def _pad_points(rng, n):
    """Points on a curved finger-pad-like patch (mm)."""
    x = rng.uniform(-7, 7, n)
    y = rng.uniform(-9, 9, n)
    z = -0.06 * x ** 2 - 0.02 * y ** 2
    return np.stack([x, y, z], axis=1)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31))
def test_minimal_solver_recovers_a_scaled_orthographic_pose(seed):
    rng = np.random.default_rng(seed)
    pose = _random_pose(rng)
    p = rng.uniform(-8, 8, (1, 3, 3))
    a1, a2 = p[0, 1] - p[0, 0], p[0, 2] - p[0, 0]
    if np.linalg.norm(np.cross(a1, a2)) < 0.05 * max(np.linalg.norm(a1), np.linalg.norm(a2)) ** 2:
        return                                        # nearly collinear: degenerate by design
    q = project(pose, p[0])[None]
    rot, k, t, ok = solve_minimal(p, q)
    assert ok.all()
    errs = [rotation_error_deg(r, pose.rotation) for r in rot]
    best = int(np.argmin(errs))
    assert errs[best] < 1e-5
    assert k[best] == pytest.approx(pose.scale, rel=1e-8)
    assert np.allclose(t[best], pose.translation[:2], atol=1e-8)
    for r in rot:                                     # both are proper rotations
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.linalg.det(r) > 0


def test_minimal_solver_flags_collinear_triples():
    p = np.array([[[0, 0, 0], [1, 1, 1], [2, 2, 2.0]]])
    q = np.array([[[0, 0], [1, 1], [2, 2.0]]])
    assert not solve_minimal(p, q)[3].any()


def test_ransac_and_refit_find_the_pose_among_wrong_pairs():
    rng = np.random.default_rng(3)
    pose = _random_pose(rng, 40)
    pts = _pad_points(rng, 40)
    q = project(pose, pts) + rng.normal(0, 0.03, (40, 2))
    wrong = rng.choice(40, 14, replace=False)
    q[wrong] += rng.uniform(-6, 6, (14, 2))
    first = ransac_pose(pts, q, 0.3, np.random.default_rng(0))
    fit = refine_pose(pts[first.inliers], q[first.inliers], first.pose, 0.3)
    truth = np.ones(40, bool)
    truth[wrong] = False
    err = np.linalg.norm(project(fit.pose, pts) - q, axis=1)
    assert ((err < 0.3) == truth).mean() > 0.95
    assert fit.residual_mm < 0.06
    assert rotation_error_deg(fit.pose.rotation, pose.rotation) < 3.0


def test_ransac_needs_three_pairs():
    assert ransac_pose(np.zeros((2, 3)), np.zeros((2, 2)), 0.5, np.random.default_rng(0)) is None


def test_boundary_term_fixes_the_tilt():
    """A nearly flat patch leaves the tilt to the boundary: points at one height above the
    platen in the true pose pull the refit onto it."""
    rng = np.random.default_rng(5)
    pose = Pose.from_euler_deg(25, 8, 3, translation=(1.0, -2.0, 0.0))
    pts = _pad_points(rng, 30) * np.array([1, 1, 0.2])
    q = project(pose, pts) + rng.normal(0, 0.05, (30, 2))
    # boundary: points of a curved surface whose platen height (R p)_z is constant
    ang = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    local = np.stack([6 * np.cos(ang), 8 * np.sin(ang), np.full_like(ang, -1.5)], axis=1)
    bnd = local @ pose.rotation            # rows r with (R r)_z = -1.5
    bnd += rng.normal(0, 0.02, bnd.shape)
    start = Pose(Pose.from_euler_deg(25, -4, 3).rotation, pose.translation, 1.0)
    plain = refine_pose(pts, q, start, 0.3)
    with_b = refine_pose(pts, q, start, 0.3, boundary=bnd)
    assert rotation_error_deg(with_b.pose.rotation, pose.rotation) < 1.0
    assert with_b.boundary_rms_mm < 0.05
    assert rotation_error_deg(with_b.pose.rotation, pose.rotation) < \
        rotation_error_deg(plain.pose.rotation, pose.rotation)


def test_platen_frame_has_its_origin_at_the_image_centre():
    xy = platen_mm(np.array([[319.5, 319.5], [320.5, 0.0]]), 500.0, (640, 640))
    assert np.allclose(xy[0], 0.0)
    assert xy[1, 0] == pytest.approx(25.4 / 500) and xy[1, 1] == pytest.approx(319.5 * 25.4 / 500)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31), st.floats(-np.pi, np.pi), st.integers(0, 12))
def test_rigid_alignment_recovers_rotation_and_translation(seed, angle, n_wrong):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 400, (30, 2))
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    t = rng.uniform(-100, 100, 2)
    dst = src @ rot.T + t + rng.normal(0, 1.0, (30, 2))
    wrong = rng.choice(30, n_wrong, replace=False)
    dst[wrong] = rng.uniform(0, 400, (n_wrong, 2))
    fit = fit_rigid(src, dst, 6.0)
    assert np.allclose(fit.rotation, rot, atol=0.02)
    assert np.allclose(fit.translation, t, atol=5.0)
    assert fit.n_inliers >= 30 - n_wrong - 1
    assert fit.rms_px < 3.0


def test_procrustes_has_no_reflection():
    src = np.array([[0, 0], [1, 0], [0, 1.0]])
    dst = src * np.array([-1, 1])               # a mirror image
    rot, _ = procrustes_2d(src, dst)
    assert np.linalg.det(rot) == pytest.approx(1.0)


def test_deformation_of_a_rigid_motion_is_zero_and_of_a_stretch_is_not():
    rng = np.random.default_rng(1)
    src = rng.uniform(100, 500, (40, 2))
    c, s = np.cos(0.3), np.sin(0.3)
    rigid = deformation_field(src, src @ np.array([[c, -s], [s, c]]).T + [20, -5], None)
    assert rigid.mean_mm < 1e-6
    stretched = deformation_field(src, (src - 300) * 1.05 + 300, None)
    # 5 % stretch over points up to ~280 px from the centre: a mean of several pixels
    assert 0.1 < stretched.mean_mm < 0.5
    assert np.isnan(deformation_field(src[:3], src[:3], None).mean_mm)


def test_crop_region_grows_the_mask():
    m = np.zeros((50, 50), bool)
    m[20:30, 20:30] = True
    grown = crop_region(m, 5)
    assert grown[15, 25] and not grown[10, 25] and grown[m].all()


def test_frames_are_chosen_over_the_part_of_the_roll_with_contact():
    rng = np.random.default_rng(0)
    frames = np.full((30, 200, 200), 210, np.uint8)
    for i in range(6, 25):                       # ridges (texture) only in frames 6..24
        frames[i, 40:160, 50:150] = np.where(np.sin(np.arange(100) / 1.5) > 0, 60, 210)[None, :]
    frames = np.clip(frames + rng.normal(0, 3, frames.shape), 0, 255).astype(np.uint8)
    assert contact_area_mm2(frames[0]) == 0.0
    assert contact_area_mm2(frames[10]) == pytest.approx(120 * 100 * (25.4 / 500) ** 2, rel=0.2)
    choice = choose_frames(frames, 8)
    assert choice.indices[0] == 6 and choice.indices[-1] == 24 and len(choice.indices) == 8
    assert np.all(np.diff(choice.indices) >= 2)
    assert not choose_frames(frames[:5], 8).indices.size
