"""Tests of the simulated sensors of a phantom finger: scans, photos, contact impressions, simulate_finger.

Mostly on the SMALL profile (same code paths as FULL); one slow test checks the full-profile scan density.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.errors import InputError
from core.finger import FingerKind
from core.phantom.contact import depth_from_pressure, sampled_indices, simulate_contact
from core.phantom.photo import CV_FROM_SENSOR, project
from core.phantom.scan import ScanConditions, simulate_scan
from core.phantom.simulate import FULL, SMALL, PhantomFinger, SimulationProfile, simulate_finger


@pytest.fixture(scope="module")
def finger() -> PhantomFinger:
    return simulate_finger(11, "index", SMALL)


def test_simulate_finger_returns_every_capture_with_its_names(finger):
    assert finger.kind == FingerKind.INDEX and finger.seed == 11
    assert [s.name for s in finger.scans] == ["scan-left", "scan-right"]
    assert [p.name for p in finger.photos] == ["photo-frontal", "photo-left", "photo-right"]
    c = finger.contact
    assert c.frames.shape == (SMALL.contact_frames, 640, 640) and c.frames.dtype == np.uint8
    assert SMALL.contact_frames == 10
    assert c.sampled.tolist() == [0, 1, 3, 4, 5, 6, 8, 9]      # i * 9 / 7 rounded, by hand
    assert set(c.uw_maps) >= set(int(i) for i in c.sampled)
    assert c.ppi == 500 and c.pressure == 1.0
    assert 0.03 <= finger.relief_mm <= 0.08
    assert len(finger.minutiae) == len(finger.surface.minutiae_3d())
    assert {"pattern", "scan-left", "photo-frontal", "contact", "total"} <= set(finger.timings_s)
    assert finger.scan("scan-right") is finger.scans[1] and finger.photo("photo-left") is finger.photos[1]
    with pytest.raises(InputError):
        finger.scan("scan-top")


def test_truth_dict_is_json_and_carries_the_truth(finger):
    import json
    data = json.loads(json.dumps(finger.truth_dict(), allow_nan=False))
    assert data["kind"] == "index" and data["seed"] == 11
    assert np.allclose(data["minutiae"]["positions_mm"], finger.minutiae.positions)
    assert np.allclose(data["photos"][0]["P"], finger.photos[0].P)
    assert np.allclose(data["scans"][1]["pose"]["rotation"], finger.scans[1].pose.rotation)
    px = np.array(data["contact"]["minutiae_px"], dtype=float)
    assert np.allclose(px, finger.contact.minutiae_px, equal_nan=True)
    assert data["contact"]["sampled"] == finger.contact.sampled.tolist()


def _assert_same(a: PhantomFinger, b: PhantomFinger) -> None:
    assert np.array_equal(a.pattern.ridges, b.pattern.ridges)
    assert np.array_equal(a.minutiae.positions, b.minutiae.positions)
    for sa, sb in zip(a.scans, b.scans):
        assert np.array_equal(sa.cloud.points, sb.cloud.points)
        assert np.array_equal(sa.pose.matrix(), sb.pose.matrix())
    for pa, pb in zip(a.photos, b.photos):
        assert pa.jpeg == pb.jpeg and np.array_equal(pa.P, pb.P)
    assert np.array_equal(a.contact.frames, b.contact.frames)
    assert np.array_equal(a.contact.minutiae_px, b.contact.minutiae_px, equal_nan=True)


#: An even smaller profile for the determinism checks (same code paths again).
TINY = SimulationProfile("tiny", scan_spacing_mm=0.2, photo_size=(240, 320), contact_frames=3,
                         contact_coarse_mm=0.2)


def test_same_seed_gives_identical_arrays_and_bytes_and_other_seeds_differ():
    first = simulate_finger(11, "index", TINY)
    _assert_same(first, simulate_finger(11, "index", TINY))
    other = simulate_finger(12, "index", TINY)
    assert other.shape != first.shape
    assert not np.array_equal(other.scans[0].cloud.points[:100], first.scans[0].cloud.points[:100])
    assert other.photos[0].jpeg != first.photos[0].jpeg
    assert not np.array_equal(other.contact.frames[0], first.contact.frames[0])


def test_parts_draw_from_independent_generators():
    base = simulate_finger(11, "index", TINY)
    pressed = simulate_finger(11, "index", TINY, pressure=1.4)      # only the contact part changes
    assert np.array_equal(base.scans[0].cloud.points, pressed.scans[0].cloud.points)
    assert base.photos[2].jpeg == pressed.photos[2].jpeg
    assert np.array_equal(base.contact.poses[0].rotation, pressed.contact.poses[0].rotation)
    assert pressed.contact.area_mm2[1] > base.contact.area_mm2[1]
    weak = simulate_finger(11, "index", TINY, weak_relief=True)
    assert 0.012 <= weak.relief_mm <= 0.018
    assert weak.shape == base.shape and np.array_equal(weak.pattern.ridges, base.pattern.ridges)


def test_phantom_surface_gives_the_same_surface_and_scans(finger):
    from core.phantom.simulate import phantom_surface
    surface, rngs = phantom_surface(11, "index")
    assert surface.shape == finger.shape and surface.relief_mm == finger.relief_mm
    scan = simulate_scan(surface, rngs["scan-left"], name="scan-left", spacing_mm=SMALL.scan_spacing_mm)
    assert np.array_equal(scan.cloud.points, finger.scans[0].cloud.points)


def test_bad_arguments_raise_typed_errors():
    with pytest.raises(InputError):
        simulate_finger(-1)
    with pytest.raises(InputError):
        simulate_finger(1, "toe", SMALL)
    with pytest.raises(InputError):
        simulate_finger(1, "index", SMALL, pressure=0.0)
    with pytest.raises(InputError, match="unknown scans .'left'."):      # a typo, not normal scans
        simulate_finger(1, "index", SMALL, scan_conditions={"left": ScanConditions(roll_deg=(54.0, 60.0))})


# ---- scans -------------------------------------------------------------------------------------

def test_scan_true_pose_maps_noise_free_points_to_the_cloud_within_the_noise(finger):
    for scan in finger.scans:
        pred = scan.pose.apply(scan.truth.points_finger)
        diff = scan.cloud.points - pred
        assert np.max(np.abs(diff[:, :2])) < 1e-9                      # noise is along the view ray
        assert abs(np.std(diff[:, 2]) - scan.noise_mm) < 0.2 * scan.noise_mm
        assert np.max(np.abs(diff[:, 2])) < 6 * scan.noise_mm
        assert 0.002 <= scan.noise_mm <= 0.005
        # the truth is on the true surface, with its relief
        assert np.allclose(scan.truth.points_finger, finger.surface.point_at(scan.truth.u, scan.truth.w))
        assert np.allclose(scan.truth.relief_mm, finger.surface.relief(scan.truth.u, scan.truth.w))
        assert scan.cloud.normals is None and scan.cloud.attributes == {}


def test_scans_view_the_sides_with_different_rigid_poses(finger):
    left, right = finger.scans
    roll_l, pitch_l, yaw_l = left.pose.euler_deg
    roll_r, _, _ = right.pose.euler_deg
    assert 35 <= roll_l <= 45 and -45 <= roll_r <= -35
    assert abs(pitch_l) <= 6 and abs(yaw_l) <= 6
    assert np.median(left.truth.u) < -2.0 < 2.0 < np.median(right.truth.u)  # -x side vs +x side
    # both see the pad centre line: an overlap to register
    assert np.any(np.abs(left.truth.u) < 0.5) and np.any(np.abs(right.truth.u) < 0.5)
    assert not np.allclose(left.pose.translation, right.pose.translation)


def test_scan_points_are_visible_not_occluded_and_facing_the_scanner(finger):
    scan = finger.scans[0]
    surf = finger.surface
    fr = surf.frame(scan.truth.u, scan.truth.w)
    facing = fr.normals @ scan.pose.rotation[2]
    assert facing.min() > np.cos(np.radians(84.5))
    # nothing of the (dense) true surface lies in front of a scan point along its view ray
    dense = surf.sample(0.04)
    dp = scan.pose.apply(dense.points)
    tree = cKDTree(dp[:, :2])
    idx = np.random.default_rng(0).choice(len(scan.cloud), 1500, replace=False)
    pts = scan.pose.apply(scan.truth.points_finger[idx])
    hits = tree.query_ball_point(pts[:, :2], r=0.03)
    tu, tw = scan.truth.u[idx], scan.truth.w[idx]
    front = np.full(len(idx), -np.inf)
    for i, h in enumerate(hits):   # an occluder is skin elsewhere (> 0.5 mm away in u, w)
        h = np.asarray(h, int)
        far = h[np.hypot(dense.u[h] - tu[i], dense.w[h] - tw[i]) > 0.5]
        if len(far):
            front[i] = dp[far, 2].max()
    assert np.all(front <= pts[:, 2] + 0.01)
    assert np.isfinite(front).mean() > 0.9                     # the far side is behind, not in front


def test_scan_has_holes_and_grazing_dropout(finger):
    scan = finger.scans[1]
    pts = scan.cloud.points
    # regular grid in the image plane: nearest neighbours at the grid pitch
    d, _ = cKDTree(pts[:, :2]).query(pts[:, :2], k=2)
    assert np.median(d[:, 1]) == pytest.approx(scan.spacing_mm, rel=0.02)
    # holes: grid cells inside the silhouette without points
    g = scan.spacing_mm
    col = np.rint((pts[:, 0] - pts[:, 0].min()) / g).astype(int)
    row = np.rint((pts[:, 1] - pts[:, 1].min()) / g).astype(int)
    occ = np.zeros((row.max() + 1, col.max() + 1), np.uint8)
    occ[row, col] = 1
    filled = cv2.morphologyEx(occ, cv2.MORPH_CLOSE, np.ones((25, 25), np.uint8))
    assert (filled.sum() - occ.sum()) > 20


@pytest.mark.slow
def test_full_profile_scan_point_count_and_spacing(finger):
    t_scan = simulate_scan(finger.surface, np.random.default_rng(3), name="scan-left",
                           spacing_mm=FULL.scan_spacing_mm)
    n = len(t_scan.cloud)
    assert 250_000 <= n <= 700_000
    pts = t_scan.cloud.points
    sub = np.random.default_rng(1).choice(n, 20000, replace=False)
    d, _ = cKDTree(pts).query(pts[sub], k=2)
    assert 0.03 <= np.median(d[:, 1]) <= 0.05


# ---- photos ------------------------------------------------------------------------------------

def test_photo_P_projects_true_minutiae_to_their_stored_pixels(finger):
    m = finger.minutiae
    for photo in finger.photos:
        K, pose = photo.K, photo.pose
        assert np.allclose(photo.P, K @ CV_FROM_SENSOR @ np.hstack([pose.rotation, pose.translation[:, None]]))
        px, depth = project(photo.P, m.positions)
        assert np.allclose(px, photo.minutiae_px) and np.all(depth > 0)
        # the same through the pose and a pinhole by hand
        pc = pose.apply(m.positions) @ CV_FROM_SENSOR.T
        assert np.allclose(K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2], px[:, 0])
        # the decomposition gives back K and the camera rotation
        k2, r2, _, _, _, _, _ = cv2.decomposeProjectionMatrix(photo.P)
        assert np.allclose(k2 / k2[2, 2], K, atol=1e-6)
        assert np.allclose(r2, CV_FROM_SENSOR @ pose.rotation, atol=1e-6)
        vis = photo.minutiae_visible
        assert 0.3 * len(m) < vis.sum() <= len(m)
        ic, ir = np.rint(px[vis]).astype(int).T
        assert np.all(photo.mask[ir, ic])
        # the skin seen at the minutia's pixel is the minutia (within a pixel's footprint)
        uw = photo.uw[ir, ic]
        mm_per_px = -pose.translation[2] / K[0, 0]
        err = np.hypot(uw[:, 0] - m.u[vis], uw[:, 1] - m.w[vis])
        assert np.median(err) < mm_per_px and np.all(np.isnan(photo.uw[~photo.mask]))


def test_photo_lens_distortion_is_opencvs_and_the_image_map_inverts_it():
    """distort_pixels (the truth's minutia pixels) against cv2.projectPoints, and the image's
    remap grid (_undistort_grid) against distort_pixels: the photo and its truth share one lens."""
    from core.phantom.photo import _undistort_grid, camera_matrix, distort_pixels
    w, h = 480, 640
    K = camera_matrix(w, h, 0.8 * max(w, h))
    d = np.array([-0.12, 0.03, 0.0, 0.0, 0.0])
    pts = np.random.default_rng(0).uniform([-0.3, -0.4, 1.0], [0.3, 0.4, 1.0], (200, 3))
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, d)
    assert np.allclose(distort_pixels(pts[:, :2] * np.diag(K)[:2] + K[:2, 2], K, d), ref[:, 0], atol=1e-9)
    mx, my = _undistort_grid(K, d, (w, h))
    back = distort_pixels(np.stack([mx.ravel(), my.ravel()], axis=1).astype(np.float64), K, d)
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    assert np.abs(back - np.stack([cols.ravel(), rows.ravel()], axis=1)).max() < 0.01   # pixels


@pytest.mark.parametrize("bad", [dict(defocus_px=(2.0, 1.0)), dict(creases=(-1, 2)), dict(jpeg_quality=0),
                                 dict(probability=1.5), dict(focal_factor=(0.0, 0.5)),
                                 dict(radial_k1=(0.1, -0.1))])
def test_photo_conditions_are_checked(bad):
    from core.phantom.photo import PhotoConditions
    with pytest.raises(InputError, match="PhotoConditions." + next(iter(bad))):
        PhotoConditions(**bad)


def test_photo_views_intrinsics_and_jpeg(finger):
    w, h = SMALL.photo_size
    rolls = []
    for photo in finger.photos:
        assert photo.rgb.shape == (h, w, 3) and photo.rgb.dtype == np.uint8
        dec = cv2.cvtColor(cv2.imdecode(np.frombuffer(photo.jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        assert np.array_equal(dec, photo.rgb)
        assert photo.jpeg[:2] == b"\xff\xd8"
        assert 1.2 * max(w, h) <= photo.K[0, 0] <= 1.5 * max(w, h)
        roll, pitch, yaw = photo.pose.euler_deg
        assert abs(roll) <= 20 and abs(pitch) <= 6 and abs(yaw) <= 5
        rolls.append(roll)
        # the finger is a few hundred pixels wide (scaled with the image size)
        widths = photo.mask.sum(axis=1)
        assert 0.4 * w <= np.percentile(widths, 90) <= 0.75 * w
        # the finger is brighter-textured than flat: ridge shading gives local contrast
        grey = cv2.cvtColor(photo.rgb, cv2.COLOR_RGB2GRAY).astype(float)
        hp = grey - cv2.GaussianBlur(grey, (0, 0), 4)
        inner = cv2.erode(photo.mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
        assert hp[inner].std() > 3.0
    assert rolls[1] > 10 and rolls[2] < -10 and abs(rolls[0]) <= 5


def test_photo_minutiae_visibility_excludes_the_far_side(finger):
    left = finger.photo("photo-left")      # shows the finger's -x side
    m = finger.minutiae
    vis = left.minutiae_visible
    assert np.mean(m.u[vis]) < np.mean(m.u)
    far = m.u > 0.8 * finger.surface.half_perimeter(m.w) * 0.6
    assert not np.any(vis & far & (np.abs(m.u) > 12.0))


# ---- contact -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def press(finger):
    return {p: simulate_contact(finger.surface, np.random.default_rng(5), pressure=p) for p in (0.6, 1.0, 1.6)}


def test_contact_area_in_range_and_increasing_with_pressure(press):
    areas = [press[p].area_mm2 for p in (0.6, 1.0, 1.6)]
    assert 120.0 <= areas[1] <= 280.0
    assert areas[0] < areas[1] < areas[2]
    assert depth_from_pressure(1.0) == pytest.approx(1.7)
    for imp in press.values():
        assert imp.mask.sum() * (25.4 / 500) ** 2 == pytest.approx(imp.area_mm2)


def test_contact_pose_puts_the_first_contact_point_on_the_platen(finger, press):
    imp = press[1.0]
    surf = finger.surface
    fc = imp.pose.apply(surf.point_at(*imp.first_contact_uw, with_relief=False)[None])[0]
    assert abs(fc[2]) < 1e-9                                            # touches the platen z = 0
    base = surf.sample(0.1)
    z = imp.pose.apply(base.points - base.relief[:, None] * base.normals)[:, 2]
    assert z.max() < 1e-4                                               # nothing goes through it
    col, row = np.rint(imp.first_contact_px).astype(int)
    assert imp.mask[row, col]
    assert np.hypot(*(imp.uw[row, col] - imp.first_contact_uw)) < 0.06
    # the undeformed contact region is what lies within the pressing depth of the platen
    inside = imp.pose.apply(surf.point_at(imp.uw[imp.mask][:, 0], imp.uw[imp.mask][:, 1], with_relief=False))[:, 2]
    assert inside.min() >= -imp.depth_mm - 0.01


def test_normal_pressure_frame_holds_30_to_80_true_minutiae(press):
    assert 30 <= press[1.0].minutiae_inside.sum() <= 80


def test_uw_map_at_a_minutia_pixel_is_the_minutia(finger, press):
    imp = press[1.0]
    m = finger.minutiae
    ins = imp.minutiae_inside
    ic, ir = np.rint(imp.minutiae_px[ins]).astype(int).T
    uw = imp.uw[ir, ic]
    assert np.all(np.isfinite(uw))
    err = np.hypot(uw[:, 0] - m.u[ins], uw[:, 1] - m.w[ins])
    assert np.max(err) < 25.4 / 500 * 1.5             # within a pixel (and its skin stretch)
    # outside the contact region there is no skin
    assert np.all(np.isnan(imp.uw[~imp.mask]))
    assert np.all(np.isfinite(imp.uw[imp.mask]))


def test_contact_minutia_directions_follow_the_skin(finger, press):
    imp = press[1.0]
    m = finger.minutiae
    errs = []
    for i in np.flatnonzero(imp.minutiae_inside):   # a few dozen minutiae
        d = imp.minutiae_direction[i]
        a = imp.minutiae_px[i]
        b = a + 4.0 * np.array([np.cos(d), -np.sin(d)])
        ia, ib = np.rint(a).astype(int), np.rint(b).astype(int)
        uwa, uwb = imp.uw[ia[1], ia[0]], imp.uw[ib[1], ib[0]]
        if not np.all(np.isfinite(uwb)):
            continue
        step = uwb - uwa                              # in (u, w); the 2D direction is (cos, -sin)
        errs.append(abs(np.angle(np.exp(1j * (np.arctan2(-step[1], step[0]) - m.direction_2d[i])))))
    assert len(errs) >= 20
    assert np.degrees(np.median(errs)) < 12 and np.degrees(np.max(errs)) < 45


def test_photo_minutia_directions_are_the_projected_3d_directions(finger):
    m = finger.minutiae
    photo = finger.photo("photo-frontal")
    vis = photo.minutiae_visible
    ahead, _ = project(photo.P, m.positions[vis] + 0.2 * m.directions[vis])
    v = ahead - photo.minutiae_px[vis]
    ang = np.arctan2(-v[:, 1], v[:, 0])
    assert np.degrees(np.max(np.abs(np.angle(np.exp(1j * (ang - photo.minutiae_direction[vis])))))) < 2
    # frontal view: the image direction is close to the pattern's (u right, w down the image)
    diff = np.abs(np.angle(np.exp(1j * (photo.minutiae_direction[vis] - m.direction_2d[vis]))))
    assert np.degrees(np.median(diff)) < 20


def test_contact_frame_shows_dark_ridge_crests_of_the_true_pattern(finger, press):
    imp = press[1.0]
    surf = finger.surface
    inner = cv2.erode(imp.mask.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
    prof = surf.ridge_profile(imp.uw[inner][:, 0], imp.uw[inner][:, 1])
    grey = imp.image[inner].astype(float)
    assert grey[prof > 0.8].mean() + 100 < grey[prof < 0.2].mean()        # crests dark, valleys light
    assert np.corrcoef(prof, grey)[0, 1] < -0.8
    assert imp.image[~cv2.dilate(imp.mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)].mean() > 180


def test_true_minutiae_are_ridge_endings_and_bifurcations_in_the_frame(finger, press):
    """Around a true ending, the binarised frame has one ridge crossing a small circle more (or
    less, for a bifurcation seen in the valleys) than the count of crests on the far side; we
    check the weaker, robust property: the frame, inverted, matches the pattern around each
    minutia (same ridges in the same place)."""
    imp = press[1.0]
    m = finger.minutiae
    surf = finger.surface
    ins = np.flatnonzero(imp.minutiae_inside)
    good = 0
    for i in ins:   # a few dozen minutiae
        c, r = np.rint(imp.minutiae_px[i]).astype(int)
        win = (slice(r - 8, r + 9), slice(c - 8, c + 9))
        uw = imp.uw[win]
        if not np.all(np.isfinite(uw)):
            continue
        prof = surf.ridge_profile(uw[..., 0], uw[..., 1])
        assert abs(prof[8, 8] - surf.ridge_profile(m.u[i], m.w[i])) < 0.35
        good += np.corrcoef(prof.ravel(), -imp.image[win].ravel().astype(float))[0, 1] > 0.7
    assert good >= 0.8 * len(ins)


def test_rolling_sequence_rolls_across_the_platen(finger):
    c = finger.contact
    assert c.roll_deg[0] == pytest.approx(-c.roll_deg[-1])
    assert 40 <= c.roll_deg[-1] <= 60
    assert np.all(np.diff(c.roll_deg) > 0)
    assert np.all((0 <= c.pitch_deg) & (c.pitch_deg <= 15)) and np.all(np.abs(c.yaw_deg) <= 8)
    cols = np.array([np.nonzero(mk)[1].mean() for mk in c.masks])
    assert cols[0] - cols[-1] > 100                                     # rolls toward -x
    assert np.all(c.area_mm2 > 50)
    # a skin point lands at about the same place in every frame where it is in contact
    inside = c.minutiae_inside
    spread = [np.ptp(c.minutiae_px[inside[:, j], j, 0]) for j in range(inside.shape[1]) if inside[:, j].sum() >= 3]
    assert np.median(spread) < 40                                     # pixels (distortion, flattening)
    for k in c.sampled:
        assert c.uw_maps[int(k)].shape == (640, 640, 2)
        imp = c.impression(k)
        col, row = np.rint(imp.first_contact_px).astype(int)
        assert imp.mask[row, col] and np.hypot(*(imp.uw[row, col] - imp.first_contact_uw)) < 0.06
    assert np.all(np.diff(c.first_contact_uw[:, 0]) < 0)                # the contact rolls to -u
    with pytest.raises(InputError):
        c.impression(len(c.frames))


def test_elastic_distortion_is_small_smooth_and_zero_at_the_first_contact():
    from core.phantom.contact import ElasticDistortion
    x, y = np.meshgrid(np.linspace(-8, 8, 41), np.linspace(-12, 6, 46))
    for seed in range(20):
        d = ElasticDistortion.random(np.random.default_rng(seed))
        dx, dy = d(x, y, (0.0, 0.0))
        assert np.hypot(dx, dy).max() < 0.8
        cx, cy = d(np.array([0.0]), np.array([0.0]), (0.0, 0.0), t=0.5)
        assert abs(cx[0]) < 1e-12 and abs(cy[0]) < 1e-12
        near = np.hypot(x, y) < 3.0
        assert np.hypot(dx, dy)[near].max() < 0.1                   # larger toward the boundary
        gx = np.gradient(dx, 0.4, axis=1)
        assert np.abs(gx).max() < 0.35                                # no folds


def test_sampled_indices_are_uniform():
    assert list(sampled_indices(80)) == [0, 11, 23, 34, 45, 56, 68, 79]
    # i * 23 / 7 = 0, 3.29, 6.57, 9.86, 13.14, 16.43, 19.71, 23 rounded by hand
    assert list(sampled_indices(24)) == [0, 3, 7, 10, 13, 16, 20, 23]
    assert list(sampled_indices(6, 3)) == [0, 3, 5]              # 2.5 rounds up
