"""``fpstation demo`` end to end on the small profile: an enrollment through the emulators, the
protocol, the runner and the database, that ``db verify`` passes and ``fpstation export``
exports; and crash resume: the demo killed (SIGKILL) during a capture and during processing
resumes from the last acknowledged capture and ends with the same results."""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.session import read_session
from core.templates import read_template
from db.engine import connect
from db.verify import verify
from station.capture import unfinished_sessions
from station.cli import main

REPO = Path(__file__).resolve().parents[1]
ARGS = ["--fingers", "1", "--profile", "small", "--seed", "3", "--workers", "1"]


def _figures(summary: dict) -> dict:
    """What must not change between runs: per finger and stage, the stored figures."""
    out = {}
    for finger in summary["results"]:
        for stage, rows in finger["stages"].items():
            out[(finger["position"], stage)] = sorted(
                json.dumps({k: v for k, v in row.items() if k != "capture_id"}, sort_keys=True)
                for row in rows)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    proc = subprocess.run([sys.executable, "-m", "station.cli", "demo", *ARGS, "--out",
                           str(out), "--json", "-q"], cwd=REPO, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(proc.stdout)


def test_demo_enrolls_through_the_emulators_and_leaves_a_sound_database(reference, tmp_path,
                                                                        capsys):
    out, summary = reference
    session = read_session(summary["session"], verify=True)
    manifest = session.manifest
    assert manifest.finished is not None and [int(f.position) for f in manifest.fingers] == [1]
    steps = {s.name: s for s in manifest.fingers[0].steps}
    assert {s.status.value for s in steps.values()} == {"done"}
    # captured by the emulated devices, through their real adapters
    kinds = {c.device.kind for c in manifest.all_captures()}
    assert kinds == {"scanner-3d", "contact-sensor", "phone-camera"}
    assert {c.device.model for c in manifest.all_captures()} >= {"SL-EMU structured-light scanner",
                                                                "FTIR-EMU-640", "browser upload"}
    assert summary["verify_ok"]
    (finger,) = summary["results"]
    unwrap = finger["stages"]["unwrap-generic"]
    assert sorted(r["figures"]["step"] for r in unwrap) == ["scan-left", "scan-right"]
    (extract,) = finger["stages"]["extract"]
    figures = extract["figures"]
    # 8 sampled frames, 2 unwrapped scans, and each registered image a stage made
    assert figures["templates"] == len(figures["minutiae"]) >= 10
    assert min(figures["minutiae"].values()) > 10
    assert figures["contact_genuine_median"] > 0.2              # impostors score about 0.05
    assert min(figures["image_vs_contact"].values()) > 0.08
    (fusion,) = finger["stages"]["fusion"]                   # issue 12's stage, through the runner
    assert fusion["reason"] is None and fusion["method"] in ("minutiae", "ridge")
    assert 0 < fusion["fusion_error_mm"] < 0.05 and fusion["figures"]["points"] > 10_000
    (pose,) = finger["stages"]["pose"]          # the fused cloud once fusion exists, else a scan
    assert pose["figures"]["source"] in ("fusion", "scan-left")
    assert 0 < pose["pose_confidence"] <= min(pose["roll_confidence"], pose["yaw_confidence"]) <= 1
    assert set(summary["not_available"]) == {"fusion", "pose", "contact-registration",
                                             "contactless-registration"} - \
        set(summary["stages"])
    # fpstation db verify and fpstation export on the demo's database
    db_url = summary["database"]
    assert main(["db", "verify", "--db", db_url]) == 0   # the URL alone finds its files
    capsys.readouterr()
    assert main(["export", "--db", db_url, "--out",
                 str(tmp_path / "export")]) == 0
    templates = sorted((tmp_path / "export").rglob("templates/*.fmr"))
    assert len(templates) >= 2 * 10 and len(templates) % 2 == 0   # ISO and ANSI of each image
    # and the stored template artifacts themselves
    assert len(list((tmp_path / "export").rglob("artifacts/*template-*.fmr"))) == \
        figures["templates"]
    assert all(len(read_template(p).views[0].minutiae) > 0 for p in templates)


def test_demo_export_writes_the_stored_templates_of_every_image(reference):
    """The extract stage stores a template of every image the export writes (contact frames,
    unwrapped scans, pose-aware images, bridged photos), so the export extracts nothing; the
    stored template of a pose-aware image has the minutiae that extracting the stored image
    gives (what the export computed before the stage covered those images)."""
    from sqlalchemy import select

    from core.image import FingerImage, ImageModality
    from core.io.image_io import read_image_pages
    from core.templates import fit_view
    from db.models import Artifact
    from station.stages.extract import image_minutiae

    out, summary = reference
    assert summary["export_extracted"] == 0
    manifest = json.loads((out / "export" / "manifest.json").read_text())
    (finger,) = manifest["subjects"][0]["fingers"]
    origins = {im["name"]: im.get("minutiae_origin") for im in finger["images"]}
    pose_aware = [n for n in origins if "_pose-aware-frame-" in n]
    registered = summary["results"][0]["stages"]["contact-registration"]
    assert len(pose_aware) == sum(r["reason"] is None for r in registered) >= 4
    assert sum("_frame-" in n and "pose-aware" not in n for n in origins) == 8
    assert sum("_unwrapped-scan-" in n for n in origins) == 2
    assert set(origins.values()) == {"stored"}
    database = connect(summary["database"], create=False)
    try:
        with database.read_session() as s:
            images = s.scalars(select(Artifact).where(Artifact.kind == "image",
                                                      Artifact.subtype == "pose-aware-contact")
                               ).all()
            assert len(images) == len(pose_aware)
            for image in images:
                (template,) = s.scalars(select(Artifact).where(
                    Artifact.kind == "template", Artifact.source_artifact_id == image.id)).all()
                ((pixels, _ppi),) = read_image_pages(
                    database.blobs.path(image.blob_sha256).read_bytes())
                h, w = pixels.shape
                expected, quality = image_minutiae(FingerImage(pixels, 500.0,
                                                               ImageModality.OTHER))
                expected = fit_view(expected, w, h)
                # the export's ISO template of this image (written from the stored one)
                exported = read_template((out / "export" / finger_path(finger, image)).read_bytes())
                for record in (read_template(database.blobs.path(template.blob_sha256)
                                             .read_bytes()), exported):
                    (view,) = record.views
                    assert view.finger_quality == quality
                    assert [(round(m.x), round(m.y), m.type) for m in expected] == \
                        [(m.x, m.y, m.type) for m in view.minutiae]
                    turn = [abs((m.direction - e.direction + np.pi) % (2 * np.pi) - np.pi)
                            for m, e in zip(view.minutiae, expected)]
                    assert max(turn) < np.radians(1.5)      # the record's 256 directions
    finally:
        database.close()


def finger_path(finger: dict, image) -> str:
    """The export path of the ISO template of a stored image artifact."""
    (entry,) = [im for im in finger["images"] if im.get("artifact") == image.id]
    return entry["iso"]["path"]


def test_demo_refuses_a_foreign_folder_and_a_finished_demo_without_force(reference, tmp_path,
                                                                        capsys):
    (tmp_path / "precious.txt").write_text("keep me")
    assert main(["demo", *ARGS, "--out", str(tmp_path), "--force"]) == 1
    assert "not a demo output folder" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").exists()
    out, _summary = reference
    assert main(["demo", *ARGS, "--out", str(out)]) == 1      # finished: refused ...
    assert "pass --force to replace it" in capsys.readouterr().err
    assert (out / "demo.json").is_file()                       # ... and left as it was


def _start(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "station.cli", "demo", *ARGS, "--out",
                             str(out), "--json", "-q"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _kill_when(proc: subprocess.Popen, condition, timeout: float = 600) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"the demo ended before the kill: {proc.stderr.read()[-2000:]}")
        if condition():
            os.killpg(proc.pid, signal.SIGKILL)   # the demo and its worker processes
            proc.wait()
            return
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("the kill condition never came")


def _listed(out: Path) -> dict:
    manifests = list((out / "sessions").glob("*/session.json"))
    if not manifests:
        return {}
    try:
        data = json.loads(manifests[0].read_text())
    except (ValueError, OSError):
        return {}
    return {c["id"]: c["sha256"] for f in data["fingers"] for s in f["steps"]
            for c in s["captures"]}


def _ok_runs(out: Path) -> int:
    path = out / "fpstation.sqlite3"
    if not path.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1) as con:
            return con.execute("select count(*) from pipeline_run where status = 'ok'"
                               ).fetchone()[0]
    except sqlite3.Error:
        return 0


def test_demo_killed_during_capture_and_processing_resumes_with_the_same_results(reference,
                                                                                  tmp_path):
    out = tmp_path / "out"
    # 1. killed during the capture: after the scans and the first photo were acknowledged
    proc = _start(out)
    _kill_when(proc, lambda: len(_listed(out)) >= 3)
    before = _listed(out)
    session_dir = next((out / "sessions").iterdir())
    assert read_session(session_dir, verify=True).manifest.finished is None
    # what the station's start screen offers: this session, with every acknowledged capture
    (offer,) = unfinished_sessions(out / "sessions")
    assert offer.folder == session_dir and offer.captures == len(before) and not offer.captured
    # 2. restarted: resumes the session, then killed while processing (one stage stored)
    proc = _start(out)
    _kill_when(proc, lambda: _ok_runs(out) >= 1)
    database = connect(f"sqlite:///{out / 'fpstation.sqlite3'}")
    try:
        (offer,) = unfinished_sessions(out / "sessions", database)
    finally:
        database.close()
    assert offer.folder == session_dir and offer.unprocessed == (1,)
    assert offer.captured == (read_session(session_dir).manifest.finished is not None)
    # 3. restarted again: processes what is left and finishes
    proc = _start(out)
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    after = read_session(session_dir, verify=True)
    kept = {c.id: c.sha256 for c in after.manifest.all_captures()}
    assert before.items() <= kept.items()          # every acknowledged capture, same bytes
    assert summary["session"] == str(session_dir) and summary["verify_ok"]
    assert _figures(summary) == _figures(reference[1])
    database = connect(f"sqlite:///{out / 'fpstation.sqlite3'}")
    try:
        assert verify(database).ok
        assert unfinished_sessions(out / "sessions", database) == []   # nothing left to offer
    finally:
        database.close()
