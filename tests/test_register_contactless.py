"""Contactless registration on a phantom finger: photo preprocessing, camera, bridge, bad inputs,
the register-photo command, the evaluation stage and the pipeline stage's storage.

Measured against the phantom's truth (true camera, true minutiae pixels, true finger mask). The
finger is simulated once per module at the small profile (0.1 mm scans, 480 x 640 photos).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from core.minutiae.frequency import block_periods
from core.minutiae.photo import preprocess_photo, segment_finger
from core.phantom.photo import HARD_PHOTOS, simulate_photo
from core.phantom.simulate import phantom_surface
from core.register.contactless import RegistrationParams, register_photo
from core.register.finger3d import prepare_reference
from station.evaluation.contactless import phantom_finger, truth_errors

SEED = 4


@pytest.fixture(scope="module")
def finger():
    data = phantom_finger(SEED, "index", profile="small", contact=False)
    data["ref"] = prepare_reference(data["cloud"])
    return data


@pytest.fixture(scope="module")
def frontal(finger):
    ph = finger["photos"][0]
    return ph, register_photo(ph.rgb, finger["ref"])


@pytest.fixture(scope="module")
def other_photo():
    """A photo of another finger (another seed), same profile."""
    surface, rngs = phantom_surface(SEED + 50)
    return simulate_photo(surface, rngs["photo-frontal"], name="photo-frontal", size=(480, 640))


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


# ------------------------------------------------------------------------------ preprocessing

def test_segmentation_finds_the_finger(finger):
    for ph in finger["photos"]:
        mask, period = segment_finger(ph.rgb)
        assert _iou(mask, ph.mask) > 0.85
        assert 4.0 < period < 20.0


def test_segmentation_in_a_cluttered_scene():
    """Clutter with stripes and skin-coloured objects (the hard photos' background)."""
    surface, rngs = phantom_surface(SEED)
    ph = simulate_photo(surface, rngs["photo-frontal"], name="photo-frontal", size=(480, 640),
                        conditions=HARD_PHOTOS)
    mask, _ = segment_finger(ph.rgb)
    # most of the finger is found, and what is found is mostly finger
    assert (mask & ph.mask).sum() / ph.mask.sum() > 0.6
    assert (mask & ph.mask).sum() / max(mask.sum(), 1) > 0.6


def test_scale_normalisation_gives_the_target_period(finger):
    ph = finger["photos"][1]
    target = finger["ref"].period_px
    pre = preprocess_photo(ph.rgb, target_period_px=target)
    img = pre.image
    per, strength = block_periods((255 - img.pixels).astype(np.float32), img.foreground, block=32, step=16,
                                  min_period=5, max_period=15)
    measured = np.median(per[strength >= np.median(strength)])
    assert abs(measured / target - 1) < 0.12
    assert img.ppi == 500.0 and img.modality.value == "contactless"
    # the map back to the photo: the preprocessed image's finger lies on the photo's finger
    rr, cc = np.nonzero(img.foreground)
    uv = np.rint(pre.to_photo(np.stack([cc, rr], 1).astype(float))).astype(int)
    inside = ph.mask[np.clip(uv[:, 1], 0, 639), np.clip(uv[:, 0], 0, 479)]
    assert inside.mean() > 0.95
    assert np.allclose(pre.from_photo(pre.to_photo(np.array([[3.0, 7.0]]))), [[3.0, 7.0]])


def test_preprocessing_takes_a_grey_photo(finger):
    grey = cv2.cvtColor(finger["photos"][0].rgb, cv2.COLOR_RGB2GRAY)
    pre = preprocess_photo(grey)
    assert pre.image is not None and pre.reason is None


# --------------------------------------------------------------------------------- bad inputs

def _no_finger(rng):
    """A scene without a finger: the phantom's cluttered background alone."""
    from core.phantom.photo import _background, _clutter
    img = _clutter(rng, _background(rng, 640, 480))
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("case", ["no finger", "tiny", "over-exposed", "blank"])
def test_bad_photos_are_not_registered_and_say_why(finger, case):
    ph = finger["photos"][0]
    if case == "no finger":
        rgb, words = _no_finger(np.random.default_rng(3)), "no finger"
    elif case == "tiny":
        rgb, words = cv2.resize(ph.rgb, (40, 54), interpolation=cv2.INTER_AREA), "too small"
    elif case == "over-exposed":
        rgb = np.clip(ph.rgb.astype(np.float32) * 4.0, 0, 255).astype(np.uint8)
        words = "over-exposed"
    else:
        rgb, words = np.full((640, 480, 3), 128, np.uint8), "no finger"
    reg = register_photo(rgb, finger["ref"])
    assert not reg.registered
    assert words in reg.reason
    assert reg.bridged is None


def test_a_photo_of_another_finger_is_not_registered(finger, other_photo):
    reg = register_photo(other_photo.rgb, finger["ref"])
    assert not reg.registered
    assert reg.reason


def test_a_small_finger_image_is_too_small(finger):
    """A photo with the finger far away: too few pixels for ridges."""
    ph = finger["photos"][0]
    small = cv2.resize(ph.rgb, (120, 160), interpolation=cv2.INTER_AREA)
    canvas = np.full((640, 480, 3), 60, np.uint8)
    canvas[240:400, 180:300] = small
    reg = register_photo(canvas, finger["ref"])
    assert not reg.registered and reg.reason


# ---------------------------------------------------------------------------------- registration

def test_genuine_photo_gets_the_true_camera(finger, frontal):
    ph, reg = frontal
    assert reg.registered, reg.reason
    err = truth_errors(reg, ph, finger["surface"])
    assert err["reproj_ridges"] < 0.5
    assert err["focal_rel_err"] < 0.1
    assert err["rotation_err_deg"] < 4.0
    c = reg.camera
    assert c.focal_px[0] > 0 and np.isclose(np.linalg.det(c.R), 1.0)
    assert all(ok for _, _, ok in reg.checks.values())


def test_minutiae_only_variant_and_calibrated_variant(finger, frontal):
    ph, _ = frontal
    cal = register_photo(ph.rgb, finger["ref"], params=RegistrationParams(model="pnp", focal_px=float(ph.K[0, 0])),
                         bridge=False)
    assert cal.registered, cal.reason
    assert cal.camera.focal_px[0] == pytest.approx(ph.K[0, 0])
    assert truth_errors(cal, ph, finger["surface"])["reproj_ridges"] < 0.5
    plain = register_photo(ph.rgb, finger["ref"], params=RegistrationParams(dense_rounds=0), bridge=False)
    assert plain.camera is not None and "ridge_agreement" not in plain.checks


def test_bridged_image_is_a_500_ppi_print_on_the_3d_finger(finger, frontal):
    ph, reg = frontal
    b = reg.bridged
    assert b is not None
    img = b.image
    assert img.ppi == 500.0 and img.shape == finger["ref"].mask.shape
    assert img.foreground.sum() > 20000
    assert np.all(np.isfinite(img.position_map[img.foreground]))
    # its ridges are the 3D finger's: the bridged print (dark ridges) anticorrelates with the
    # 3D image (bright ridges) over the visible area
    ridges = finger["ref"].ridges[img.foreground]
    bridged = img.pixels[img.foreground].astype(float)
    assert np.corrcoef(ridges, bridged)[0, 1] < -0.3
    # each bridged pixel samples the photo where the true camera sees its 3D point
    pts = img.position_map[img.foreground][::50].astype(float)
    true_px, _ = __import__("core.register.camera", fromlist=["project"]).project(ph.P, pts)
    got = np.stack([b.photo_col[img.foreground][::50], b.photo_row[img.foreground][::50]], axis=1)
    assert np.median(np.linalg.norm(got - true_px, axis=1)) < 2.0


# ----------------------------------------------------------------------------- photo conditions

def test_hard_photo_conditions_keep_their_truth_consistent():
    from core.register import camera as cam
    surface, rngs = phantom_surface(SEED)
    a = simulate_photo(surface, rngs["photo-left"], name="photo-left", size=(480, 640), conditions=HARD_PHOTOS)
    surface, rngs = phantom_surface(SEED)
    b = simulate_photo(surface, rngs["photo-left"], name="photo-left", size=(480, 640), conditions=HARD_PHOTOS)
    assert a.jpeg == b.jpeg                                   # deterministic
    assert a.dist_coeffs[0] < 0                               # barrel distortion
    assert a.K[0, 0] / 640 < 1.0                              # a wide lens, close
    m = surface.minutiae_3d()
    c = cam.Camera(a.P, a.K, np.eye(3), np.zeros(3), a.dist_coeffs)
    px, _ = c.project(m.positions)
    assert np.allclose(px[a.minutiae_visible], a.minutiae_px[a.minutiae_visible])
    # the true minutiae fall on the (distorted) finger mask
    v = a.minutiae_px[a.minutiae_visible]
    assert a.mask[np.rint(v[:, 1]).astype(int), np.rint(v[:, 0]).astype(int)].mean() > 0.9
    surface, rngs = phantom_surface(SEED)
    d = simulate_photo(surface, rngs["photo-left"], name="photo-left", size=(480, 640))
    assert d.conditions is None and not np.any(d.dist_coeffs)
    assert len(a.jpeg) < len(d.jpeg)                          # JPEG quality 60


# ----------------------------------------------------------------------------------- commands

def test_register_photo_command(tmp_path, finger, other_photo):
    from core.io.pointcloud_io import write_ply
    cloud = tmp_path / "finger.ply"
    write_ply(cloud, finger["cloud"])
    photo = tmp_path / "photo.jpg"
    photo.write_bytes(finger["photos"][0].jpeg)
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "station.cli", "register-photo", str(cloud), str(photo),
                          "--out", str(out), "--json"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["registered"] is True
    cam_json = json.loads((out / "camera.json").read_text())
    assert np.asarray(cam_json["camera"]["P"]).shape == (3, 4)
    for name in ("preprocessed.png", "registered.jpg", "pairs.jpg", "bridged.png", "bridged.npz"):
        assert (out / name).stat().st_size > 0
    assert set(summary["timings_s"]) >= {"preprocess", "extract", "match", "camera", "total"}
    # another finger's photo: not registered, says why; --strict makes it exit 3
    photo2 = tmp_path / "other.jpg"
    photo2.write_bytes(other_photo.jpeg)
    run = subprocess.run([sys.executable, "-m", "station.cli", "register-photo", str(cloud), str(photo2),
                          "--out", str(tmp_path / "out2"), "--strict"], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 3
    assert "not registered:" in run.stdout


def test_stage_stores_one_result_per_photo(tmp_path, finger, other_photo):
    """compute's pure part on two photos (one of another finger), stored through db.importer into
    a real SQLite database: one result per photo linked to it, artifacts for the registered one."""
    from sqlalchemy import select

    from db.engine import connect
    from db.importer import import_session, start_run
    from db.models import Artifact, CaptureRecord, Result
    from station.stages import contactless_registration as stage
    from tests.db_helpers import make_session

    result = stage.register_photos(finger["cloud"], {"photo-frontal": ("cap-1", finger["photos"][0].rgb),
                                                     "photo-left": ("cap-2", other_photo.rgb)},
                                   cloud_name="scan-left")
    assert [p.registered for p in result.photos] == [True, False]
    database = connect(f"sqlite:///{tmp_path / 'db.sqlite3'}", tmp_path / "data")
    try:
        import_session(database, make_session(tmp_path / "session", seed=5))
        with database.read_session() as s:
            rows = s.execute(select(CaptureRecord.id, CaptureRecord.finger_id, CaptureRecord.session_id,
                                    CaptureRecord.step).where(CaptureRecord.step.in_(("photo-frontal", "photo-left")))
                             .order_by(CaptureRecord.step)).all()
        ids = {step: cid for cid, _, _, step in rows}
        finger_id, session_id = rows[0][1], rows[0][2]
        run = start_run(database, stage.NAME, "test", finger_id=finger_id)
        ctx = SimpleNamespace(database=database, finger_id=finger_id, stage=stage.NAME, session_id=session_id,
                              run_id=run, capture_id=lambda cid: {"cap-1": ids["photo-frontal"],
                                                                  "cap-2": ids["photo-left"]}[cid])
        stage.store(ctx, result)
        with database.read_session() as s:
            res = {r.capture_id: r for r in s.scalars(select(Result).where(Result.stage == stage.NAME))}
            arts = s.scalars(select(Artifact).where(Artifact.pipeline_run_id == run)).all()
            good, bad = res[ids["photo-frontal"]], res[ids["photo-left"]]
            assert good.reason is None and good.inliers >= 12 and good.method == "constrained"
            assert good.reprojection_error_periods < 0.5
            assert np.asarray(good.figures["camera"]["P"]).shape == (3, 4)
            assert bad.reason.startswith("not registered: ")
            names = {(a.name, a.subtype, a.source_capture_id) for a in arts}
            assert ("bridged-photo-frontal", stage.BRIDGED_SUBTYPE, ids["photo-frontal"]) in names
            assert not any(a.source_capture_id == ids["photo-left"] for a in arts if a.kind == "image"
                           and a.subtype == stage.BRIDGED_SUBTYPE)
    finally:
        database.close()


def test_wide_lens_photo_is_registered_with_its_distortion(finger):
    """A camera that is not a pinhole (WIDE_LENS_PHOTOS: wide lens, barrel distortion): the
    radial model finds the barrel (k1 < 0) and reprojects the true minutiae within half a period."""
    from core.phantom.photo import WIDE_LENS_PHOTOS
    surface, rngs = phantom_surface(SEED)
    ph = simulate_photo(surface, rngs["photo-frontal"], name="photo-frontal", size=(480, 640),
                        conditions=WIDE_LENS_PHOTOS)
    assert ph.dist_coeffs[0] < 0 and ph.K[0, 0] / 640 < 1.0
    reg = register_photo(ph.rgb, finger["ref"], params=RegistrationParams(model="constrained-radial"),
                         bridge=False)
    assert reg.registered, reg.reason
    assert reg.camera.dist[0] < 0
    assert truth_errors(reg, ph, surface)["reproj_ridges"] < 0.5


def test_stage_takes_the_fused_cloud_when_fusion_fused(finger, monkeypatch):
    """The fusion stage's result carries its cloud as PLY bytes (FusionStageResult.cloud); a
    finger that was not fused, or no fusion result, gives the left scan."""
    import core.io.image_io
    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud
    from station.stages import contactless_registration as stage
    from station.stages.fusion import FusionStageResult

    cloud = finger["cloud"]
    scan = PointCloud(np.asarray(cloud.points)[:100])
    used = []
    monkeypatch.setattr(core.io.image_io, "read_image_array", lambda path: (np.zeros((4, 4), np.uint8), None))
    monkeypatch.setattr(stage, "register_photos",
                        lambda c, photos, *, cloud_name, **kw: used.append((c, cloud_name, kw["fallback"])))
    inputs = SimpleNamespace(photos={"photo-frontal": SimpleNamespace(id="cap-1")}, scans={"scan-left": "s"},
                             check=lambda ref: ref, load_scan=lambda step: scan)
    fused = FusionStageResult(True, None, ply_bytes(cloud), "minutiae", 20, 0.01, 0.02)
    stage.compute(inputs, {"fusion": fused}, None)
    got, name, fallback = used.pop()
    assert name == "fusion" and np.allclose(got.points, cloud.points, atol=1e-4)
    assert fallback() is scan                                  # a photo it does not register
    not_fused = FusionStageResult(False, "not fused: ...", None, "none", 0, None, None)
    for upstream in ({"fusion": not_fused}, {}):
        stage.compute(inputs, upstream, None)
        got, name, fallback = used.pop()
        assert got is scan and name == "scan-left" and fallback is None


def test_stage_falls_back_to_the_left_scan_when_the_fused_cloud_does_not_register(finger):
    """A photo the first cloud does not register (here a mirrored finger: the same ridges in
    the wrong geometry) is tried on the fallback cloud, and the result says which cloud it used."""
    from core.pointcloud import PointCloud
    from station.stages import contactless_registration as stage
    cloud = finger["cloud"]
    mirrored = PointCloud(np.asarray(cloud.points) * np.array([-1.0, 1.0, 1.0]))
    photos = {"photo-frontal": ("cap-1", finger["photos"][0].rgb)}
    alone = stage.register_photos(mirrored, photos, cloud_name="fusion")
    assert not alone.photos[0].registered
    result = stage.register_photos(mirrored, photos, cloud_name="fusion", fallback=lambda: cloud,
                                   fallback_name="scan-left")
    p = result.photos[0]
    assert p.registered and p.cloud == "scan-left" and p.bridged is not None
