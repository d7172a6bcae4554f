"""Pose normalisation against phantom truth, ``fpstation eval pose``, ``fpstation pose`` and the stage's storage."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from core.pose import Pose
from core.posenorm import normalise_pose
from station.evaluation import pose as evaluation
from station.cli import main
from tests.db_helpers import data_dir, database, db_url  # noqa: F401

SPACING = 0.2       # coarse scans: the shape, not the ridges, is what this stage sees


@pytest.fixture(scope="module")
def index_clouds():
    return evaluation.phantom_clouds(7, "index", spacing_mm=SPACING)


@pytest.fixture(scope="module")
def fused(index_clouds):
    return np.vstack(list(index_clouds.values()))


def _errors(cloud_finger, seed=0):
    rng = np.random.default_rng(seed)
    return evaluation.measure_cloud("t", "index", cloud_finger, rng)


def test_truth_fused_phantom(fused):
    fig = _errors(fused)
    assert max(fig.truth_err) < 0.5 and fig.axis_err < 0.3, fig
    assert max(fig.protocol_err) < 0.05                 # normalise -> rotate -> normalise


def test_single_scan_phantom(index_clouds):
    for k, name in enumerate(("scan-left", "scan-right")):
        fig = _errors(index_clouds[name], seed=k)
        assert max(fig.truth_err) < 2.0, (name, fig)


def test_realistic_phantom_truth_fused():
    clouds = evaluation.phantom_clouds(9, "thumb", shape_model="realistic", spacing_mm=SPACING)
    fig = _errors(np.vstack(list(clouds.values())))
    assert fig.truth_err[0] < 3.0 and max(fig.truth_err[1:]) < 1.5 and fig.axis_err < 1.5, fig


def test_near_circular_phantom_has_a_lower_roll_confidence(fused):
    clouds = evaluation.phantom_clouds(7, "index", near_circular=True, spacing_mm=SPACING)
    round_ = normalise_pose(np.vstack(list(clouds.values())))
    normal = normalise_pose(fused)
    assert round_.anisotropy < 0.03 < normal.anisotropy
    assert round_.roll_confidence < 0.5 * normal.roll_confidence


def test_angle_errors_are_per_angle_of_the_residual():
    truth = Pose.from_euler_deg(10, -20, 30)
    est = truth @ Pose.from_euler_deg(1.5, 0, 0)              # turned about its own axis
    roll, pitch, yaw = evaluation.angle_errors(truth.rotation, est.rotation)
    assert roll == pytest.approx(1.5) and pitch == pytest.approx(0, abs=1e-9) and yaw == pytest.approx(0, abs=1e-9)
    assert evaluation.axis_error(truth.rotation, est.rotation) == pytest.approx(0, abs=1e-6)
    tilted = truth @ Pose.from_euler_deg(0, 2.0, 0)
    assert evaluation.axis_error(truth.rotation, tilted.rotation) == pytest.approx(2.0)


def _args(**kw):
    base = dict(seed=7, n=2, kind=None, input="truth-fused", shape="ellipse", near_circular=False, roll_from="auto",
                spacing=0.25, method="ams", max_rotation=30.0, figures=None, json=True)
    base.update(kw)
    return argparse.Namespace(**base)


def test_eval_pose_figures(tmp_path):
    out = evaluation.run(_args(figures=str(tmp_path)), lambda msg: None)
    keys = {"fingers", "roll_err_deg_median", "pitch_err_deg_median", "yaw_err_deg_median",
            "roll_err_deg_p95", "pitch_err_deg_p95", "yaw_err_deg_p95", "axis_err_deg_median",
            "roll_confidence_median", "seconds_median", "by_kind"}
    assert keys <= set(out) and out["fingers"] == 2 and not out["failures"]
    assert set(out["by_kind"]) == {"index", "little"}
    assert keys - {"by_kind"} <= set(out["by_kind"]["little"])
    assert out["roll_err_deg_median"] < 1.0 and out["seconds_median"] > 0
    assert (tmp_path / "pose-errors-truth-fused-ellipse.png").stat().st_size > 1000
    json.dumps(out)


def test_eval_pose_fused_says_when_fusion_is_not_available(monkeypatch):
    monkeypatch.setattr(evaluation, "fusion_function", lambda: None)
    out = evaluation.run(_args(input="fused"), lambda msg: None)
    assert out["available"] is False and "not available" in out["reason"]


def test_eval_pose_fused_measures_the_fusion_cloud_in_the_left_scan_frame(monkeypatch):
    """The fused cloud comes in the left scan's frame; the evaluation must put it back into the
    finger frame by the left scan's true pose (a stand-in fusion: both scans by their true poses
    into the left frame, and one that declines)."""
    from types import SimpleNamespace

    from core.pointcloud import PointCloud

    calls = []

    def fake_fuse(left, right):
        calls.append(1)
        if len(calls) == 2:
            return SimpleNamespace(fused=None, reason="not fused: too few inliers")
        scans = evaluation.phantom_scans(7 + len(calls) - 1, "index", spacing_mm=0.25)
        lp, rp = scans["scan-left"].pose, scans["scan-right"].pose
        assert np.allclose(left.points, scans["scan-left"].cloud.points)    # scanner frames
        pts = np.vstack([left.points, lp.apply(rp.inverse().apply(right.points))])
        return SimpleNamespace(fused=PointCloud(pts), reason=None)

    monkeypatch.setattr(evaluation, "fusion_function", lambda: fake_fuse)
    out = evaluation.run(_args(input="fused", kind="index"), lambda msg: None)
    assert out["fingers"] == 1 and out["failures"] == ["8:index:fused: not fused: too few inliers"]
    assert out["roll_err_deg_median"] < 1.0 and out["axis_err_deg_median"] < 0.5


# ------------------------------------------------------------------------- fpstation pose

@pytest.fixture(scope="module")
def ply(tmp_path_factory, fused):
    from core.io.pointcloud_io import write_ply
    from core.pointcloud import PointCloud

    path = tmp_path_factory.mktemp("pose") / "fused.ply"
    write_ply(path, PointCloud(Pose.from_euler_deg(20, -10, 15, translation=(3, 4, -90)).apply(fused)))
    return path


def test_pose_command_writes_the_normalised_cloud_and_report(ply, tmp_path, capsys):
    from core.io.pointcloud_io import read_point_cloud

    out, report = tmp_path / "norm.ply", tmp_path / "report"
    assert main(["pose", str(ply), "--out", str(out), "--report", str(report), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["pose"]["roll_deg"] == pytest.approx(20, abs=0.5)
    assert {"roll_confidence", "pitch_confidence", "yaw_confidence"} <= set(summary)
    norm = read_point_cloud(out).points
    assert norm[:, 1].max() == pytest.approx(0.0, abs=0.3)        # the tip at the origin, along +y
    assert np.ptp(norm[:, 1]) > 3 * max(np.ptp(norm[:, 0]), np.ptp(norm[:, 2])) / 2
    for name in ("ellipses.png", "axis.png", "pose.json"):
        assert (report / name).stat().st_size > 500
    assert main(["pose", str(ply), "--out", str(out)]) == 1             # no silent overwrite
    assert "--force" in capsys.readouterr().err
    assert main(["pose", str(ply), "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert main(["pose", str(ply)]) == 0
    text = capsys.readouterr().out
    assert "finger pose roll " in text and "roll from the breadth" in text
    assert float(text.split("finger pose roll ")[1].split(",")[0]) == pytest.approx(20, abs=0.5)


def test_pose_command_errors(ply, tmp_path, capsys):
    assert main(["pose", str(ply), "--out", str(tmp_path / "x.png")]) == 1
    assert "use a .ply name" in capsys.readouterr().err
    from core.io.pointcloud_io import write_ply
    from core.pointcloud import PointCloud

    rng = np.random.default_rng(0)
    v = rng.normal(size=(20000, 3))
    sphere = tmp_path / "sphere.ply"
    write_ply(sphere, PointCloud(9 * v / np.linalg.norm(v, axis=1, keepdims=True)))
    assert main(["pose", str(sphere)]) == 1
    err = capsys.readouterr().err
    assert "fpstation pose: error: " in err and "not elongated" in err and "sphere.ply" in err


# ---------------------------------------------------------------------------- the stage

def test_stage_stores_angles_confidences_and_the_cloud(database, fused, tmp_path):
    from sqlalchemy import select

    from core.io.pointcloud_io import parse_point_cloud
    from db.importer import import_session
    from db.models import Artifact, Finger, Result
    from station.stages import pose as stage
    from tests.db_helpers import make_session

    import_session(database, make_session(tmp_path / "s1", photos=False))
    with database.read_session() as s:
        finger_id = s.scalar(select(Finger.id))
    truth = Pose.from_euler_deg(-12, 8, 25, translation=(1, 2, -100))
    result = stage.compute_pose(truth.apply(fused))
    ids = stage.store_pose(database, finger_id, result)
    with database.read_session() as s:
        row = s.get(Result, ids["result_id"])
        art = s.get(Artifact, ids["artifact_id"])
        blob = art.blob_sha256
        assert row.stage == "pose" and art.kind == "cloud" and art.subtype == stage.NORMALISED_SUBTYPE
        assert (row.roll_deg, row.pitch_deg, row.yaw_deg) == pytest.approx((-12, 8, 25), abs=0.5)
        assert 0 < row.roll_confidence <= 1 and 0 < row.pitch_confidence <= 1 and 0 < row.yaw_confidence <= 1
        assert row.pose_confidence == pytest.approx(min(row.roll_confidence, row.pitch_confidence,
                                                        row.yaw_confidence))
        assert row.inliers >= 6 and row.method == "ellipse-ams/breadth"
        assert row.figures["cloud_artifact_id"] == art.id
    stored = parse_point_cloud(database.blobs.read_bytes(blob), "ply").points
    assert np.allclose(stored, result.normalised_cloud.points, atol=1e-4)     # float32 PLY
    declined = stage.store_declined(database, finger_id, ValueError("the cloud is not elongated"))
    with database.read_session() as s:
        assert s.get(Result, declined).reason == "not normalised: the cloud is not elongated"
