"""The capture controller on the emulated booth (serial pty scanner, injected-USB FTIR sensor,
HID pedal, HTTP phone upload): a complete finger with a retake, a skip with its reason, the
scanner unplugged and restored mid-capture and a refused upload; resume after a stop."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from core.capture import CaptureModality
from core.session import StepStatus, read_session, verify_session
from drivers.base import DeviceState
from drivers.supervise import Backoff
from station.booth import PhantomBooth, simulate_content
from station.capture import (CaptureAcknowledged, CaptureController, CaptureStarted,
                             CaptureWaiting, ControllerBusyError, DeviceChanged, FingerCaptured,
                             StepSkipped, UploadRejected, unfinished_sessions)
from station.protocol import StepKey


@pytest.fixture(scope="module")
def content():
    return simulate_content(7, 2, "small")


def _controller(booth, root, **kwargs):
    c = CaptureController(booth.devices(), station_id="test-booth", operator="pytest",
                          sessions_root=root, roll_frames=10,
                          backoff=Backoff(0.05, 2.0, 0.2), **kwargs)
    c.open_devices()
    for role in ("scanner", "contact", "phone", "trigger"):
        assert c.supervisor(role).wait_ready(15), role
    return c


class Recorder:
    """Collects notifications; on each acknowledgement checks the captures are on disk."""

    def __init__(self, controller):
        self.notes = []
        self.on_disk_at_ack = []
        self.controller = controller

    def __call__(self, note):
        self.notes.append(note)
        if isinstance(note, CaptureAcknowledged):
            manifest = read_session(self.controller.session_folder, verify=True).manifest
            listed = {c.id for c in manifest.all_captures()}
            self.on_disk_at_ack.append(set(note.capture_ids) <= listed)

    def of(self, cls):
        return [n for n in self.notes if isinstance(n, cls)]


def test_a_finger_with_retake_skip_unplug_and_refused_upload(tmp_path, content):
    booth = PhantomBooth(7, [2], "small", scan_s=0.4, prepared={2: content})
    c = _controller(booth, tmp_path)
    rec = Recorder(c)
    c.subscribe(rec)
    try:
        c.start_session("P-0007", [2])
        booth.present(c.protocol.request(), c.phone_url)
        assert c.capture().acknowledged                       # scan-left
        # the operator retakes it (the quality screen's "retake")
        c.retake()
        assert c.protocol.request().is_retake
        booth.present(c.protocol.request(), c.phone_url)
        retake = c.capture()
        assert retake.acknowledged and retake.captures[0].retake_of is not None

        # scan-right: the scanner's cable is pulled while it scans, then comes back
        booth.present(c.protocol.request(), c.phone_url)
        started = threading.Event()
        unsub = c.subscribe(lambda n: isinstance(n, CaptureStarted) and started.set())
        result = {}
        worker = threading.Thread(target=lambda: result.setdefault("o", c.capture()))
        worker.start()
        assert started.wait(10)
        time.sleep(0.1)
        with pytest.raises(ControllerBusyError):
            c.skip("not now")                                # one thing at a time
        booth.unplug("scanner", 0.3)
        worker.join(30)
        unsub()
        assert result["o"].acknowledged, result["o"].message
        events = [n.event for n in rec.of(DeviceChanged) if n.role == "scanner"]
        assert "lost" in events and "restored" in events
        assert any("disconnected, reconnecting" in n.message for n in rec.of(CaptureWaiting))

        # photo-frontal: a refused upload first (not an image), then the real photo
        refused = booth.reject_upload(c.phone_url, "not-image")
        assert refused.status == 415
        booth.present(c.protocol.request(), c.phone_url)
        assert c.capture().acknowledged
        assert [n.status for n in rec.of(UploadRejected)] == [415]

        booth.present(c.protocol.request(), c.phone_url)   # photo-left
        assert c.capture().acknowledged
        c.skip("phone battery empty")                         # photo-right
        booth.present(c.protocol.request(), c.phone_url)   # contact-roll
        roll = c.capture()
        assert roll.acknowledged and len(roll.captures) == 10
        assert roll.quality.modality == "contact-frame" and roll.quality.checks
        assert rec.of(FingerCaptured) and rec.of(FingerCaptured)[0].position == 2
        # the roll retaken after the finger was complete: announced again, to be processed again
        c.retake()
        booth.present(c.protocol.request(), c.phone_url)
        assert c.capture().acknowledged
        assert len(rec.of(FingerCaptured)) == 2
        c.finish_session()
    finally:
        c.close()
    assert all(rec.on_disk_at_ack) and len(rec.on_disk_at_ack) == 7
    session = read_session(tmp_path / rec.of(FingerCaptured)[0].folder.name, verify=True)
    assert verify_session(session.folder) == []
    steps = {s.name: s for s in session.finger(2).steps}
    assert steps["photo-right"].status == StepStatus.SKIPPED
    assert steps["photo-right"].reason == "phone battery empty"
    assert len(steps["scan-left"].captures) == 2 and len(steps["scan-left"].current) == 1
    assert len(steps["contact-roll"].captures) == 20 and len(session.sampled_frames(2)) == 8
    # quality figures are stored with every capture
    scan = steps["scan-right"].current[0]
    assert {"points", "pad_area_mm2", "hole_fraction", "relief_um"} <= set(scan.quality)
    photo = steps["photo-frontal"].current[0]
    assert {"sharpness", "finger_width_fraction", "ridge_contrast"} <= set(photo.quality)
    assert all("contact_area_mm2" in f.quality for f in steps["contact-roll"].current)
    assert {"roll_ridge_clarity"} <= set(session.sampled_frames(2)[0].quality)
    assert [n.key for n in rec.of(StepSkipped)] == [StepKey(2, "photo-right")]
    assert {d.state for d in c.device_states().values()} <= {DeviceState.CLOSED}


def test_a_stopped_session_is_offered_and_resumed_with_every_capture(tmp_path, content):
    booth = PhantomBooth(7, [2], "small", prepared={2: content})
    c = _controller(booth, tmp_path)
    try:
        c.start_session("P-0007", [2])
        for _ in range(3):
            booth.present(c.protocol.request(), c.phone_url)
            assert c.capture().acknowledged
        before = {cap.id: cap.sha256 for cap in read_session(c.session_folder).manifest
                  .all_captures()}
    finally:
        c.close()                                   # stops without finishing
    offered = unfinished_sessions(tmp_path)
    assert len(offered) == 1 and offered[0].next_step == StepKey(2, "photo-left")
    assert offered[0].captures == 3
    booth2 = PhantomBooth(7, [2], "small", prepared={2: content})
    c2 = _controller(booth2, tmp_path)
    notes = []
    c2.subscribe(notes.append)
    try:
        snap = c2.resume_session(offered[0].folder)
        assert snap.cursor == StepKey(2, "photo-left") and snap.done == 3
        while c2.protocol.request() is not None:
            req = c2.protocol.request()
            booth2.present(req, c2.phone_url)
            assert c2.capture().acknowledged, req
        c2.finish_session()
    finally:
        c2.close()
    after = read_session(offered[0].folder, verify=True).manifest
    kept = {cap.id: cap.sha256 for cap in after.all_captures()}
    assert before.items() <= kept.items()
    assert [n.position for n in notes if isinstance(n, FingerCaptured)] == [2]
    assert unfinished_sessions(tmp_path) == []
    modalities = {cap.modality for cap in after.all_captures()}
    assert modalities == set(CaptureModality)


def test_a_failing_quality_check_never_loses_the_capture(tmp_path):
    from station_fakes import FakeScanner

    def broken(target, result):
        raise ValueError("assessment bug")

    c = CaptureController({"scanner": FakeScanner()}, sessions_root=tmp_path, assess=broken)
    try:
        c.open_devices()
        assert c.supervisor("scanner").wait_ready(5)
        c.start_session("P-1", [2])
        outcome = c.capture()
        assert outcome.acknowledged and outcome.needs_retake
        assert any("not measured" in r for r in outcome.quality.reasons)
        assert read_session(c.session_folder).captures(2, "scan-left")
        c.skip("scanner jammed")                                   # scan-right
        outcome = c.capture()                 # photo-frontal: no phone in this station
        assert outcome.kind == "error" and "no phone is configured" in outcome.message
    finally:
        c.close()


def test_only_the_sessions_offered_for_resume_are_hashed(tmp_path, monkeypatch):
    import core.session as session_module
    from station.protocol import Protocol
    from test_station_protocol import Bench

    finished, stopped = Bench(tmp_path / "finished", [2]), Bench(tmp_path / "stopped", [2])
    for bench in (finished, stopped):
        bench.capture(Protocol("P-1", [2]))
    finished.writer.finish()
    stopped.writer.close()
    hashed = []
    real = session_module.sha256_file
    monkeypatch.setattr(session_module, "sha256_file",
                        lambda path, *a, **k: hashed.append(Path(path)) or real(path, *a, **k))
    (offer,) = unfinished_sessions(tmp_path)
    assert offer.folder == tmp_path / "stopped" and offer.captures == 1
    assert hashed and all(tmp_path / "stopped" in p.parents for p in hashed)
    (capture,) = read_session(offer.folder, verify=False).manifest.all_captures()
    path = offer.folder / capture.path
    path.write_bytes(bytes(b ^ 0xFF for b in path.read_bytes()))   # same size, other hash
    assert unfinished_sessions(tmp_path) == []     # a damaged session is still left out
