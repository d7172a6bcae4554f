"""Replay and record: the committed phantom fixture replays with the recorded sha256, and a
session recorded through the tap (from the emulator, or from a replay) replays identically."""
from __future__ import annotations

import shutil
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from core.capture import CaptureModality, sha256_bytes
from core.session import SessionWriter, read_session
from drivers.base import DeviceState
from drivers.errors import DeviceTimeoutError, DeviceUnavailableError, DeviceURLError
from drivers.record import Recorder, RecordingError, record
from drivers.registry import make_device, open_device
from drivers.replay import Pacer, ReplayExhaustedError

from test_drivers_contract import FIXTURE, no_leaked_fds  # noqa: F401 (autouse fd guard)


def _shas(session, modality):
    caps = sorted(session.captures(modality=modality, include_retaken=True),
                  key=lambda c: c.timestamp)
    return [c.sha256 for c in caps]


def _writer(folder, sid="replayed"):
    return SessionWriter(folder, session_id=sid, station_id="test", software_version="test",
                         operator="op", subject_pseudonym="p1")


def test_fixture_replays_with_the_recorded_hashes():
    session = read_session(FIXTURE)
    with open_device(f"replay://{FIXTURE}?device=scanner") as scanner:
        scans = [scanner.capture(5) for _ in range(2)]
        with pytest.raises(ReplayExhaustedError):
            scanner.capture(5)
        assert scanner.state == DeviceState.READY
    assert [sha256_bytes(r.data) for r in scans] == _shas(session, CaptureModality.SCAN_3D)
    recorded = session.captures(step="scan-left")[0]
    assert scans[0].device == recorded.device and scans[0].timestamp == recorded.timestamp
    assert scans[0].quality == recorded.quality

    with open_device(f"replay://{FIXTURE}?device=contact") as sensor:
        seq = sensor.capture_sequence(100, 5)
    assert [sha256_bytes(f.png()) for f in seq.frames] == _shas(session,
                                                                CaptureModality.CONTACT_FRAME)
    assert [f.index for f in seq.frames] == list(range(len(seq.frames)))

    with open_device(f"replay://{FIXTURE}?device=phone") as phone:
        photos = [phone.wait_photo(5) for _ in range(3)]
    assert [sha256_bytes(p.data) for p in photos] == _shas(session, CaptureModality.PHOTO)
    assert [p.filename for p in photos] == ["photo-frontal.jpg", "photo-left.jpg",
                                            "photo-right.jpg"]
    assert {p.content_type for p in photos} == {"image/jpeg"}


def test_fixture_replayed_through_the_tap_records_the_same_session(tmp_path):
    """replay -> recording tap -> new session: same files, same hashes, steps done."""
    writer = _writer(tmp_path / "copy")
    recorder = Recorder(writer)
    session = read_session(FIXTURE)
    position = session.manifest.fingers[0].position
    scanner = recorder.wrap(make_device(f"replay://{FIXTURE}?device=scanner"))
    sensor = recorder.wrap(make_device(f"replay://{FIXTURE}?device=contact"))
    phone = recorder.wrap(make_device(f"replay://{FIXTURE}?device=phone"))
    with scanner, sensor, phone:
        for step in ("scan-left", "scan-right"):
            with recorder.target(position, step):
                scanner.capture(5)
        for step in ("photo-frontal", "photo-left", "photo-right"):
            with recorder.target(position, step):
                phone.wait_photo(5)
        with recorder.target(position, "contact-roll"):
            seq = sensor.capture_sequence(100, 5)
        with pytest.raises(RecordingError, match="without a target"):
            scanner.capture(5)
    writer.finish()
    copy = read_session(tmp_path / "copy")
    for modality in CaptureModality:
        assert _shas(copy, modality) == _shas(session, modality)
    assert [c.path for c in copy.sampled_frames(position)] == \
        [c.path for c in session.sampled_frames(position)]
    assert {s.status.value for f in copy.manifest.fingers for s in f.steps} == {"done"}
    assert len(seq.meta["capture_id"]) == len(seq.frames)


def test_emulator_session_recorded_through_the_tap_replays_identically(tmp_path):
    writer = _writer(tmp_path / "emu", "from-emulator")
    device, recorder = record(make_device("emu://scanner?seed=4&spacing_mm=0.3"), writer)
    served = []
    with device:
        for position in (2, 7):
            for step in ("scan-left", "scan-right"):
                with recorder.target(position, step):
                    r = device.capture(10)
                served.append(sha256_bytes(r.data))
    writer.finish()
    assert [c.sha256 for c in recorder.recorded] == served
    with open_device(f"replay://{tmp_path / 'emu'}?device=scanner") as replay:
        assert replay.describe().serial == "EMU-SL-0004"
        replayed = [sha256_bytes(replay.capture(5).data) for _ in range(4)]
    assert replayed == served
    with open_device(f"replay://{tmp_path / 'emu'}?device=scanner&position=7") as replay:
        assert [sha256_bytes(replay.capture(5).data) for _ in range(2)] == served[2:]
        assert replay.remaining == 0


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.slept: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> bool:
        self.slept.append(round(seconds, 6))
        self.now += seconds
        return False


def test_pacer_real_and_scaled_and_max():
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    stamps = [t0, t0 + timedelta(seconds=15), t0 + timedelta(seconds=40)]
    for speed, expected in ((1.0, [15.0, 25.0]), (2.0, [7.5, 12.5]), (None, [])):
        ft = FakeTime()
        pacer = Pacer(speed, clock=ft.clock, sleep=ft.sleep)
        for s in stamps:
            pacer.wait(s, timeout=60)
        assert ft.slept == expected
    ft = FakeTime()
    pacer = Pacer(1.0, clock=ft.clock, sleep=ft.sleep)
    pacer.wait(stamps[0], 60)
    with pytest.raises(DeviceTimeoutError, match="beyond"):
        pacer.wait(stamps[1], timeout=5)
    assert ft.slept == [5.0]
    pacer.wait(stamps[1], timeout=60)        # due 10 s later
    assert ft.slept == [5.0, 10.0]


def test_replay_at_real_speed_uses_the_injected_clock():
    ft = FakeTime()
    session = read_session(FIXTURE)
    times = [c.timestamp for c in sorted(session.captures(modality="scan-3d"),
                                         key=lambda c: c.timestamp)]
    with open_device(f"replay://{FIXTURE}?device=scanner&speed=real&loop=true",
                     clock=ft.clock, sleep=ft.sleep) as dev:
        dev.capture(60)
        dev.capture(60)
    assert ft.slept == [(times[1] - times[0]).total_seconds()]


def test_replay_urls_and_bad_sessions(tmp_path):
    with pytest.raises(DeviceURLError, match="device=scanner"):
        make_device(f"replay://{FIXTURE}")
    with pytest.raises(DeviceURLError, match="unknown option"):
        make_device(f"replay://{FIXTURE}?device=scanner&sped=max")
    with pytest.raises(DeviceURLError, match="speed"):
        make_device(f"replay://{FIXTURE}?device=scanner&speed=fast")
    with pytest.raises(DeviceUnavailableError, match="not a recorded session|not a folder"):
        open_device(f"replay://{tmp_path}/nothing?device=scanner")
    broken = tmp_path / "broken"
    shutil.copytree(FIXTURE, broken)
    ply = broken / "fingers" / "02-right-index" / "scan-left.ply"
    data = bytearray(ply.read_bytes())
    data[-1] ^= 1
    ply.write_bytes(bytes(data))
    with pytest.raises(DeviceUnavailableError, match="sha256"):
        open_device(f"replay://{broken}?device=scanner")
    with pytest.raises(DeviceUnavailableError, match="no scan-3d captures for finger 5"):
        open_device(f"replay://{FIXTURE}?device=scanner&position=5")


def test_frames_are_encoded_in_order_on_several_threads_with_the_serial_bytes():
    from drivers.base import ContactFrame
    from drivers.record import encode_frames

    rng = np.random.default_rng(5)
    frames = [ContactFrame(i, image=rng.integers(0, 255, (64, 80), dtype=np.uint8))
              for i in range(9)]
    frames.append(ContactFrame(9, data=frames[0].png()))        # arrived as PNG: passed through
    serial = encode_frames(frames, workers=1)
    assert serial == [f.png() for f in frames]
    assert encode_frames(frames, workers=3) == serial
    assert encode_frames([]) == []
