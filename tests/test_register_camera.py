"""The camera model of contactless registration: DLT, RANSAC, E_g refinement, decomposition, PnP."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.errors import InputError
from core.phantom.photo import distort_pixels
from core.register import camera as cam


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def _scene(rng, n=40, depth_spread=6.0, K=None):
    """A finger-like scene: points within +-8 mm laterally, +-depth_spread/2 in depth, about 60 mm
    in front of a camera with phone intrinsics (OpenCV frame)."""
    K = cam.intrinsics(1800.0, (1200, 1600)) if K is None else K
    R = _rotation(rng)
    pts_cam = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-12, 12, n),
                               60.0 + rng.uniform(-depth_spread / 2, depth_spread / 2, n)])
    t = rng.normal(0, 3, 3)
    X = (pts_cam - t) @ R                     # world points: R X + t = pts_cam
    P = cam.compose(K, R, t)
    uv, _ = cam.project(P, X)
    return K, R, t, P, X, uv


def _paper_decomposition(P):
    """The paper's own steps, written independently: QR of H^-1, K = R_d^-1, R = Q_d^T, sign
    correction S, t = S R_d h (K normalised to K_33 = 1)."""
    H, h = P[:, :3], P[:, 3]
    if np.linalg.det(H) < 0:
        H, h = -H, -h
    Qd, Rd = np.linalg.qr(np.linalg.inv(H))
    S = np.diag(np.sign(np.diag(Rd)))
    K = np.linalg.inv(S @ Rd)        # (S R_d)^-1 = R_d^-1 S: positive diagonal
    R = (Qd @ S).T
    t = S @ Rd @ h                   # K t = h for the unnormalised K: the scale of P cancels
    return K / K[2, 2], R, t


def test_dlt_recovers_the_camera_from_exact_pairs():
    rng = np.random.default_rng(1)
    K, R, t, P, X, uv = _scene(rng)
    est = cam.dlt(uv, X)
    assert np.max(cam.reprojection_errors(est, uv, X)) < 1e-6
    c = cam.decompose(est)
    assert np.allclose(c.K, K, rtol=1e-6, atol=1e-4)
    assert np.allclose(c.R, R, atol=1e-8)
    assert np.allclose(c.t, t, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), fx=st.floats(300, 5000), aspect=st.floats(0.8, 1.25),
       skew=st.floats(-50, 50), cx=st.floats(0, 1200), cy=st.floats(0, 1600),
       flip=st.booleans())
def test_decomposition_inverts_composition_and_agrees_with_the_paper(seed, fx, aspect, skew, cx, cy, flip):
    rng = np.random.default_rng(seed)
    K = np.array([[fx, skew, cx], [0.0, fx * aspect, cy], [0.0, 0.0, 1.0]])
    R, t = _rotation(rng), rng.normal(0, 20, 3)
    P = cam.compose(K, R, t) * (-3.7 if flip else 2.1)        # P is defined up to scale and sign
    c = cam.decompose(P)
    assert np.all(np.diag(c.K) > 0) and np.isclose(np.linalg.det(c.R), 1.0)
    assert np.allclose(c.K, K, rtol=1e-7, atol=1e-6)
    assert np.allclose(c.R, R, atol=1e-8) and np.allclose(c.t, t, atol=1e-6)
    Kp, Rp, tp = _paper_decomposition(P)
    assert np.allclose(c.K, Kp, rtol=1e-7, atol=1e-6)
    assert np.allclose(c.R, Rp, atol=1e-8) and np.allclose(c.t, tp, atol=1e-6)


def test_decompose_refuses_a_singular_camera():
    P = np.zeros((3, 4))
    P[:, 3] = 1.0
    with pytest.raises(InputError):
        cam.decompose(P)


def test_dlt_needs_six_pairs():
    with pytest.raises(InputError, match="at least 6"):
        cam.dlt(np.zeros((5, 2)), np.zeros((5, 3)))


def test_batched_dlt_matches_the_single_one():
    rng = np.random.default_rng(2)
    _, _, _, P, X, uv = _scene(rng, n=30)
    uv = uv + rng.normal(0, 1.0, uv.shape)
    samples = np.array([rng.choice(30, 8, replace=False) for _ in range(5)])
    batch = cam.dlt_batch(uv, X, samples)
    for s, Pb in zip(samples, batch):
        single = cam.dlt(uv[s], X[s])
        assert np.allclose(Pb / np.linalg.norm(Pb), single / np.linalg.norm(single), atol=1e-6)


def test_ransac_finds_the_inliers_among_outliers():
    rng = np.random.default_rng(3)
    _, _, _, P, X, uv = _scene(rng, n=60)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    bad = rng.choice(60, 24, replace=False)                   # 40 % outliers
    noisy[bad] += rng.uniform(40, 200, (24, 2)) * rng.choice([-1, 1], (24, 2))
    res = cam.ransac_dlt(noisy, X, 3.0, rng=np.random.default_rng(0), hypotheses=800)
    truth = np.ones(60, bool)
    truth[bad] = False
    assert res.P is not None
    assert np.array_equal(res.inliers, truth)


def test_ransac_discards_mirror_cameras():
    """A camera with det H < 0 once its points are in front is a reflection, not a camera."""
    rng = np.random.default_rng(4)
    _, _, _, P, X, uv = _scene(rng, n=30)
    mirrored = X * np.array([1.0, 1.0, -1.0])                # the mirror image of the scene...
    P_m = P @ np.diag([1.0, 1.0, -1.0, 1.0])                  # ...seen by the mirrored camera
    uv_m, depth = cam.project(P_m, mirrored)
    assert np.all(depth > 0) and np.linalg.det(P_m[:, :3]) < 0
    res = cam.ransac_dlt(uv_m, mirrored, 2.0, rng=np.random.default_rng(0), hypotheses=200)
    assert res.P is None


def test_refine_lowers_the_geometric_error():
    rng = np.random.default_rng(5)
    _, _, _, P, X, uv = _scene(rng, n=50)
    noisy = uv + rng.normal(0, 2.0, uv.shape)
    P0 = cam.dlt(noisy, X)
    P1 = cam.refine(P0, noisy, X)
    e0 = np.mean(cam.reprojection_errors(P0, noisy, X) ** 2)
    e1 = np.mean(cam.reprojection_errors(P1, noisy, X) ** 2)
    assert e1 <= e0 + 1e-9


def test_constrained_refinement_recovers_a_phone_camera():
    rng = np.random.default_rng(6)
    K, R, t, P, X, uv = _scene(rng, n=60, depth_spread=12.0)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    c = cam.refine_constrained(cam.dlt(noisy, X), noisy, X, (1200, 1600))
    assert abs(c.focal_px[0] / K[0, 0] - 1) < 0.03
    assert cam.rotation_error_deg(c.R, R) < 0.5


def test_weighted_refinement_with_rank_one_weights_only_sees_the_normal_component():
    rng = np.random.default_rng(7)
    K, R, t, P, X, uv = _scene(rng, n=80, depth_spread=12.0)
    n = rng.normal(size=(80, 2))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    along = np.stack([-n[:, 1], n[:, 0]], axis=1)
    # big errors along each constraint's free direction must not move the camera
    shifted = uv + along * rng.uniform(-30, 30, (80, 1))
    W = np.einsum("ni,nj->nij", n, n)
    start = cam.Camera(cam.compose(cam.intrinsics(1700.0, (1200, 1600)), R, t + 0.3), cam.intrinsics(1700.0, (1200, 1600)), R, t + 0.3)
    c = cam.refine_weighted(start, X, shifted, W, (1200, 1600), "constrained", loss="linear")
    assert abs(c.focal_px[0] / K[0, 0] - 1) < 0.01
    assert cam.rotation_error_deg(c.R, R) < 0.1


def test_distortion_models_agree():
    K = cam.intrinsics(1200.0, (1200, 1600))
    px = np.array([[100.0, 200.0], [600.0, 800.0], [1100.0, 1500.0]])
    d = np.array([-0.1, 0.02, 0.0, 0.0, 0.0])
    assert np.allclose(cam.distort(px, K, d), distort_pixels(px, K, d))


def test_radial_model_recovers_the_lens_distortion():
    rng = np.random.default_rng(8)
    K, R, t, P, X, _ = _scene(rng, n=120, depth_spread=12.0)
    X = X * 3.0                                               # spread the points over the photo
    dist = np.array([-0.08, 0.01, 0.0, 0.0, 0.0])
    truth = cam.Camera(cam.compose(K, R, t), K, R, t, dist)
    uv, depth = truth.project(X)
    keep = (depth > 0) & (uv[:, 0] > 0) & (uv[:, 0] < 1200) & (uv[:, 1] > 0) & (uv[:, 1] < 1600)
    uv, X = uv[keep], X[keep]
    start = cam.refine_constrained(cam.dlt(uv, X), uv, X, (1200, 1600))
    W = np.repeat(np.eye(2)[None], len(uv), axis=0)
    c = cam.refine_weighted(start, X, uv, W, (1200, 1600), "constrained-radial", loss="linear")
    err = np.linalg.norm(c.project(X)[0] - uv, axis=1)
    assert np.max(err) < 0.05
    assert abs(c.dist[0] - dist[0]) < 0.01


def test_calibrated_pnp():
    rng = np.random.default_rng(9)
    K, R, t, P, X, uv = _scene(rng, n=50)
    noisy = uv + rng.normal(0, 0.5, uv.shape)
    noisy[:10] += 300.0
    c, inl = cam.solve_pnp(noisy, X, K, 3.0)
    assert c is not None and inl[10:].all() and not inl[:10].any()
    assert cam.rotation_error_deg(c.R, R) < 0.5
