"""Acceptance round trip on a real phantom session: import, export, re-import; templates read back.

The phantom is made by the real ``fpstation phantom --profile small`` command (once per module).
"""
from __future__ import annotations

import json

import pytest
from sqlalchemy import select

from db_helpers import data_dir, database, db_url, run_cli  # noqa: F401  (fixtures)
from core.session import read_session
from core.templates import TemplateFormat, read_template
from db.engine import connect
from db.export import ExportOptions, export, import_export
from db.importer import import_session, record_result
from db.models import CaptureRecord, Finger, Result
from db.verify import verify
from station.stages.extract import image_minutiae


@pytest.fixture(scope="module")
def phantom_session(tmp_path_factory):
    folder = tmp_path_factory.mktemp("phantom") / "session"
    result = run_cli("phantom", "--seed", "7", "--kind", "index", "--out", str(folder),
                     "--profile", "small", timeout=300)
    if result.returncode != 0:
        pytest.fail(f"fpstation phantom failed:\n{result.stderr[-2000:]}")
    return folder


def test_phantom_import_export_reimport(database, tmp_path, phantom_session):
    session = read_session(phantom_session)
    result = import_session(database, phantom_session)
    assert result.status == "imported" and result.captures == len(session.manifest.all_captures())
    with database.read_session() as s:
        finger_id = s.scalar(select(Finger.id))
    record_result(database, finger_id, "pose", roll_deg=3.25, pitch_deg=-0.5, yaw_deg=1.0,
                  pose_confidence=0.75, figures={"slices": 31})
    out = tmp_path / "export"
    summary = export(database, ExportOptions(minutiae=image_minutiae, out=out))
    assert not summary.problems, summary.problems
    manifest = json.loads((out / "manifest.json").read_text())
    finger = manifest["subjects"][0]["fingers"][0]
    sampled = session.sampled_frames(finger["position"])
    frames = [i for i in finger["images"] if "capture" in i]
    assert len(frames) == sum(c.sampled_count for c in sampled) == 8
    for image in finger["images"]:
        iso = read_template(out / image["iso"]["path"], tolerant=False)
        ansi = read_template(out / image["ansi"]["path"], tolerant=False)
        assert iso.format == TemplateFormat.ISO_19794_2_2005
        assert ansi.format == TemplateFormat.ANSI_378_2004
        assert iso.minutiae_count == ansi.minutiae_count == image["minutiae"]
        assert (iso.width, iso.height) == (image["width"], image["height"])
    assert sum(i["minutiae"] for i in finger["images"]) > 0   # real ridges give real minutiae
    assert len(finger["clouds"]) == len(session.captures(finger["position"], modality="scan-3d"))

    second = connect(f"sqlite:///{tmp_path / 'again.sqlite3'}", tmp_path / "again")
    try:
        import_export(second, out)
        assert verify(second).ok

        def captures(db):
            with db.read_session() as s:
                return sorted((c.source_id, c.source_path, c.blob_sha256, c.captured_at,
                               c.sample_index) for c in s.scalars(select(CaptureRecord)))

        def results(db):
            with db.read_session() as s:
                return [(r.stage, r.roll_deg, r.pitch_deg, r.yaw_deg, r.pose_confidence, r.figures)
                        for r in s.scalars(select(Result))]

        assert captures(second) == captures(database)
        assert {c[2] for c in captures(second)} == {c.sha256 for c in session.manifest.all_captures()}
        assert results(second) == results(database)
    finally:
        second.close()
