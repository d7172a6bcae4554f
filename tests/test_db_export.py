"""``fpstation export``: layout, templates read back, PNG resolution, reproducibility, anonymizing,
and the round trip import -> export -> re-import (same captures, artifacts and results).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from db_helpers import data_dir, database, db_url, make_session, run_cli, tiny_ply  # noqa: F401
from core.image import ImageModality
from core.io.image_io import encode_image, read_image
from core.io.pointcloud_io import read_point_cloud
from core.minutia import Minutia, MinutiaType
from core.templates import TemplateFormat, read_template, template_from_minutiae, write_iso
from db.engine import connect
from db.export import ExportError, ExportOptions, export, import_export
from db.importer import (finish_run, import_session, record_result, start_run, store_artifact)
from db.models import Artifact, CaptureRecord, EnrollmentSession, Finger, Result
from station.stages.extract import image_minutiae

FIGURES = dict(fusion_error_mm=0.0123, roll_deg=4.5, pitch_deg=-1.25, yaw_deg=0.5,
               pose_confidence=0.9, reprojection_error_px=1.75, score_generic=31.0,
               score_pose_aware=44.5)


def _ridges(seed: int, size: int = 160) -> np.ndarray:
    """A synthetic ridge image with a few breaks (something the extractor finds minutiae in)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(float)
    phase = (x + 6 * np.sin(y / 23.0 + seed)) * 2 * np.pi / 9.0
    img = 127 + 100 * np.cos(phase)
    for _ in range(6):
        cx, cy = rng.integers(30, size - 30, 2)
        img[cy - 4:cy + 4, cx - 3:cx + 3] = 227
    return np.clip(img, 0, 255).astype(np.uint8)


def _populate(database, tmp_path: Path, seeds=(11, 12)) -> dict:
    """Two subjects' sessions plus a pipeline run with derived files and results."""
    folders = [make_session(tmp_path / f"s{seed}", seed=seed, fingers=(2, 3), png_size=64,
                            retake=True) for seed in seeds]
    for folder in folders:
        import_session(database, folder)
    with database.read_session() as s:
        finger = s.scalar(select(Finger).join(Finger.subject).order_by(Finger.id))
        scan = s.scalar(select(CaptureRecord).where(CaptureRecord.finger_id == finger.id,
                                                    CaptureRecord.step == "scan-left"))
        frame = s.scalar(select(CaptureRecord).where(CaptureRecord.finger_id == finger.id,
                                                     CaptureRecord.sample_index == 0))
        session_id, uid = scan.session_id, s.get(EnrollmentSession, scan.session_id).uid
        finger_id, scan_id, frame_id = finger.id, scan.id, frame.id
    run = start_run(database, "unwrap", "test-1.0", session_uid=uid, finger_id=finger_id,
                    parameters={"radius_mm": 0.15})
    unwrapped = store_artifact(database, finger_id, "image", "unwrapped-left",
                               encode_image(_ridges(1, 200), "png", ppi=1000.0),
                               media="image/png", subtype=ImageModality.UNWRAPPED_3D.value,
                               ppi=1000.0, pipeline_run_id=run, source_capture_id=scan_id)
    store_artifact(database, finger_id, "cloud", "fused", tiny_ply(77), media="application/x-ply",
                   pipeline_run_id=run, source_artifact_id=None)
    stored_minutiae = [Minutia(10, 12, 0.5, MinutiaType.ENDING, 80),
                       Minutia(30, 40, 2.0, MinutiaType.BIFURCATION, 60)]
    iso = write_iso(template_from_minutiae(stored_minutiae, width=64, height=64, ppi=500))
    store_artifact(database, finger_id, "template", "frame-minutiae", iso,
                   media="application/x-fmr", subtype="iso", pipeline_run_id=run,
                   source_capture_id=frame_id)
    finish_run(database, run, duration_s=1.5)
    failed = start_run(database, "fusion", "test-1.0", session_uid=uid)
    finish_run(database, failed, status="failed", error_message="too few minutiae (3 < 4)",
               duration_s=0.25)
    record_result(database, finger_id, "pose", session_id=session_id, pipeline_run_id=run,
                  figures={"slices": 40}, **FIGURES)
    record_result(database, finger_id, "register-contact", session_id=session_id,
                  pipeline_run_id=run, capture_id=frame_id, method="scaled-orthographic",
                  inliers=17, roll_confidence=0.25, score_generic=12.0, score_pose_aware=20.5)
    record_result(database, finger_id, "register-contact", session_id=session_id,
                  pipeline_run_id=run, capture_id=frame_id,
                  reason="not registered: too few minutiae (3 pairs)")
    return {"folders": folders, "finger": finger_id, "unwrapped": unwrapped}


def _tree(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_export_layout_templates_and_images(database, tmp_path):
    info = _populate(database, tmp_path)
    out = tmp_path / "out"
    summary = export(database, ExportOptions(minutiae=image_minutiae, out=out))
    assert summary.subjects == 2 and not summary.problems
    manifest = json.loads((out / "manifest.json").read_text())
    marker = json.loads((out / "export.json").read_text())
    assert marker["format"] == "fpstation-export" and marker["files"] == summary.files
    assert hashlib.sha256((out / "manifest.json").read_bytes()).hexdigest() == \
        marker["manifests"]["manifest.json"]
    n_templates = 0
    for subject in manifest["subjects"]:
        for finger in subject["fingers"]:
            frames = [i for i in finger["images"] if "capture" in i]
            assert len(frames) == 8                          # the eight sampled frames
            for image in finger["images"]:
                for part, fmt in (("iso", TemplateFormat.ISO_19794_2_2005),
                                  ("ansi", TemplateFormat.ANSI_378_2004)):
                    data = (out / image[part]["path"]).read_bytes()
                    assert hashlib.sha256(data).hexdigest() == image[part]["sha256"]
                    template = read_template(data, tolerant=False)
                    assert template.format == fmt and template.x_ppi == pytest.approx(500, abs=1)
                    assert template.minutiae_count == image["minutiae"]
                    assert template.views[0].finger_position == finger["position"]
                    n_templates += 1
                png = read_image(out / image["png"]["path"])
                assert png.ppi == pytest.approx(500.0) and png.shape == (image["height"],
                                                                         image["width"])
            clouds = finger["clouds"]
            assert len(clouds) >= 3                           # two scans (+ retake) per finger
            for cloud in clouds:
                assert len(read_point_cloud(out / cloud["path"])) > 0
    assert n_templates == summary.templates
    # The unwrapped image (1000 ppi) is resampled to 500 ppi and gets templates too.
    first = manifest["subjects"][0]["fingers"][0]
    unwrapped = [i for i in first["images"] if i.get("artifact") == info["unwrapped"]]
    assert len(unwrapped) == 1 and unwrapped[0]["width"] == 100 and unwrapped[0]["source_ppi"] == 1000
    # Stored minutiae are used as they are; the others are extracted.
    stored = [i for i in first["images"] if i.get("minutiae_origin") == "stored"]
    assert len(stored) == 1 and stored[0]["minutiae"] == 2
    assert summary.extracted == sum(1 for s in manifest["subjects"] for f in s["fingers"]
                                    for i in f["images"]) - 1
    # CSV manifests list every file with its hash
    rows = (out / "manifest.csv").read_text().splitlines()
    assert len(rows) - 1 == summary.files
    for line in rows[1:6]:
        path, sha = line.split(",")[9:11]
        assert hashlib.sha256((out / path).read_bytes()).hexdigest() == sha
    results = (out / "results.csv").read_text().splitlines()
    assert len(results) == 4 and "0.0123" in results[1]
    assert results[0].split(",")[-11:-6] == ["yaw_confidence", "inliers", "method", "reason",
                                            "capture"]
    assert ",17,scaled-orthographic,,02-contact-roll-1," in results[2]


def test_export_is_reproducible_folder_and_zip(database, tmp_path):
    _populate(database, tmp_path)
    export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "a"))
    export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "b"))
    assert _tree(tmp_path / "a") == _tree(tmp_path / "b")
    z1 = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "z1", zip=True)).path
    z2 = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "z2", zip=True)).path
    assert z1.name == "z1.zip" and z1.read_bytes() == z2.read_bytes()
    import zipfile
    with zipfile.ZipFile(z1) as zf:
        names = zf.namelist()
        assert names[-1] == "export.json"
        assert {n for n in names if not n.endswith("/")} == set(_tree(tmp_path / "a"))
        assert zf.read("manifest.json") == (tmp_path / "a" / "manifest.json").read_bytes()


def test_anonymize_drops_pseudonyms_and_operators(database, tmp_path):
    _populate(database, tmp_path)
    out = tmp_path / "anon"
    export(database, ExportOptions(minutiae=image_minutiae, out=out, anonymize=True))
    for path in out.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert b"SUBJ-000" not in data and b"operator-1" not in data, path
    manifest = json.loads((out / "manifest.json").read_text())
    codes = [s["code"] for s in manifest["subjects"]]
    assert all(c.startswith("ANON-") for c in codes) and len(set(codes)) == 2
    assert codes == sorted(codes)                             # order tells nothing of pseudonyms
    assert all(sess["operator"] is None for s in manifest["subjects"] for sess in s["sessions"])
    again = tmp_path / "anon2"
    export(database, ExportOptions(minutiae=image_minutiae, out=again, anonymize=True))
    codes2 = [s["code"] for s in json.loads((again / "manifest.json").read_text())["subjects"]]
    assert set(codes2).isdisjoint(codes)                      # random codes by default
    k1, k2 = tmp_path / "k1", tmp_path / "k2"
    export(database, ExportOptions(minutiae=image_minutiae, out=k1, anonymize=True, anonymize_key="s3cret"))
    export(database, ExportOptions(minutiae=image_minutiae, out=k2, anonymize=True, anonymize_key="s3cret"))
    assert _tree(k1) == _tree(k2)                            # with a key: reproducible


def test_round_trip_import_export_reimport(database, tmp_path):
    _populate(database, tmp_path)
    out = tmp_path / "out"
    export(database, ExportOptions(minutiae=image_minutiae, out=out))

    def snapshot(db):
        with db.read_session() as s:
            caps = sorted((c.session.uid, c.source_id, c.blob_sha256, c.step, c.sample_index,
                           c.superseded, c.captured_at, c.device_serial,
                           tuple(sorted(c.quality.items())),
                           c.retake_of.source_id if c.retake_of else None)
                          for c in s.scalars(select(CaptureRecord)))
            arts = sorted((a.kind, a.name, a.blob_sha256, a.ppi, a.subtype,
                           a.pipeline_run.code_version if a.pipeline_run else None)
                          for a in s.scalars(select(Artifact)))
            res = sorted([(r.stage, r.finger.position, *[getattr(r, k) for k in FIGURES],
                          r.roll_confidence, r.inliers, r.method, r.reason,
                          r.capture.source_id if r.capture else None,
                          r.pipeline_run.status if r.pipeline_run else None, json.dumps(r.figures))
                          for r in s.scalars(select(Result))], key=repr)
            return caps, arts, res

    original = snapshot(database)
    other = connect(f"sqlite:///{tmp_path / 'second.sqlite3'}", tmp_path / "second-data")
    try:
        summary = import_export(other, out)
        assert summary == {"sessions": 2, "results": 3, "artifacts": 3}
        kept = [r for r in original[2] if r[0] == "register-contact"]
        assert {r[-6:-2] for r in kept} == {
            (17, "scaled-orthographic", None, kept[0][-3]),
            (None, None, "not registered: too few minutiae (3 pairs)", kept[0][-3])}
        assert kept[0][-3] is not None                      # the frame's capture id survives
        assert snapshot(other) == original
        # importing it again adds nothing
        assert import_export(other, out) == {"sessions": 2, "results": 0, "artifacts": 0}
        assert snapshot(other) == original
        # and exporting the copy gives the same bytes as exporting the original
        export(other, ExportOptions(minutiae=image_minutiae, out=tmp_path / "out2"))
        assert _tree(tmp_path / "out2") == _tree(out)
    finally:
        other.close()


def test_subject_filter_and_errors(database, tmp_path):
    _populate(database, tmp_path)
    summary = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "one",
                                             subjects=["SUBJ-00012"], parts=("iso",)))
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert [s["pseudonym"] for s in manifest["subjects"]] == ["SUBJ-00012"]
    assert summary.files == summary.templates and not list((tmp_path / "one").rglob("*.png"))
    with pytest.raises(ExportError, match="no subject NOBODY"):
        export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "none",
                                       subjects=["NOBODY"]))
    with pytest.raises(ExportError, match="holds an export; choose a new --out, or pass --force"):
        export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "one"))
    with pytest.raises(ExportError, match="unknown export format"):
        ExportOptions(minutiae=image_minutiae, out=tmp_path / "x", parts=("pdf",))


def test_export_command_and_reimport_command(db_url, data_dir, tmp_path):
    folder = make_session(tmp_path / "s", seed=21, png_size=64)
    assert run_cli("import", str(folder), "--db", db_url, "--data-dir", str(data_dir)).returncode == 0
    out = tmp_path / "export"
    result = run_cli("export", "--out", str(out), "--db", db_url, "--data-dir", str(data_dir),
                     "--zip", "--anonymize")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "export.zip").is_file() and ": 1 subject, " in result.stdout
    result = run_cli("export", "--out", str(out), "--db", db_url, "--data-dir", str(data_dir), "-q")
    assert result.returncode == 0, result.stderr
    second = tmp_path / "second"
    result = run_cli("import", str(out), "--db", f"sqlite:///{second / 'db.sqlite3'}",
                     "--data-dir", str(second))
    assert result.returncode == 0, result.stderr
    assert "export with 1 session imported" in result.stdout
    result = run_cli("db", "verify", "--db", f"sqlite:///{second / 'db.sqlite3'}",
                     "--data-dir", str(second))
    assert result.returncode == 0, result.stdout


def test_multipage_sequence_exports_its_sampled_pages(database, tmp_path):
    import io
    from datetime import datetime, timezone

    from PIL import Image

    from core.capture import DeviceIdentity
    from core.session import SessionWriter
    pages = [Image.fromarray(_ridges(k, 96)) for k in range(12)]
    buf = io.BytesIO()
    pages[0].save(buf, format="TIFF", save_all=True, append_images=pages[1:], dpi=(500, 500))
    folder = tmp_path / "tiff"
    t = datetime(2026, 5, 1, tzinfo=timezone.utc)
    with SessionWriter(folder, session_id="tiff-1", station_id="b", software_version="t",
                       operator="op", subject_pseudonym="TIFF-1", clock=lambda: t) as w:
        w.add_capture(3, "contact-roll", buf.getvalue(), device=DeviceIdentity("ftir"),
                      sampled_pages=[0, 1, 3, 5, 6, 8, 10, 11])
        w.mark_step(3, "contact-roll", "done")
    import_session(database, folder)
    out = tmp_path / "out"
    export(database, ExportOptions(minutiae=image_minutiae, out=out, parts=("png", "iso")))
    images = json.loads((out / "manifest.json").read_text())["subjects"][0]["fingers"][0]["images"]
    assert [i["name"][-4:] for i in images] == ["p000", "p001", "p003", "p005", "p006", "p008",
                                                "p010", "p011"]
    for image in images:
        assert read_image(out / image["png"]["path"]).ppi == pytest.approx(500)
        assert read_template(out / image["iso"]["path"]).width == 96


def test_unwrapped_scans_are_stored_and_exported(database, tmp_path):
    """The pipeline runner's unwrap stage (db runs no stage) stores one scan and the reason the
    other could not be unwrapped; the export writes the stored image and its template."""
    from db.models import PipelineRun, Result
    from db_helpers import ridged_ply
    from station.pipeline import PipelineRunner, StageState
    from station.stages.extract import image_minutiae
    folder = make_session(tmp_path / "s", seed=31, png_size=64,
                          scan=lambda k, step: ridged_ply(k) if step == "scan-left" else tiny_ply(k))
    import_session(database, folder)
    order = (("unwrap", "unwrap", None),)
    with PipelineRunner(database, workers=1, stages=order) as runner:
        first = runner.submit(folder, 2)
        assert runner.wait(first, 300)
        again = runner.submit(folder, 2)
        assert runner.wait(again, 120)
        assert runner.job_state(first).state("unwrap") == StageState.DONE
        assert runner.job_state(again).state("unwrap") == StageState.STORED   # not redone
    with database.read_session() as s:
        runs = s.scalars(select(PipelineRun).order_by(PipelineRun.id)).all()
        assert [(r.stage, r.status) for r in runs] == [("unwrap-generic", "ok")]
        assert runs[0].duration_s > 0
        reasons = s.scalars(select(Result.reason).where(Result.reason.is_not(None))).all()
        assert len(reasons) == 1 and "too sparse" in reasons[0]
        image = s.scalar(select(Artifact).where(Artifact.kind == "image"))
        assert image.subtype == "unwrapped-3d" and image.ppi == 500.0
    out = tmp_path / "out"
    export(database, ExportOptions(minutiae=image_minutiae, out=out))
    finger = json.loads((out / "manifest.json").read_text())["subjects"][0]["fingers"][0]
    unwrapped = [i for i in finger["images"] if i.get("artifact") == image.id]
    assert len(unwrapped) == 1
    assert read_template(out / unwrapped[0]["iso"]["path"]).minutiae_count == unwrapped[0]["minutiae"]
    assert [r["status"] for r in json.loads((out / "manifest.json").read_text())
            ["subjects"][0]["pipeline_runs"]] == ["ok"]   # runs that made exported things


def test_the_export_extracts_nothing_itself(database, tmp_path):
    """db runs no pipeline stage: without stored templates and without the station's minutiae
    function, images are exported without templates (and counted)."""
    import_session(database, make_session(tmp_path / "s", seed=41, png_size=128))
    summary = export(database, ExportOptions(out=tmp_path / "out", parts=("png", "iso")))
    assert summary.templates == 0 and summary.extracted == 0 and summary.without_template == 8
    assert not list((tmp_path / "out").rglob("*.fmr"))
    assert len(list((tmp_path / "out").rglob("images/*.png"))) == 8


def _no_minutiae(image):
    """A minutiae function that fails on the 1000 ppi unwrapped image (as 100 px wide at 500)."""
    from core.errors import InputError
    if image.shape[1] == 100:
        raise InputError("the image is too small for minutiae")
    return image_minutiae(image)


def test_extraction_in_processes_gives_the_same_export(database, tmp_path):
    """Images without a stored template are extracted in ``workers`` processes: the export is
    the same bytes as with one, the stored template still used, and an extraction error
    reported for its image as it is without processes."""
    info = _populate(database, tmp_path)
    one = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "one"))
    messages = []
    two = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "two",
                                         workers=2), progress=messages.append)
    assert _tree(tmp_path / "one") == _tree(tmp_path / "two")
    assert (two.extracted, two.templates, two.files) == (one.extracted, one.templates, one.files)
    assert one.extracted > 8 and not one.problems
    assert any("without a stored template (2 processes)" in m for m in messages)
    # a minutiae function that is not picklable: extracted here, same export
    local = export(database, ExportOptions(minutiae=lambda im: image_minutiae(im),
                                           out=tmp_path / "lambda", workers=2))
    assert _tree(tmp_path / "lambda") == _tree(tmp_path / "one") and local.extracted == one.extracted
    failing = [export(database, ExportOptions(minutiae=_no_minutiae, out=tmp_path / f"f{n}",
                                              workers=n)) for n in (1, 2)]
    assert failing[0].problems == failing[1].problems and len(failing[0].problems) == 1
    assert "too small for minutiae" in failing[0].problems[0]
    assert _tree(tmp_path / "f1") == _tree(tmp_path / "f2")
    manifest = json.loads((tmp_path / "f2" / "manifest.json").read_text())
    (unwrapped,) = [i for s in manifest["subjects"] for f in s["fingers"] for i in f["images"]
                    if i.get("artifact") == info["unwrapped"]]
    assert "too small" in unwrapped["minutiae_error"] and "iso" not in unwrapped


def test_a_view_keeps_the_minutiae_on_the_image_and_of_more_than_255_the_best():
    """core.templates.fit_view: the one rule of the export and the extract stage."""
    from core.minutia import Minutia
    from core.templates import fit_view, template_from_minutiae

    on = [Minutia(float(i % 90), float(i // 90), 0.0, quality=i % 7) for i in range(300)]
    off = [Minutia(-1.5, 3.0, 0.0, quality=99), Minutia(3.0, 100.0, 0.0, quality=99)]
    edge = Minutia(-0.6, 99.4, 0.0, quality=99)     # less than a pixel outside: kept
    kept = fit_view(off + [edge] + on, 90, 100)
    assert len(kept) == 255 and kept[0] is edge and not any(m in kept for m in off)
    dropped = [m for m in on if m not in kept]
    assert max(m.quality for m in dropped) <= min(m.quality for m in kept)
    assert kept[1:] == [m for m in on if m in kept]                  # in their order
    assert fit_view(on[:10], 90, 100) == on[:10]
    template_from_minutiae(kept, width=90, height=100)               # fits one view
