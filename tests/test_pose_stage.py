"""The pose stage in the pipeline runner: the fixture finger's pose stored against the phantom's
true scan pose, the fused cloud used when the fusion stage gave one, declines with the reason."""
from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from sqlalchemy import select

from core.io.pointcloud_io import ply_bytes, read_point_cloud
from core.pointcloud import PointCloud
from core.pose import Pose
from db.engine import connect
from db.models import Artifact, CaptureRecord, PipelineRun, Result
from station.pipeline import FingerInputs, PipelineRunner, StageDeclined, StageState
from station.stages import pose as stage
from station.stages.fusion import FusionStageResult

from test_drivers_contract import FIXTURE

FINGER = FIXTURE / "fingers" / "02-right-index"


def _true_pose(step: str) -> Pose:
    """finger -> scanner pose of a fixture scan, from the phantom's truth (not from this code)."""
    truth = json.loads((FIXTURE / "truth" / "truth.json").read_text())
    d = next(s for s in truth["scans"] if s["step"] == step)["pose_finger_to_scanner"]
    return Pose(np.array(d["rotation"]), np.array(d["translation_mm"]))


def _residual_deg(true: Pose, rotation: np.ndarray) -> np.ndarray:
    return np.abs(Pose(true.rotation.T @ rotation).euler_deg)


def _inputs(scans=("scan-left", "scan-right")) -> FingerInputs:
    from core.capture import sha256_file
    from station.pipeline import CaptureRef
    refs = {s: CaptureRef(f"02-{s}-1", s, str(FINGER / f"{s}.ply"), sha256_file(FINGER / f"{s}.ply"))
            for s in scans}
    return FingerInputs(str(FIXTURE), "phantom-7-index", 2, refs, {}, (), {})


def _progress(fraction, message=""):
    assert 0.0 <= fraction <= 1.0


def test_runner_stores_the_pose_of_a_single_scan_without_fusion(tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(FIXTURE, folder)
    db = connect(f"sqlite:///{tmp_path / 'db.sqlite3'}", data_dir=tmp_path / "data")
    try:
        with PipelineRunner(db, workers=1, stages=(("pose", "normalise the pose", 13),)) as runner:
            job = runner.submit(folder, 2)
            assert runner.wait(job, 300)
            assert runner.job_state(job).state("pose") == StageState.DONE
        with db.read_session() as s:
            row = s.scalar(select(Result).where(Result.stage == "pose"))
            run = s.get(PipelineRun, row.pipeline_run_id)
            capture = s.get(CaptureRecord, row.capture_id)
            art = s.get(Artifact, row.figures["cloud_artifact_id"])
            assert run.status == "ok" and run.parameters["method"] == "ams"
            assert capture.step == "scan-left" and row.figures["source"] == "scan-left"
            assert art.kind == "cloud" and art.subtype == "pose-normalised"
            assert art.source_capture_id == capture.id
            angles = (row.roll_deg, row.pitch_deg, row.yaw_deg)
            blob = art.blob_sha256
            pose = Pose(np.array(row.figures["pose"]["rotation"]))
            # stored as every stage stores figures: rounded, so a resumed run stores the same
            from station.stored_figures import reproducible
            assert row.figures == reproducible(row.figures)
            assert angles == tuple(reproducible(list(angles)))
        true = _true_pose("scan-left")
        assert angles == pytest.approx(true.euler_deg, abs=0.5)
        assert _residual_deg(true, pose.rotation).max() < 0.5
        # the stored cloud is the scan in the finger frame: the truth maps it back the same way
        scan = read_point_cloud(FINGER / "scan-left.ply").points
        from core.io.pointcloud_io import parse_point_cloud
        stored = parse_point_cloud(db.blobs.read_bytes(blob), "ply").points
        finger = true.inverse().apply(scan)
        offset = np.median(stored - finger, axis=0)    # origins differ (apex vs phantom origin)
        assert np.percentile(np.linalg.norm(stored - finger - offset, axis=1), 95) < 0.2
    finally:
        db.close()


def _fused_in_left_frame() -> bytes:
    """Both fixture scans in the left scan's frame by their true poses: what a fusion gives."""
    left, right = _true_pose("scan-left"), _true_pose("scan-right")
    pts = [read_point_cloud(FINGER / "scan-left.ply").points,
           left.apply(right.inverse().apply(read_point_cloud(FINGER / "scan-right.ply").points))]
    return ply_bytes(PointCloud(np.vstack(pts)))


def _fusion(ply: bytes | None, capture_ids=(None, None)) -> FusionStageResult:
    """The fusion stage's result for a cloud (``ply`` None: not fused)."""
    if ply is None:
        return FusionStageResult(False, "not fused: ...", None, "none", 0, None, None, {}, capture_ids)
    return FusionStageResult(True, None, ply, "minutiae", 12, 0.01, 0.02, {}, capture_ids)


def test_compute_uses_the_fused_cloud_when_fusion_gave_one():
    fusion = _fusion(_fused_in_left_frame(), ("02-scan-left-1", "02-scan-right-1"))
    result = stage.compute(_inputs(), {"fusion": fusion}, _progress)
    assert result.source == "fusion" and result.capture == "02-scan-left-1"
    assert len(result.cloud) > 60_000           # both scans, not one
    assert _residual_deg(_true_pose("scan-left"), result.normalisation.pose.rotation).max() < 0.5
    # fused: both flanks seen, so the roll comes from the breadth and is confident
    assert result.normalisation.roll_method == "breadth"
    # the fusion stage's own result offers the cloud itself (FusionStageResult.cloud)
    from core.io.pointcloud_io import parse_point_cloud
    as_cloud = SimpleNamespace(fused=True, ply=None, cloud=parse_point_cloud(fusion.ply, "ply"),
                               capture_ids=fusion.capture_ids)
    again = stage.compute(_inputs(), {"fusion": as_cloud}, _progress)
    assert again.source == "fusion" and len(again.cloud) == len(result.cloud)
    single = stage.compute(_inputs(), {}, _progress)
    assert single.source == "scan-left" and len(single.cloud) < 40_000
    assert result.normalisation.roll_confidence > single.normalisation.roll_confidence


def test_compute_falls_back_to_the_right_scan_and_declines_with_the_reason():
    right = stage.compute(_inputs(("scan-right",)), {}, _progress)
    assert right.source == "scan-right" and right.capture == "02-scan-right-1"
    assert _residual_deg(_true_pose("scan-right"), right.normalisation.pose.rotation).max() < 0.5
    with pytest.raises(StageDeclined, match="not normalised: no fused cloud and both scans"):
        stage.compute(_inputs(()), {}, _progress)
    rng = np.random.default_rng(1)
    ball = rng.normal(size=(20_000, 3))
    ball = 8.0 * ball / np.linalg.norm(ball, axis=1, keepdims=True)
    fusion = _fusion(ply_bytes(PointCloud(ball)))
    with pytest.raises(StageDeclined, match="not normalised: the cloud is not elongated"):
        stage.compute(_inputs(), {"fusion": fusion}, _progress)
    # a fusion that declined gives no upstream result; one without a cloud is ignored
    no_cloud = _fusion(None)
    assert stage.compute(_inputs(), {"fusion": no_cloud}, _progress).source == "scan-left"
