"""Contact registration end to end on small phantoms: genuine frames registered with the true
pose, impostors, tiny and blank impressions declined with a reason; the command, the stage."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from core.errors import InputError
from core.finger import FingerKind
from core.image import FingerImage, ImageModality
from core.register.contact import register_contact
from core.register.scaled_ortho import rotation_error_deg
from db_helpers import data_dir, database, db_url, make_session  # noqa: F401
from station.evaluation.contact import build_case

ARGS = SimpleNamespace(spacing=0.06, realistic=False, frames=10, contact_model="arclength",
                       cloud="truth-fused")


@pytest.fixture(scope="module")
def cases():
    """Two phantoms (index seed 1, middle seed 2): scans at 0.06 mm, 10-frame rolls."""
    return [build_case(1, FingerKind.INDEX, ARGS), build_case(2, FingerKind.MIDDLE, ARGS)]


def _frame(case, i) -> FingerImage:
    return FingerImage(case.sequence.frames[int(i)], ppi=500, modality=ImageModality.CONTACT)


@pytest.fixture(scope="module")
def genuine(cases):
    case = cases[0]
    i = int(case.frames[1])             # a frame rolled about 30 degrees to one side
    return case, i, register_contact(case.gallery, _frame(case, i))


def test_genuine_frame_is_registered_at_its_true_pose(genuine):
    case, i, reg = genuine
    assert reg.registered and reg.reason is None
    assert rotation_error_deg(reg.pose.rotation, case.sequence.poses[i].rotation) < 3.0
    assert reg.inliers >= 20 and reg.residual_px < 6.0
    # the pose-aware image matches better than the generic one
    assert reg.score_pose_aware > reg.score_generic
    assert reg.deformation_pose_aware.mean_mm < reg.deformation_generic.mean_mm
    # the result is in the impression's frame, its pixels know their 3D points
    assert reg.image.shape == case.sequence.frames[i].shape
    assert np.isfinite(reg.image.position_map[reg.image.mask]).all()
    assert set(reg.stage_seconds) >= {"general_unwrapping", "feature_extraction", "pose_estimation",
                                      "rigid_transformation", "pose_aware_unwrapping",
                                      "alignment_cropping"}


def test_pixel_to_3d_map_of_the_result_lands_on_the_true_skin(genuine):
    """Pose-aware pixels and the simulator's pixel-to-surface map agree on the 3D point."""
    from core.phantom.simulate import phantom_surface

    case, i, reg = genuine
    surface, _ = phantom_surface(case.seed, case.kind)
    uw = case.sequence.uw_maps[i]
    both = reg.image.mask & np.all(np.isfinite(uw), axis=2)
    rows, cols = np.nonzero(both)
    pick = np.random.default_rng(0).choice(len(rows), 400, replace=False)
    truth = surface.point_at(uw[rows[pick], cols[pick], 0], uw[rows[pick], cols[pick], 1])
    got = reg.image.position_map[rows[pick], cols[pick]]
    assert np.median(np.linalg.norm(got - truth, axis=1)) < 0.3      # mm (elastic distortion ~0.1)


def test_impression_of_another_finger_is_not_registered(cases):
    other = cases[1]
    for i in other.frames[[2, 5]]:
        reg = register_contact(cases[0].gallery, _frame(other, i))
        assert not reg.registered
        assert reg.reason.startswith("not registered: ")
        assert reg.image is None and np.isnan(reg.score_pose_aware)


def test_impostor_aligned_by_chance_is_declined_by_the_number_of_false_alarms(cases):
    """With the pose step and the inlier floor relaxed, impostor impressions reach the final
    alignment; the a-contrario test declines every one that does, saying so."""
    from core.register.contact import ContactParams

    loose = ContactParams(min_pose_inliers=3, min_inliers=0)
    other, reached = cases[1], 0
    for i in other.frames:
        reg = register_contact(cases[0].gallery, _frame(other, i), params=loose)
        assert not reg.registered
        if reg.chance is not None:
            reached += 1
            assert reg.chance.log10_nfa > loose.max_log10_nfa
            assert "could come by chance" in reg.reason
    assert reached >= 1


def test_genuine_registration_is_far_from_chance(genuine):
    _, _, reg = genuine
    assert reg.chance is not None and reg.chance.log10_nfa < -5.0
    assert reg.chance.inliers == reg.inliers


def test_impression_extracted_from_its_textured_part_keeps_the_whole_frames_minutiae(cases):
    from core.minutiae import get_extractor
    from core.register.contact import extract_impression

    ex = get_extractor("fpstation", keep_maps=True)
    img = _frame(cases[0], cases[0].frames[3])
    whole, part = ex.extract(img), extract_impression(ex, img)
    a = np.array([[m.x, m.y] for m in whole.minutiae])
    b = np.array([[m.x, m.y] for m in part.minutiae])
    near = np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1) < 1.5
    assert near.mean() >= 0.9 and abs(len(a) - len(b)) <= 0.1 * len(a)
    assert part.mask.shape == img.shape and (part.mask ^ whole.mask).sum() < 0.02 * whole.mask.sum()
    blank = FingerImage(np.full((200, 200), 215, np.uint8), ppi=500, modality=ImageModality.CONTACT)
    assert extract_impression(ex, blank).minutiae == []


def test_impression_too_small_is_not_registered(cases):
    case = cases[0]
    frame = case.sequence.frames[int(case.frames[4])]
    rows, cols = np.nonzero(case.sequence.masks[int(case.frames[4])])
    r, c = int(rows.mean()), int(cols.mean())
    tiny = frame[r - 30:r + 30, c - 30:c + 30].copy()
    reg = register_contact(case.gallery, FingerImage(tiny, ppi=500, modality=ImageModality.CONTACT))
    assert not reg.registered
    assert "too small to match" in reg.reason and "minutiae" in reg.reason


def test_blank_impression_is_not_registered(cases):
    blank = np.full((640, 640), 215, np.uint8)
    reg = register_contact(cases[0].gallery, FingerImage(blank, ppi=500, modality=ImageModality.CONTACT))
    assert not reg.registered
    assert "0 minutiae" in reg.reason and "blank" in reg.reason and "too small" not in reg.reason


def test_register_contact_wants_a_finger_image(cases):
    with pytest.raises(InputError):
        register_contact(cases[0].gallery, np.zeros((10, 10), np.uint8))


def test_command_writes_the_pose_aware_image_pose_and_scores(cases, tmp_path):
    from core.io.image_io import read_image, write_image
    from core.io.pointcloud_io import write_ply
    from core.pointcloud import PointCloud
    from station.cli import main

    case = cases[0]
    cloud = tmp_path / "finger.ply"
    write_ply(cloud, PointCloud(case.gallery.cloud.points, normals=case.gallery.depth.normals))
    i = int(case.frames[2])
    write_image(tmp_path / "frame.png", case.sequence.frames[i], ppi=500)
    out = tmp_path / "out"
    assert main(["register-contact", str(cloud), str(tmp_path / "frame.png"), "--out", str(out)]) == 0
    res = json.loads((out / "registration.json").read_text())
    assert res["registered"] and res["score_pose_aware"] > res["score_generic"]
    assert abs(res["pose"]["roll_deg"] - case.sequence.roll_deg[i]) < 4.0
    img = read_image(out / "pose-aware.png")
    assert img.ppi == 500 and img.shape == (640, 640)
    assert (out / "deformation.png").stat().st_size > 1000
    assert set(res["stage_seconds"]) >= {"pose_estimation", "pose_aware_unwrapping"}


def test_command_reports_a_missing_file(tmp_path, capsys):
    from station.cli import main

    assert main(["register-contact", str(tmp_path / "no.ply"), str(tmp_path / "no.png"),
                 "--out", str(tmp_path / "o")]) == 1
    assert "no such file" in capsys.readouterr().err


class _Inputs:
    """The runner's FingerInputs as far as the stage uses it."""

    def __init__(self, case, frames):
        self.case, self.idx = case, list(frames)
        self.scans = {"scan-left": SimpleNamespace(id="scan-left-1")}
        self.frames = [SimpleNamespace(id=f"frame-{i:03d}", frame_index=i) for i in self.idx]

    def load_scan(self, step):
        from core.pointcloud import PointCloud

        g = self.case.gallery
        return PointCloud(g.cloud.points, normals=g.depth.normals)

    def load_frames(self):
        return [_frame(self.case, i) for i in self.idx]


def test_stage_computes_and_stores_one_result_per_frame(cases, database, tmp_path):
    from sqlalchemy import select

    from db.importer import import_session
    from db.models import Artifact, CaptureRecord, Finger, Result
    from station.stages import contact_registration as stage

    case = cases[0]
    inputs = _Inputs(case, case.frames[[1, 6]])
    result = stage.compute(inputs, {}, lambda fraction, message: None)
    assert result.gallery == "scan-left"
    assert [f.capture_id for f in result.frames] == ["frame-%03d" % i for i in inputs.idx]
    assert all(f.registered and f.png and f.pose for f in result.frames)

    import_session(database, make_session(tmp_path / "session", seed=3))
    with database.read_session() as s:
        finger = s.scalar(select(Finger).order_by(Finger.id))
        frames = s.scalars(select(CaptureRecord).where(CaptureRecord.finger_id == finger.id,
                                                       CaptureRecord.sample_index.is_not(None))
                           .order_by(CaptureRecord.sample_index)).all()
        finger_id, session_id = finger.id, frames[0].session_id
        ids = {f"frame-{i:03d}": frames[k].id for k, i in enumerate(inputs.idx)}
    ctx = SimpleNamespace(database=database, finger_id=finger_id, stage=stage.NAME,
                          session_id=session_id, run_id=None, capture_id=ids.__getitem__)
    stage.store(ctx, result)
    with database.read_session() as s:
        rows = s.scalars(select(Result).where(Result.stage == stage.NAME)).all()
        arts = s.scalars(select(Artifact).where(Artifact.subtype == stage.POSE_AWARE_SUBTYPE)).all()
        assert sorted(r.capture_id for r in rows) == sorted(ids.values())
        for r in rows:
            assert r.inliers >= 10 and r.reason is None and r.score_pose_aware > r.score_generic
            assert r.roll_deg is not None and "pose" in r.figures
        assert sorted(a.source_capture_id for a in arts) == sorted(ids.values())


def test_stage_declines_without_a_roll(cases):
    from core.errors import FpstationError
    from station.stages import contact_registration as stage

    inputs = _Inputs(cases[0], [])
    with pytest.raises(FpstationError, match="not registered: the contact roll was skipped"):
        stage.compute(inputs, {}, lambda fraction, message: None)


def test_evaluation_reports_the_issue_figures(cases, monkeypatch):
    from dataclasses import replace

    from station.evaluation import contact as ev

    # the module's phantoms, three frames each (the stage simulates them the same way)
    few = {c.seed: replace(c, frames=c.frames[[0, 3, 7]]) for c in cases}
    monkeypatch.setattr(ev, "build_case", lambda seed, kind, args: few[seed])
    args = SimpleNamespace(seed=1, n=2, kind=None, cloud="truth-fused", realistic=False,
                           contact_model="arclength", frames=10, spacing=0.06, pose_gallery=3,
                           save_images=None)
    fig = ev.run(args, lambda message: None)
    for key in ("pairs", "improved_fraction", "score_gain_median", "eer_generic", "eer_pose_aware",
                "eer_pose_gallery", "pose_err_deg_median", "deformation_mm_generic_median",
                "deformation_mm_pose_aware_median", "failures", "failure_reasons",
                "stage_seconds", "seconds_total_median", "impostor_queries",
                "impostor_registered"):
        assert key in fig, key
    assert fig["pairs"] == 6 and fig["impostor_queries"] == 6
    assert fig["impostor_registered"] == 0
    assert fig["improved_fraction"] >= 0.75 and fig["pose_err_deg_median"] < 3.0
    assert fig["failures"] == len(fig["failure_reasons"])
    assert json.dumps(fig)                      # JSON-ready


def test_impostor_fingers_are_the_others_or_the_next_k_cyclically():
    from station.evaluation.contact import impostor_fingers

    assert impostor_fingers(2, 5, None) == [0, 1, 3, 4]
    assert impostor_fingers(2, 5, 9) == [0, 1, 3, 4]
    assert impostor_fingers(3, 5, 3) == [4, 0, 1]
    # every finger is offered to as an impostor equally often, never to itself
    offered = [cj for ci in range(7) for cj in impostor_fingers(ci, 7, 3)]
    assert all(cj != ci for ci in range(7) for cj in impostor_fingers(ci, 7, 3))
    assert sorted(set(offered.count(c) for c in range(7))) == [3]


def test_stage_gallery_is_the_fused_cloud_when_fusion_fused():
    """The fusion stage's result gives the gallery when it fused (its PLY read once), else the
    left scan."""
    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud
    from station.stages import contact_registration as stage
    from station.stages.fusion import FusionStageResult

    rng = np.random.default_rng(0)
    fused_pts, scan_pts = rng.normal(size=(50, 3)), rng.normal(size=(40, 3))
    inputs = SimpleNamespace(scans={"scan-left": SimpleNamespace(id="s")},
                             load_scan=lambda step: PointCloud(scan_pts))
    fused = FusionStageResult(True, None, ply_bytes(PointCloud(fused_pts)), "minutiae", 20, 0.01, 0.02)
    cloud, name = stage._gallery_cloud(inputs, {"fusion": fused})
    assert name == "fused" and np.allclose(cloud.points, fused_pts, atol=1e-4)
    not_fused = FusionStageResult(False, "not fused: ...", None, "none", 0, None, None)
    cloud, name = stage._gallery_cloud(inputs, {"fusion": not_fused})
    assert name == "scan-left" and len(cloud.points) == 40
    assert stage._gallery_cloud(inputs, {})[1] == "scan-left"


def test_evaluation_fused_gallery_is_the_fusion_or_the_left_scan(monkeypatch):
    """--cloud fused: the fusion's cloud (in the left scan's frame, so the left scan's pose maps
    the finger frame to it), or the left scan where the scans were not fused."""
    import core.fusion
    from core.pointcloud import PointCloud
    from core.pose import Pose
    from station.evaluation import contact as ev

    g = np.mgrid[-5:5:0.1, -8:8:0.1].reshape(2, -1).T
    pts = np.c_[g, -0.05 * (g ** 2).sum(axis=1)]
    left = SimpleNamespace(cloud=PointCloud(pts), pose=Pose(translation=np.array([1.0, 2.0, 3.0])))
    right = SimpleNamespace(cloud=PointCloud(pts + 1.0), pose=Pose())
    fused = PointCloud(np.r_[pts, pts[:10] + 0.01])
    monkeypatch.setattr(core.fusion, "fuse", lambda a, b: SimpleNamespace(fused=fused))
    cloud, depth, to_cloud, _ = ev.gallery_cloud([left, right], "fused")
    assert cloud is fused and len(depth.depth) == len(fused.points) and to_cloud is left.pose
    monkeypatch.setattr(core.fusion, "fuse", lambda a, b: SimpleNamespace(fused=None, reason="not fused"))
    cloud, depth, to_cloud, _ = ev.gallery_cloud([left, right], "fused")
    assert cloud is left.cloud and to_cloud is left.pose
