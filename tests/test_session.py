"""Tests of the recorded-session format: writer, reader, corruption, determinism, crash safety.

Payloads are tiny fakes in the right formats (a PLY header, a JPEG signature, 4x4 PNGs).
"""
from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import tempfile
from datetime import datetime, timedelta, timezone
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import core.atomic
import core.capture
import core.session
from core.capture import Capture, CaptureModality, DeviceIdentity
from core.errors import SessionError, SessionFormatError, SessionIntegrityError
from core.finger import FingerPosition
from core.session import (MANIFEST_NAME, PROTOCOL_STEPS, SAMPLED_FRAME_COUNT, STEP_NAMES,
                          SessionLookupError, SessionManifest, SessionWriteError, SessionWriter,
                          StepStatus, read_session, sample_indices, verify_session)

REPO = Path(__file__).resolve().parents[1]
T0 = datetime(2026, 3, 1, 9, 0, 0, tzinfo=timezone.utc)
PLY = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0.5\n"
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-body"
SCANNER = DeviceIdentity("scanner", model="SL-1", serial="S42", firmware="1.2", url="emu://sl")
PHONE = DeviceIdentity("phone", model="P7", url="upload://phone")
SENSOR = DeviceIdentity("ftir", model="F-500", serial="F1", url="serial:///dev/ttyUSB0")


def png(value: int = 0) -> bytes:
    ok, buf = cv2.imencode(".png", np.full((4, 4), value, np.uint8))
    assert ok
    return buf.tobytes()


def tiff() -> bytes:
    ok, buf = cv2.imencode(".tif", np.zeros((4, 4), np.uint8))
    assert ok
    return buf.tobytes()


class Clock:
    """A synthetic clock: one second per call."""

    def __init__(self, start: datetime = T0):
        self.now = start

    def __call__(self) -> datetime:
        self.now += timedelta(seconds=1)
        return self.now


def new_writer(folder: Path, **kw) -> SessionWriter:
    args = dict(session_id="S-0001", station_id="booth-1", software_version="0.1.0",
                operator="op-7", subject_pseudonym="P-XYZ", started=T0, clock=Clock())
    args.update(kw)
    return SessionWriter(folder, **args)


def record_finger(w: SessionWriter, position: int = 2, frames: int = 10) -> list[Capture]:
    """Record every step of one finger, with a retake of scan-left; returns what was acked."""
    acked = []
    first = w.add_capture(position, "scan-left", PLY, device=SCANNER,
                          quality={"points": 10, "coverage": 0.25})
    acked.append(first)
    acked.append(w.add_capture(position, "scan-left", PLY + b"1\n", device=SCANNER,
                               quality={"points": 12.0, "coverage": 0.5}, retake_of=first.id))
    acked.append(w.add_capture(position, "scan-right", PLY, device=SCANNER,
                               meta={"pose": [1, 2, 3]}))
    for name in ("photo-frontal", "photo-left", "photo-right"):
        acked.append(w.add_capture(position, name, JPEG, device=PHONE, quality={"sharpness": 1.5}))
    sampled = set(sample_indices(frames))
    with w.batch():
        for i in range(frames):
            acked.append(w.add_capture(position, "contact-roll", png(i), device=SENSOR,
                                       frame_index=i, sampled=i in sampled,
                                       quality={"contact_area": 0.1 * i}))
    w.mark_step(position, "contact-roll", "done")
    return acked


def make_session(folder: Path, *, truth: bool = True) -> list[Capture]:
    with new_writer(folder) as w:
        acked = record_finger(w)
        if truth:
            w.add_truth_file("poses.json", b'{"scan-left": [0, 0, 0]}')
            w.add_truth_file("02/minutiae.json", b"[]")
    return acked


def load(folder: Path) -> dict:
    return json.loads((folder / MANIFEST_NAME).read_text("utf-8"))


def dump(folder: Path, data: dict) -> None:
    (folder / MANIFEST_NAME).write_text(json.dumps(data), "utf-8")


# -- writing and reading back -------------------------------------------------------------

def test_round_trip_returns_the_acknowledged_captures(tmp_path):
    acked = make_session(tmp_path / "s")
    session = read_session(tmp_path / "s")
    assert session.captures(include_retaken=True) == acked
    assert [c.id for c in session.captures(include_retaken=True)] == [c.id for c in acked]
    m = session.manifest
    assert (m.session_id, m.station.id, m.operator, m.subject_pseudonym) == \
        ("S-0001", "booth-1", "op-7", "P-XYZ")
    assert m.started == T0 and m.finished is not None and m.finished > T0
    assert [f.position for f in session.fingers] == [FingerPosition.RIGHT_INDEX]
    assert [s.status for s in session.finger(2).steps] == [StepStatus.DONE] * 6
    for cap in acked:
        assert session.path_of(cap).is_file()
        assert session.path_of(cap).is_absolute()
    scan = session.captures(2, "scan-left")
    assert len(scan) == 1 and scan[0].quality == {"points": 12.0, "coverage": 0.5}
    assert scan[0].modality == CaptureModality.SCAN_3D and scan[0].device == SCANNER
    assert session.captures(2, "scan-right")[0].meta == {"pose": [1, 2, 3]}
    assert len(session.captures(modality="photo")) == 3
    assert len(session.captures(modality=CaptureModality.CONTACT_FRAME)) == 10
    sampled = session.sampled_frames(2)
    assert len(sampled) == 8 and [c.frame_index for c in sampled] == sorted(
        c.frame_index for c in sampled)
    assert session.truth_path("poses.json").read_bytes() == b'{"scan-left": [0, 0, 0]}'
    assert session.truth_path("truth/02/minutiae.json").read_bytes() == b"[]"
    assert set(session.truth_files) == {"truth/poses.json", "truth/02/minutiae.json"}


def test_layout_and_retake_naming(tmp_path):
    acked = make_session(tmp_path / "s")
    finger = tmp_path / "s" / "fingers" / "02-right-index"
    names = sorted(p.relative_to(finger).as_posix() for p in finger.rglob("*") if p.is_file())
    assert names == sorted(
        ["scan-left.ply", "scan-left-retake1.ply", "scan-right.ply", "photo-frontal.jpg",
         "photo-left.jpg", "photo-right.jpg"] + [f"contact/frame-{i:03d}.png" for i in range(10)])
    assert acked[1].retake_of == acked[0].id and acked[1].path.endswith("scan-left-retake1.ply")
    assert (tmp_path / "s" / "truth" / "02" / "minutiae.json").is_file()
    session = read_session(tmp_path / "s")
    assert session.captures(2, "scan-left", include_retaken=True) == acked[:2]
    assert session.capture(acked[0].id) == acked[0]
    with pytest.raises(SessionLookupError, match="no-such"):
        session.capture("no-such")
    with pytest.raises(SessionLookupError, match="unknown protocol step"):
        session.captures(step="scan-top")


def test_protocol_steps_are_in_order_with_modalities():
    assert STEP_NAMES == ("scan-left", "scan-right", "photo-frontal", "photo-left",
                          "photo-right", "contact-roll")
    assert [s.modality.value for s in PROTOCOL_STEPS] == ["scan-3d"] * 2 + ["photo"] * 3 + \
        ["contact-frame"]
    assert [s.multi for s in PROTOCOL_STEPS] == [False] * 5 + [True]


def test_png_photo_gets_png_name_and_multipage_contact_sequence(tmp_path):
    with new_writer(tmp_path / "s") as w:
        photo = w.add_capture(7, "photo-left", png(), device=PHONE)
        seq = w.add_capture(7, "contact-roll", tiff(), device=SENSOR,
                            sampled_pages=range(0, 16, 2))
        w.mark_step(7, "contact-roll", "done")
    assert photo.path == "fingers/07-left-index/photo-left.png"
    assert seq.path == "fingers/07-left-index/contact/sequence.tif"
    session = read_session(tmp_path / "s")
    assert session.sampled_frames(7) == [seq] and seq.sampled_pages == tuple(range(0, 16, 2))
    assert session.finger(7).step("scan-left").status == StepStatus.PENDING


def test_retake_of_contact_frame_keeps_its_index(tmp_path):
    with new_writer(tmp_path / "s") as w:
        frames = [w.add_capture(1, "contact-roll", png(i), device=SENSOR, sampled=True)
                  for i in range(8)]
        again = w.add_capture(1, "contact-roll", png(99), device=SENSOR, sampled=True,
                              retake_of=frames[3].id)
        w.mark_step(1, "contact-roll", "done")
    assert [f.frame_index for f in frames] == list(range(8))
    assert again.frame_index == 3 and again.path.endswith("contact/frame-003-retake1.png")
    session = read_session(tmp_path / "s")
    assert frames[3] not in session.sampled_frames(1) and again in session.sampled_frames(1)


def test_timestamps_are_stored_in_utc_with_z(tmp_path):
    cest = timezone(timedelta(hours=2))
    with new_writer(tmp_path / "s", started=datetime(2026, 6, 1, 11, 0, tzinfo=cest)) as w:
        cap = w.add_capture(2, "scan-left", PLY, device=SCANNER,
                            timestamp=datetime(2026, 6, 1, 11, 0, 1, 250000, tzinfo=cest))
    raw = load(tmp_path / "s")
    assert raw["started"] == "2026-06-01T09:00:00Z"
    assert raw["fingers"][0]["steps"][0]["captures"][0]["timestamp"] == \
        "2026-06-01T09:00:01.250000Z"
    assert cap.timestamp.tzinfo == timezone.utc
    assert read_session(tmp_path / "s").captures() == [cap]


@given(st.integers(8, 5000))
def test_property_sample_indices_are_uniform_and_distinct(n):
    idx = sample_indices(n)
    assert len(idx) == SAMPLED_FRAME_COUNT == len(set(idx))
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == n - 1
    gaps = [b - a for a, b in zip(idx, idx[1:])]
    assert max(gaps) - min(gaps) <= 1


def test_sample_indices_needs_eight_frames():
    with pytest.raises(SessionError, match="7 frames"):
        sample_indices(7)


# -- the writer's refusals -----------------------------------------------------------------

def test_writer_refuses_existing_session_and_non_empty_folder(tmp_path):
    make_session(tmp_path / "s")
    with pytest.raises(SessionWriteError, match="resume=True"):
        new_writer(tmp_path / "s")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(SessionWriteError, match="not an empty folder"):
        new_writer(tmp_path / "other")
    with pytest.raises(SessionWriteError, match="operator"):
        new_writer(tmp_path / "new", operator="")
    (tmp_path / "crashed").mkdir()  # died while writing its first manifest: reusable
    (tmp_path / "crashed" / ".session.json.abc.tmp").write_text("{")
    new_writer(tmp_path / "crashed").finish()
    assert read_session(tmp_path / "crashed").captures() == []


def test_resume_continues_an_unfinished_session(tmp_path):
    w = new_writer(tmp_path / "s")
    first = w.add_capture(3, "scan-left", PLY, device=SCANNER)
    w.close()
    assert read_session(tmp_path / "s").manifest.finished is None
    with pytest.raises(SessionWriteError, match="session_id"):
        SessionWriter(tmp_path / "s", resume=True, session_id="S-other")
    with SessionWriter(tmp_path / "s", resume=True, clock=Clock()) as w2:
        second = w2.add_capture(3, "scan-right", PLY, device=SCANNER)
    session = read_session(tmp_path / "s")
    assert session.captures() == [first, second] and session.manifest.finished is not None
    with pytest.raises(SessionWriteError, match="cannot be resumed"):
        SessionWriter(tmp_path / "s", resume=True)


@pytest.mark.parametrize("filename", ["../x.ply", "a/b.ply", "..", ".hidden.ply", "x.ply/",
                                      "/etc/x.ply", "c:\\x.ply", ""])
def test_writer_refuses_unsafe_filenames(tmp_path, filename):
    w = new_writer(tmp_path / "s")
    with pytest.raises(SessionWriteError, match="filename"):
        w.add_capture(2, "scan-left", PLY, device=SCANNER, filename=filename)
    assert read_session(tmp_path / "s").captures() == []
    assert not (tmp_path / "x.ply").exists()


def test_writer_enforces_protocol_and_formats(tmp_path):
    w = new_writer(tmp_path / "s")
    with pytest.raises(SessionWriteError, match="holds JPEG content, not PLY"):
        w.add_capture(2, "scan-left", JPEG, device=SCANNER)
    with pytest.raises(SessionWriteError, match="does not look like a PLY"):
        w.add_capture(2, "scan-left", b"solid cube\n", device=SCANNER)
    with pytest.raises(SessionWriteError, match="must end in one of"):
        w.add_capture(2, "photo-left", JPEG, device=PHONE, filename="photo.bmp")
    with pytest.raises(SessionWriteError, match="unknown protocol step"):
        w.add_capture(2, "scan-top", PLY, device=SCANNER)
    with pytest.raises(SessionWriteError, match="1..10"):
        w.add_capture(11, "scan-left", PLY, device=SCANNER)
    with pytest.raises(SessionWriteError, match="timezone-aware"):
        w.add_capture(2, "scan-left", PLY, device=SCANNER, timestamp=datetime(2026, 1, 1))
    with pytest.raises(SessionWriteError, match="finite"):
        w.add_capture(2, "scan-left", PLY, device=SCANNER, quality={"q": float("nan")})
    first = w.add_capture(2, "scan-left", PLY, device=SCANNER)
    with pytest.raises(SessionWriteError, match=f"retake_of='{first.id}'"):
        w.add_capture(2, "scan-left", PLY, device=SCANNER)
    w.add_capture(2, "scan-left", PLY, device=SCANNER, retake_of=first.id)
    with pytest.raises(SessionWriteError, match="already replaced"):
        w.add_capture(2, "scan-left", PLY, device=SCANNER, retake_of=first.id)
    for i in range(7):
        w.add_capture(2, "contact-roll", png(), device=SENSOR, sampled=True)
    with pytest.raises(SessionWriteError, match="7 frames are marked sampled"):
        w.mark_step(2, "contact-roll", "done")
    with pytest.raises(SessionWriteError, match="frame 0 is already recorded"):
        w.add_capture(2, "contact-roll", png(), device=SENSOR, frame_index=0)
    w.add_capture(2, "contact-roll", png(), device=SENSOR, sampled=True)
    with pytest.raises(SessionWriteError, match="9 frames sampled"):
        w.add_capture(2, "contact-roll", png(), device=SENSOR, sampled=True)
    w.mark_step(2, "contact-roll", StepStatus.DONE)
    w.finish()
    with pytest.raises(SessionWriteError, match="closed"):
        w.add_capture(2, "photo-left", JPEG, device=PHONE)
    read_session(tmp_path / "s")


# -- corruption: the reader rejects what it can't trust ------------------------------------

def test_missing_file_is_rejected_naming_it(tmp_path):
    acked = make_session(tmp_path / "s")
    (tmp_path / "s" / acked[4].path).unlink()
    with pytest.raises(SessionIntegrityError, match=f"file {acked[4].path} is listed"):
        read_session(tmp_path / "s")
    with pytest.raises(SessionIntegrityError, match="missing"):
        read_session(tmp_path / "s", verify=False)


def test_one_changed_byte_is_rejected_with_both_hashes(tmp_path):
    acked = make_session(tmp_path / "s")
    target = tmp_path / "s" / acked[7].path
    raw = bytearray(target.read_bytes())
    raw[-1] ^= 0x01
    target.write_bytes(bytes(raw))
    with pytest.raises(SessionIntegrityError) as info:
        read_session(tmp_path / "s")
    msg = str(info.value)
    assert acked[7].path in msg and acked[7].sha256 in msg
    assert f"actual {core.capture.sha256_bytes(bytes(raw))}" in msg
    read_session(tmp_path / "s", verify=False)  # same size: only hashing can see it


def test_changed_truth_file_is_rejected(tmp_path):
    make_session(tmp_path / "s")
    (tmp_path / "s" / "truth" / "poses.json").write_text("{}")
    with pytest.raises(SessionIntegrityError, match="truth/poses.json"):
        read_session(tmp_path / "s")


@pytest.mark.parametrize("version", [0, 2, "1", None, True, 1.0])
def test_unknown_format_version_is_rejected(tmp_path, version):
    make_session(tmp_path / "s")
    data = load(tmp_path / "s")
    data["format_version"] = version
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="reads version 1") as info:
        read_session(tmp_path / "s")
    assert "session.json" in str(info.value)


def test_bad_json_and_wrong_format_name_are_rejected(tmp_path):
    make_session(tmp_path / "s")
    path = tmp_path / "s" / MANIFEST_NAME
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(SessionFormatError, match=r"session\.json: not valid JSON"):
        read_session(tmp_path / "s")
    path.write_bytes(b"\xff\xfe garbage")
    with pytest.raises(SessionFormatError, match="not UTF-8"):
        read_session(tmp_path / "s")
    data = json.loads(good)
    data["format"] = "some-other-format"
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="'format' is 'some-other-format'"):
        read_session(tmp_path / "s")
    path.unlink()
    with pytest.raises(SessionFormatError, match="missing"):
        read_session(tmp_path / "s")


@pytest.mark.parametrize("evil", ["../x.ply", "fingers/02-right-index/../../x.ply",
                                  "/etc/passwd.ply", "fingers/02-right-index\\..\\x.ply",
                                  "fingers/07-left-index/scan-left.ply", "scan-left.ply"])
def test_path_traversal_in_manifest_is_rejected(tmp_path, evil):
    make_session(tmp_path / "s")
    (tmp_path / "x.ply").write_bytes(PLY)
    data = load(tmp_path / "s")
    data["fingers"][0]["steps"][0]["captures"][0]["file"] = evil
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="file"):
        read_session(tmp_path / "s", verify=False)


def test_truth_path_traversal_is_rejected(tmp_path):
    make_session(tmp_path / "s")
    data = load(tmp_path / "s")
    data["truth"]["files"]["truth/../session.json"] = "0" * 64
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="truth"):
        read_session(tmp_path / "s")


def test_missing_field_names_the_field_and_the_step(tmp_path):
    make_session(tmp_path / "s")
    data = load(tmp_path / "s")
    del data["fingers"][0]["steps"][2]["captures"][0]["sha256"]
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError,
                       match=r"finger 02 \(right index\), step 'photo-frontal'.*'sha256'"):
        read_session(tmp_path / "s")
    data = load(tmp_path / "s")
    del data["subject"]
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="'subject'"):
        read_session(tmp_path / "s")


def test_done_contact_step_needs_exactly_eight_sampled_frames(tmp_path):
    make_session(tmp_path / "s")
    data = load(tmp_path / "s")
    roll = data["fingers"][0]["steps"][5]
    next(c for c in roll["captures"] if c["sampled"])["sampled"] = False
    dump(tmp_path / "s", data)
    with pytest.raises(SessionFormatError, match="contact-roll.*7 frames are marked sampled"):
        read_session(tmp_path / "s")
    roll["status"] = "pending"
    dump(tmp_path / "s", data)
    read_session(tmp_path / "s")


def test_symlink_leading_outside_is_rejected(tmp_path):
    acked = make_session(tmp_path / "s")
    outside = tmp_path / "outside.jpg"
    target = tmp_path / "s" / acked[3].path
    outside.write_bytes(target.read_bytes())
    target.unlink()
    target.symlink_to(outside)
    with pytest.raises(SessionIntegrityError, match="outside the session"):
        read_session(tmp_path / "s")


def test_verify_session_reports_every_problem(tmp_path):
    acked = make_session(tmp_path / "s")
    assert verify_session(tmp_path / "s") == []
    (tmp_path / "s" / acked[0].path).unlink()
    (tmp_path / "s" / acked[2].path).write_bytes(PLY + b"extra\n")
    (tmp_path / "s" / acked[3].path).write_bytes(JPEG[:-1] + b"?")
    (tmp_path / "s" / "fingers" / "stray.png").write_bytes(png())
    problems = verify_session(tmp_path / "s")
    kinds = {(p.kind, p.file) for p in problems}
    assert kinds == {("missing", acked[0].path), ("size", acked[2].path),
                     ("hash", acked[3].path), ("unlisted", "fingers/stray.png")}
    assert [p.severity for p in problems if p.kind == "unlisted"] == ["warning"]
    with pytest.raises(SessionIntegrityError, match="and 2 more problems"):
        read_session(tmp_path / "s")
    (tmp_path / "s" / MANIFEST_NAME).write_text("{")
    assert [p.kind for p in verify_session(tmp_path / "s")] == ["format"]


# -- determinism and crash safety ----------------------------------------------------------

def test_same_inputs_give_byte_identical_sessions(tmp_path):
    for name in ("a", "b"):
        make_session(tmp_path / name)

    def tree(root: Path) -> dict:
        return {p.relative_to(root).as_posix(): p.read_bytes()
                for p in sorted(root.rglob("*")) if p.is_file()}

    assert tree(tmp_path / "a") == tree(tmp_path / "b")
    raw = (tmp_path / "a" / MANIFEST_NAME).read_bytes()
    manifest = SessionManifest.from_json(raw)
    assert manifest.to_json() == raw
    assert raw.endswith(b"\n") and b'"format": "fpstation-session"' in raw
    assert b'"finished": "2026-03-01T09:' in raw


def test_exception_while_writing_payload_leaves_no_file_and_a_good_manifest(tmp_path,
                                                                           monkeypatch):
    w = new_writer(tmp_path / "s")
    kept = w.add_capture(2, "scan-left", PLY, device=SCANNER)
    real_fsync = os.fsync

    def power_cut(fd):
        raise RuntimeError("power cut")

    monkeypatch.setattr(core.atomic.os, "fsync", power_cut)
    with pytest.raises(RuntimeError, match="power cut"):
        w.add_capture(2, "scan-right", PLY, device=SCANNER)
    monkeypatch.setattr(core.atomic.os, "fsync", real_fsync)
    assert not (tmp_path / "s" / "fingers" / "02-right-index" / "scan-right.ply").exists()
    assert read_session(tmp_path / "s").captures() == [kept]
    later = w.add_capture(2, "scan-right", PLY, device=SCANNER)  # the writer is still usable
    assert read_session(tmp_path / "s").captures() == [kept, later]


def test_exception_while_rewriting_manifest_rolls_back(tmp_path, monkeypatch):
    w = new_writer(tmp_path / "s")
    kept = w.add_capture(2, "scan-left", PLY, device=SCANNER)
    real = core.session.atomic_write_bytes

    def failing(path, data):
        if Path(path).name == MANIFEST_NAME:
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(core.session, "atomic_write_bytes", failing)
    with pytest.raises(SessionWriteError, match="No space left"):
        w.add_capture(2, "scan-right", PLY, device=SCANNER)
    monkeypatch.setattr(core.session, "atomic_write_bytes", real)
    assert read_session(tmp_path / "s").captures() == [kept]
    assert [p.kind for p in verify_session(tmp_path / "s")] == ["unlisted"]
    w.add_capture(2, "scan-right", PLY, device=SCANNER)
    w.finish()
    assert len(read_session(tmp_path / "s").captures()) == 2
    assert verify_session(tmp_path / "s") == []


_CRASHER = r"""
import os, sys
from datetime import datetime, timezone
sys.path.insert(0, {repo!r})
import core.atomic
import core.capture
import core.session
from core.capture import DeviceIdentity
from core.session import SessionWriter
calls = [0]
real = os.fsync
def fsync(fd):
    calls[0] += 1
    if calls[0] == {crash_at}:
        os._exit(17)          # the process dies between write and rename
    real(fd)
core.atomic.os.fsync = fsync
t = datetime(2026, 1, 1, tzinfo=timezone.utc)
w = SessionWriter({folder!r}, session_id="s", station_id="b", software_version="0",
                  operator="o", subject_pseudonym="p", started=t, clock=lambda: t)
dev = DeviceIdentity("ftir")
png = bytes.fromhex("89504e470d0a1a0a") + b"fake frame body"
for i in range(10):
    w.add_capture(4, "contact-roll", png + bytes([i]), device=dev, sampled=i < 8)
"""


@pytest.mark.parametrize("crash_at", [1, 2, 3, 5, 8, 13, 21, 34])
def test_hard_crash_leaves_a_manifest_listing_only_complete_files(tmp_path, crash_at):
    folder = tmp_path / "s"
    code = _CRASHER.format(repo=str(REPO), folder=str(folder), crash_at=crash_at)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == 17, proc.stderr.decode()
    if not (folder / MANIFEST_NAME).exists():   # died before the first manifest: nothing acked
        assert not list(folder.rglob("*.png"))
        new_writer(folder).finish()             # and the folder can be used again
        return
    session = read_session(folder)      # parses, and every listed file is whole
    listed = {c.path for c in session.captures()}
    on_disk = {p.relative_to(folder).as_posix() for p in folder.rglob("*.png")}
    assert listed <= on_disk
    assert len(on_disk - listed) <= 1   # at most the capture being written when it died
    assert not any(p.name.endswith(".png") and p.stat().st_size == 0 for p in folder.rglob("*"))


def test_batch_writes_the_manifest_once_and_on_error(tmp_path):
    w = new_writer(tmp_path / "s")
    before = (tmp_path / "s" / MANIFEST_NAME).read_bytes()
    with pytest.raises(KeyError):
        with w.batch():
            a = w.add_capture(5, "contact-roll", png(), device=SENSOR)
            assert (tmp_path / "s" / MANIFEST_NAME).read_bytes() == before
            raise KeyError("operator aborted")
    assert read_session(tmp_path / "s").captures() == [a]


def test_context_manager_leaves_session_unfinished_on_error(tmp_path):
    with pytest.raises(ValueError):
        with new_writer(tmp_path / "s") as w:
            w.add_capture(2, "scan-left", PLY, device=SCANNER)
            raise ValueError("device unplugged")
    session = read_session(tmp_path / "s")
    assert session.manifest.finished is None and len(session.captures()) == 1


# -- property tests ------------------------------------------------------------------------

names = st.text(st.characters(min_codepoint=32, max_codepoint=0x2FF), min_size=1, max_size=12)
qualities = st.dictionaries(names, st.floats(allow_nan=False, allow_infinity=False, width=64)
                            | st.integers(-10**6, 10**6), max_size=4)
metas = st.dictionaries(names, st.none() | st.booleans() | st.integers(-99, 99) | names
                        | st.lists(st.integers(0, 9), max_size=3), max_size=3)
plans = st.lists(st.tuples(st.sampled_from(range(1, 11)), st.sampled_from(STEP_NAMES[:5]),
                           qualities, metas, st.booleans()),
                 min_size=0, max_size=8)


rolls = st.dictionaries(st.sampled_from(range(1, 11)),
                        st.tuples(st.integers(1, 12), st.booleans(), qualities), max_size=2)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plans, st.sets(st.sampled_from(range(1, 11)), max_size=3), st.integers(0, 10**6), rolls)
def test_property_written_manifest_reads_back_equal(plan, declared, micro, roll_plan):
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "s"
        acked = []
        with new_writer(folder, fingers=sorted(declared)) as w:
            for pos, step, quality, meta, skip in plan:
                if skip:
                    w.mark_step(pos, step, "skipped")
                    continue
                data = PLY if step.startswith("scan") else JPEG
                device = SCANNER if step.startswith("scan") else PHONE
                current = [c for c in w.manifest.finger(pos).step(step).current] \
                    if pos in {f.position for f in w.manifest.fingers} else []
                acked.append(w.add_capture(
                    pos, step, data, device=device, quality=quality, meta=meta,
                    timestamp=T0 + timedelta(microseconds=micro),
                    retake_of=current[0].id if current else None))
            for pos, (frames, done, quality) in roll_plan.items():
                chosen = set(sample_indices(frames)) if frames >= 8 else set()
                with w.batch():
                    for i in range(frames):
                        acked.append(w.add_capture(pos, "contact-roll", png(i), device=SENSOR,
                                                   sampled=i in chosen, quality=quality))
                if done and chosen:
                    w.mark_step(pos, "contact-roll", "done")
            written = w.manifest
        session = read_session(folder)
        assert session.captures(include_retaken=True) == sorted(
            acked, key=lambda c: (c.position, STEP_NAMES.index(c.step)))
        assert session.manifest.fingers == written.fingers
        assert {f.position for f in session.fingers} == \
            set(declared) | {p for p, *_ in plan} | set(roll_plan)
        for pos, (frames, done, _) in roll_plan.items():
            assert len(session.sampled_frames(pos)) == (8 if frames >= 8 else 0)
            assert session.finger(pos).step("contact-roll").status == \
                (StepStatus.DONE if done and frames >= 8 else StepStatus.PENDING)
        raw = (folder / MANIFEST_NAME).read_bytes()
        assert SessionManifest.from_json(raw).to_json() == raw


def _valid_manifest_dict() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        make_session(Path(tmp) / "s")
        return load(Path(tmp) / "s")


_VALID = None


def valid_manifest() -> dict:
    global _VALID
    if _VALID is None:
        _VALID = _valid_manifest_dict()
    return copy.deepcopy(_VALID)


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=5)
                           | st.floats(allow_nan=False),
                           lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=5), inner, max_size=3),
                           max_leaves=6)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_property_parser_raises_only_session_format_errors(data):
    manifest = valid_manifest()
    paths = [p for p in _paths(manifest) if p]
    target = data.draw(st.sampled_from(paths))
    parent = manifest
    for key in target[:-1]:
        parent = parent[key]
    if data.draw(st.booleans()):
        parent[target[-1]] = data.draw(json_values)
    elif isinstance(parent, dict):
        del parent[target[-1]]
    else:
        parent.pop(target[-1])
    try:
        parsed = SessionManifest.from_dict(manifest)
    except SessionFormatError as exc:
        assert "session.json" in str(exc)
    else:
        assert SessionManifest.from_json(parsed.to_json()) == parsed


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=64))
def test_property_garbage_bytes_are_a_format_error(raw):
    with pytest.raises(SessionFormatError):
        SessionManifest.from_json(raw)


def test_example_manifest_in_the_format_doc_is_valid():
    text = (REPO / "docs" / "formats" / "session.md").read_text("utf-8")
    block = text.split("```json\n", 1)[1].split("\n```", 1)[0]
    manifest = SessionManifest.from_json(block.encode("utf-8"), source="docs/formats/session.md")
    assert manifest.to_json() == (block + "\n").encode("utf-8")
    assert manifest.finger(2).step("scan-left").current[0].retake_of == "02-scan-left-1"
