"""core.fusion on phantom side scans (0.06 mm spacing, about 100k points): accuracy against the
phantom's truth, the fallback, impostors and bad input, the command and the storage stage.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from sqlalchemy import select

from db_helpers import data_dir, database, db_url, make_session, run_cli  # noqa: F401  (fixtures)
from core.errors import PointCloudError
from core.fusion import FusionParams, fuse, transforms
from core.fusion.mosaic import SOURCE_BLENDED, SOURCE_LEFT, SOURCE_RIGHT
from core.io.pointcloud_io import read_point_cloud, write_ply
from core.phantom.scan import DEFAULT_SCAN_CONDITIONS, HARD_SCAN_CONDITIONS, ScanConditions
from core.pointcloud import PointCloud
from station.evaluation.fusion import pair_conditions, phantom_pair, rms_to_truth

SPACING_MM = 0.06


@pytest.fixture(scope="module")
def pair():
    weak, conds = pair_conditions(0, False, "mixed", None)
    surface, (left, right) = phantom_pair(1, "index", SPACING_MM, weak, conds)
    return surface, left, right


@pytest.fixture(scope="module")
def fused(pair):
    _, left, right = pair
    return fuse(left.cloud, right.cloud)


@pytest.fixture(scope="module")
def other_finger():
    """The right scan of another phantom of the same kind (an impostor)."""
    weak, conds = pair_conditions(0, False, "mixed", None)
    return phantom_pair(6, "index", SPACING_MM, weak, conds)[1][1]


def test_genuine_pair_is_fused_within_ridge_accuracy(pair, fused):
    surface, left, right = pair
    assert fused.ok and fused.reason is None
    assert fused.method == "minutiae" and fused.inliers >= 10
    assert rms_to_truth(fused.transform, left, right) < 0.03
    assert fused.fusion_error_mm < 0.05
    assert fused.checks.ridge_correlation > 0.5
    # the fused cloud is one layer on the true surface, in the left scan's frame
    pts = fused.fused.points
    loc = surface.locate(transforms.apply(left.pose.inverse(), pts[::20]))
    assert np.mean(np.abs(loc.distance_mm[loc.on_surface]) > 0.05) < 0.02


def test_fused_cloud_has_sources_normals_and_covers_more(pair, fused):
    _, left, right = pair
    cloud = fused.fused
    src = cloud.attributes["source"]
    assert set(np.unique(src)) == {SOURCE_LEFT, SOURCE_RIGHT, SOURCE_BLENDED}
    assert cloud.normals is not None and np.allclose(np.linalg.norm(cloud.normals, axis=1), 1.0)
    assert max(len(left.cloud), len(right.cloud)) < len(cloud) < len(left.cloud) + len(right.cloud)
    assert fused.mosaicked and fused.seam is not None and len(fused.seam) > 100
    assert set(fused.stage_seconds) >= {"render", "minutiae", "match", "coarse", "refine", "mosaic"}


def test_fallback_alone_registers_the_pair(pair):
    """With the minutia fit switched off (too many inliers demanded), the ridge fallback fuses."""
    _, left, right = pair
    res = fuse(left.cloud, right.cloud, FusionParams(min_coarse_inliers=10 ** 6))
    assert res.ok and res.method == "ridge"
    assert rms_to_truth(res.transform, left, right) < 0.05


def test_non_rigid_change_is_registered(pair):
    surface, left, _ = pair
    from core.phantom import simulate as sim
    from core.phantom.scan import simulate_scan

    _, rngs = sim.phantom_surface(1, "index")
    moved = simulate_scan(surface, rngs["scan-right"], name="scan-right", spacing_mm=SPACING_MM,
                          conditions=ScanConditions(deformation_mm=0.03))
    assert moved.truth.displacement_mm is not None
    assert np.isclose(np.linalg.norm(moved.truth.displacement_mm, axis=1).max(), 0.03)
    res = fuse(left.cloud, moved.cloud)
    assert res.ok
    assert rms_to_truth(res.transform, left, moved) < 0.05


def test_scans_of_two_fingers_are_not_fused(pair, other_finger):
    _, left, _ = pair
    res = fuse(left.cloud, other_finger.cloud)
    assert not res.ok and res.fused is None
    assert res.reason.startswith("not fused: ")
    assert all(not c.passed for c in res.diagnostics.attempts)
    assert all(not (c.ridge_correlation > 0.3) for c in res.diagnostics.attempts)


def test_identical_scans_are_declined(pair):
    _, left, _ = pair
    res = fuse(left.cloud, PointCloud(left.cloud.points.copy()))
    assert not res.ok and "same capture" in res.reason


def test_scan_inside_the_other_keeps_the_container(pair):
    _, left, _ = pair
    p = left.cloud.points
    c = np.median(p, axis=0)
    inner = PointCloud(p[(np.abs(p[:, 0] - c[0]) < 4) & (np.abs(p[:, 1] - c[1]) < 6)])
    res = fuse(left.cloud, inner)
    assert res.ok and not res.mosaicked and "contains" in res.note
    assert np.allclose(res.transform.matrix(), np.eye(4), atol=0.02)
    assert np.count_nonzero(res.fused.attributes["source"] == SOURCE_LEFT) == len(left.cloud)


def test_too_few_points_and_metres(pair):
    _, left, right = pair
    res = fuse(left.cloud, right.cloud.subset(np.arange(500)))
    assert not res.ok and "500 points" in res.reason
    with pytest.raises(PointCloudError, match="metres"):
        fuse(PointCloud(left.cloud.points / 1000.0), right.cloud)
    with pytest.raises(PointCloudError):
        fuse(left.cloud.points, right.cloud)


def test_hard_conditions_are_what_docs_say():
    left, right = HARD_SCAN_CONDITIONS["scan-left"], HARD_SCAN_CONDITIONS["scan-right"]
    assert left.roll_deg == right.roll_deg == (54.0, 60.0)
    assert right.noise_mm[0] >= 3 * DEFAULT_SCAN_CONDITIONS.noise_mm[1] and right.deformation_mm == 0.03
    weak, conds = pair_conditions(0, True, "mixed", None)
    assert weak and conds["scan-right"].noise_mm == DEFAULT_SCAN_CONDITIONS.noise_mm
    weak, conds = pair_conditions(1, True, "mixed", None)
    assert not weak and conds["scan-right"].noise_mm == right.noise_mm
    with pytest.raises(Exception):
        ScanConditions(roll_deg=(50.0, 95.0))


def test_fuse_command_writes_the_cloud_and_the_report(pair, other_finger, tmp_path):
    _, left, right = pair
    lp, rp, op = tmp_path / "left.ply", tmp_path / "right.ply", tmp_path / "fused.ply"
    write_ply(lp, left.cloud)
    write_ply(rp, right.cloud)
    out = run_cli("fuse", str(lp), str(rp), "--out", str(op), "--report", str(tmp_path / "rep"), "--json",
                  timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["fused"] and summary["method"] == "minutiae"
    cloud = read_point_cloud(op)
    assert len(cloud) == summary["points"] and "source" in cloud.attributes
    names = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"penalty.png", "sides.png", "unwrapped-left.png", "unwrapped-right.png", "unwrapped-fused.png",
            "discrepancy-histogram.png", "report.json"} <= names
    again = run_cli("fuse", str(lp), str(rp), "--out", str(op))
    assert again.returncode == 1 and "exists" in again.stderr and "--force" in again.stderr
    again = run_cli("fuse", str(lp), str(rp), "--out", str(tmp_path / "new.ply"), "--report", str(tmp_path / "rep"))
    assert again.returncode == 1 and "--report" in again.stderr and "--force" in again.stderr
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not a report")
    foreign = run_cli("fuse", str(lp), str(rp), "--out", str(tmp_path / "new.ply"), "--report",
                      str(tmp_path / "mine"), "--force")
    assert foreign.returncode == 1 and (tmp_path / "mine" / "notes.txt").exists()
    ip = tmp_path / "impostor.ply"
    write_ply(ip, other_finger.cloud)
    out = run_cli("fuse", str(lp), str(ip), "--out", str(tmp_path / "no.ply"), "--no-fallback",
                  "--report", str(tmp_path / "rep"), "--force", timeout=300)
    assert out.returncode == 3 and "not fused" in out.stdout
    assert not (tmp_path / "no.ply").exists()
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["fused"] is False
    assert not (tmp_path / "rep" / "unwrapped-fused.png").exists()
    bad = run_cli("fuse", str(lp), str(rp), "--out", str(tmp_path / "x.xyz"))
    assert bad.returncode == 1 and "use a .ply" in bad.stderr


def test_stage_stores_the_cloud_and_the_figures(database, tmp_path, fused):  # noqa: F811
    from db.importer import import_session
    from db.models import Artifact, Finger, Result
    from station.stages.fusion import ARTIFACT_NAME, stage_result, store_fusion

    import_session(database, make_session(tmp_path / "s", seed=3, fingers=(2,), png_size=32))
    with database.read_session() as s:
        finger_id = s.scalar(select(Finger.id))
    result = stage_result(fused)
    rid = store_fusion(database, finger_id, result)
    declined = dataclasses.replace(result, fused=False, ply=None, reason="not fused: test", method="none")
    store_fusion(database, finger_id, declined)
    with database.read_session() as s:
        row = s.get(Result, rid)
        assert row.stage == "fusion" and row.method == "minutiae" and row.inliers == fused.inliers
        assert np.isclose(row.fusion_error_mm, fused.fusion_error_mm)
        assert np.isclose(row.fusion_rms_mm, fused.residual_rms_mm)
        art = s.scalar(select(Artifact).where(Artifact.name == ARTIFACT_NAME))
        assert art.kind == "cloud" and art.subtype == "fused-3d"
        assert row.figures["points"] == len(fused.fused) and "stage_seconds" not in row.figures
        reasons = s.scalars(select(Result.reason).where(Result.stage == "fusion")).all()
        assert "not fused: test" in reasons
        blob = art.blob_sha256
    from core.io.pointcloud_io import parse_point_cloud
    assert len(parse_point_cloud(database.blobs.read_bytes(blob), "ply")) == len(fused.fused)
