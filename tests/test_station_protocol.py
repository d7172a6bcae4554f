"""The capture protocol state machine: ISO order, the six steps, retakes, skips with reasons,
going back, and resume from the manifest the real session writer (through the recording tap)
wrote; a property test checks that a resumed protocol always equals the live one."""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from core.capture import CaptureModality
from core.session import StepStatus, read_session, verify_session
from drivers.record import Recorder, RecordingError
from station.protocol import ISO_ORDER, Protocol, ProtocolError, StepKey

from station_fakes import FakeContact, FakePhone, FakeScanner, writer

STEPS = ("scan-left", "scan-right", "photo-frontal", "photo-left", "photo-right",
         "contact-roll")


class Bench:
    """A session writer, the recording tap and three fake devices, driven like the controller."""

    def __init__(self, folder, fingers=None, *, resume=False, frames=10):
        self.writer = writer(folder, resume=resume, **({} if resume else {"fingers": fingers}))
        self.recorder = Recorder(self.writer)
        self.scanner = self.recorder.wrap(FakeScanner()).open()
        self.phone = self.recorder.wrap(FakePhone()).open()
        self.contact = self.recorder.wrap(FakeContact()).open()
        self.frames = frames

    def capture(self, protocol: Protocol, frames: int | None = None):
        """Capture the protocol's request through the tap and acknowledge it; returns captures."""
        req = protocol.request()
        with self.recorder.target(req.position, req.step, retake_of=req.retake_of):
            before = len(self.recorder.recorded)
            if req.modality == CaptureModality.SCAN_3D:
                self.scanner.capture(5)
            elif req.modality == CaptureModality.PHOTO:
                self.phone.wait_photo(5)
            else:
                self.contact.capture_sequence(frames or self.frames, 5)
        caps = self.recorder.recorded[before:]
        protocol.acknowledge(caps)
        return caps

    def skip(self, protocol: Protocol, reason: str):
        key = protocol.cursor
        self.writer.mark_step(key.position, key.step, "skipped", reason=reason)
        protocol.skip(reason)

    def resumed(self) -> Protocol:
        return Protocol.from_manifest(self.writer.manifest)


def test_fingers_default_to_all_ten_in_iso_order_and_subsets_are_sorted():
    p = Protocol("P-1")
    assert p.fingers == tuple(range(1, 11)) == tuple(int(f) for f in ISO_ORDER)
    assert p.steps[:6] == tuple(StepKey(1, s) for s in STEPS)
    assert len(p.steps) == 60 and p.cursor == StepKey(1, "scan-left")
    assert Protocol("P-1", [7, 2]).fingers == (2, 7)
    for bad in ([0], [11], [2, 2], [], ["2"], [True]):
        with pytest.raises(ProtocolError):
            Protocol("P-1", bad)
    with pytest.raises(ProtocolError, match="pseudonym"):
        Protocol(" ")


def test_one_finger_walks_the_six_steps_and_every_capture_is_on_disk_first(tmp_path):
    bench = Bench(tmp_path / "s", [2])
    p = Protocol("P-1", [2])
    seen = []
    while p.request() is not None:
        req = p.request()
        assert req.retake_of is None and req.attempt == 1
        assert "index" in req.instruction.operator and req.instruction.subject
        seen.append(req.step)
        caps = bench.capture(p)
        # acknowledged means listed in the manifest on disk, with the file's hash
        on_disk = read_session(tmp_path / "s", verify=True)
        assert {c.id for c in caps} <= {c.id for c in on_disk.captures(2, req.step)}
    assert seen == list(STEPS)
    assert p.complete and p.cursor is None and p.finger_complete(2)
    snap = p.snapshot()
    assert snap.done == 6 and snap.skipped == 0 and snap.complete
    assert len(snap.step(2, "contact-roll").captures) == 10
    assert bench.writer.manifest.finger(2).steps[5].status == StepStatus.DONE


def test_acknowledge_refuses_captures_the_protocol_did_not_ask_for(tmp_path):
    bench = Bench(tmp_path / "s", [2, 3])
    p = Protocol("P-1", [2, 3])
    other = Protocol("P-1", [2, 3])
    caps = bench.capture(p)                     # finger 2 scan-left
    p.go_to(2, "scan-left")
    with pytest.raises(ProtocolError, match="already acknowledged"):
        p.acknowledge(caps)
    p.go_to(2, "scan-right")
    with pytest.raises(ProtocolError, match="is for finger 2 'scan-left'"):
        p.acknowledge(caps)
    with pytest.raises(ProtocolError, match="SessionCapture"):
        p.acknowledge([object()])
    other.go_to(2, "scan-left")
    other.acknowledge(caps)
    # a second first capture of a done step is not a retake: refused
    with bench.recorder.target(2, "scan-left", retake_of=caps[0].id):
        bench.scanner.capture(5)
    retake = bench.recorder.recorded[-1]
    other.go_to(2, "scan-left")
    other.acknowledge(retake)
    assert other.captures_in_use(2, "scan-left")[0].id == retake.id


def test_retake_replaces_the_last_capture_and_returns_to_where_the_operator_was(tmp_path):
    bench = Bench(tmp_path / "s", [2])
    p = Protocol("P-1", [2])
    first = bench.capture(p)[0]                  # scan-left
    bench.capture(p)                             # scan-right
    assert p.cursor == StepKey(2, "photo-frontal")
    req = p.retake()                             # the last acknowledged: scan-right
    assert req.step == "scan-right" and req.is_retake and req.attempt == 2
    assert "again" in req.instruction.operator
    bench.capture(p)
    assert p.cursor == StepKey(2, "photo-frontal")
    req = p.retake(2, "scan-left")
    assert req.retake_of == first.id
    caps = bench.capture(p)
    assert caps[0].retake_of == first.id
    req = p.retake(2, "scan-left")               # a retake of the retake: a chain
    assert req.retake_of == caps[0].id and req.attempt == 3
    with pytest.raises(ProtocolError, match="no capture to retake"):
        p.retake(2, "photo-left")
    assert Protocol("P-1", [2]).request().retake_of is None
    with pytest.raises(ProtocolError, match="nothing was captured"):
        Protocol("P-1", [2]).retake()


def test_back_and_forward_move_the_cursor_and_capturing_behind_is_a_retake(tmp_path):
    bench = Bench(tmp_path / "s", [1, 2])
    p = Protocol("P-1", [1, 2])
    for _ in range(6):
        bench.capture(p)
    assert p.cursor == StepKey(2, "scan-left")
    assert p.back() == StepKey(1, "contact-roll")
    req = p.request()
    assert req.is_retake and req.modality == CaptureModality.CONTACT_FRAME
    bench.capture(p)                                   # roll again: replaces all ten frames
    roll = p.snapshot().step(1, "contact-roll")
    assert roll.status == StepStatus.DONE and roll.attempts == 2 and len(roll.captures) == 10
    assert bench.resumed().snapshot().steps == p.snapshot().steps
    assert p.cursor == StepKey(2, "scan-left")
    assert p.forward() == StepKey(2, "scan-right")
    p.go_to(1, "scan-left")
    with pytest.raises(ProtocolError, match="first step"):
        p.back()
    with pytest.raises(ProtocolError, match="not in this protocol"):
        p.go_to(3, "scan-left")
    session = read_session(tmp_path / "s", verify=True)
    assert len(session.sampled_frames(1)) == 8
    assert len(session.captures(1, "contact-roll", include_retaken=True)) == 20


def test_skip_needs_a_reason_is_recorded_and_a_done_step_cannot_be_skipped(tmp_path):
    bench = Bench(tmp_path / "s", [6])
    p = Protocol("P-1", [6])
    with pytest.raises(ProtocolError, match="reason"):
        p.skip("  ")
    bench.skip(p, "scanner out of order")
    assert p.status(6, "scan-left") == StepStatus.SKIPPED
    assert p.cursor == StepKey(6, "scan-right")
    bench.capture(p)
    p.go_to(6, "scan-right")
    with pytest.raises(ProtocolError, match="retake it instead"):
        p.skip("no")
    p.go_to(6, "photo-frontal")
    for _ in range(3):
        bench.skip(p, "phone battery empty")
    bench.capture(p)
    assert p.complete
    snap = p.snapshot()
    assert snap.skipped == 4 and snap.step(6, "scan-left").reason == "scanner out of order"
    manifest = read_session(tmp_path / "s").manifest
    steps = {s.name: s for s in manifest.finger(6).steps}
    assert steps["photo-left"].status == StepStatus.SKIPPED
    assert steps["photo-left"].reason == "phone battery empty"
    assert steps["scan-right"].reason is None
    # capturing a skipped step later clears the skip and its reason
    p.go_to(6, "scan-left")
    bench.capture(p)
    assert p.snapshot().step(6, "scan-left").reason is None
    assert bench.resumed().snapshot().step(6, "scan-left").status == StepStatus.DONE


def test_a_short_roll_leaves_the_step_pending_and_the_next_roll_replaces_it(tmp_path):
    bench = Bench(tmp_path / "s", [2])
    p = Protocol("P-1", [2])
    for _ in range(5):
        bench.capture(p)
    bench.capture(p, frames=5)                   # too few frames: none sampled
    assert p.status(2, "contact-roll") == StepStatus.PENDING
    assert p.cursor == StepKey(2, "contact-roll") and p.request().is_retake
    bench.capture(p, frames=12)
    assert p.complete
    session = read_session(tmp_path / "s", verify=True)
    assert [c.frame_index for c in session.sampled_frames(2)] == [0, 2, 3, 5, 6, 8, 9, 11]


def test_resume_after_an_interrupted_session_starts_at_the_first_open_step(tmp_path):
    bench = Bench(tmp_path / "s", [2, 7])
    p = Protocol("P-1", [2, 7])
    for _ in range(6):
        bench.capture(p)
    bench.skip(p, "finger bandaged")
    bench.capture(p)
    bench.writer.close()                          # the station stops without finishing
    assert verify_session(tmp_path / "s") == []
    again = Bench(tmp_path / "s", resume=True)
    q = Protocol.from_manifest(read_session(tmp_path / "s").manifest)
    assert q.snapshot() == p.snapshot()
    assert q.cursor == StepKey(7, "photo-frontal")
    assert q.last_acknowledged == StepKey(7, "scan-right")
    while q.request() is not None:
        again.capture(q)
    again.writer.finish()
    done = read_session(tmp_path / "s", verify=True)
    assert done.manifest.finished is not None
    assert {s.status for f in done.fingers for s in f.steps} == {StepStatus.DONE,
                                                                 StepStatus.SKIPPED}


def test_resume_declares_fingers_of_the_manifest_and_may_add_more(tmp_path):
    bench = Bench(tmp_path / "s", [3])
    p = Protocol.from_manifest(bench.writer.manifest, fingers=[5])
    assert p.fingers == (3, 5) and p.cursor == StepKey(3, "scan-left")


OPS = st.lists(st.sampled_from(["capture", "capture", "capture", "skip", "back", "forward",
                                "retake", "short-roll"]), min_size=1, max_size=25)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=OPS)
@example(ops=["capture"] * 6 + ["back", "short-roll"])
def test_a_resumed_protocol_always_equals_the_live_one(tmp_path_factory, ops):
    """Any sequence of captures, retakes, skips and moves: the manifest alone rebuilds the same
    steps, statuses, captures in use, reasons and attempts; the requests stay consistent."""
    bench = Bench(tmp_path_factory.mktemp("prop") / "s", [1, 2])
    p = Protocol("P-1", [1, 2])
    for op in ops:
        req = p.request()
        if op in ("capture", "short-roll") and req is not None:
            short = op == "short-roll" and req.modality == CaptureModality.CONTACT_FRAME
            in_use = p.snapshot().step(req.position, req.step).captures
            if short and len(in_use) > 4:
                # a shorter roll would leave frames of the recorded one in use: the tap refuses
                # it and records nothing (found by this test on CI: capture x6, back, short-roll)
                recorded = len(bench.recorder.recorded)
                with pytest.raises(RecordingError, match="roll again with at least"):
                    bench.capture(p, frames=4)
                assert len(bench.recorder.recorded) == recorded
            else:
                bench.capture(p, frames=4 if short else None)
        elif op == "skip" and req is not None and \
                p.status(req.position, req.step) != StepStatus.DONE:
            bench.skip(p, "property test")
        elif op == "back" and p.cursor != StepKey(1, "scan-left"):
            p.back()
        elif op == "forward" and p.cursor is not None:
            p.forward()
        elif op == "retake" and p.last_acknowledged is not None:
            p.retake()
        live, resumed = p.snapshot(), bench.resumed().snapshot()
        assert live.steps == resumed.steps
        assert live.cursor is not None or live.complete
        if live.request is not None:
            in_use = live.step(live.request.position, live.request.step).captures
            assert (live.request.retake_of is None) == (not in_use)
            assert live.request.retake_of is None or live.request.retake_of in in_use
    assert verify_session(bench.writer.folder) == []
