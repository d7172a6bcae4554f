"""Tests of the FTIR sensor over USB: frame protocol (hypothesis), emulator through pyusb, adapter.

Everything runs through the real pyusb stack (usb.core.find with the emulated backend); the
fault-injection run records acknowledged frames in a session and checks their hashes.
"""
from __future__ import annotations

import errno
import os
import threading
import time
import zlib

import numpy as np
import pytest
import usb.core
import usb.util
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.capture import sha256_bytes
from core.io.image_io import encode_image
from core.session import SessionWriter, read_session
from drivers.base import ContactFrame, DeviceState, RetryResult, SequenceResult
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceStateError,
                            DeviceTimeoutError, DeviceUnavailableError, DeviceURLError,
                            ProtocolError)
from drivers.registry import make_device
from drivers.supervise import Backoff, Supervisor
from drivers.usb_sensor import protocol as P
from drivers.usb_sensor.adapter import UsbContactSensor, detect
from drivers.usb_sensor.emulator import (PID, VID, FtirEmulator, from_url, parse_faults,
                                         phantom_frames, ramp_frames, random_faults)

from test_drivers_contract import ContactSensorContract, no_leaked_fds  # noqa: F401,E402

FUZZ = os.environ.get("FPSTATION_FUZZ") == "1"
#: the machine is shared: slow example generation is load, not a broken strategy
SLOW_OK = [HealthCheck.too_slow]
SMALL = ramp_frames(64, 48, 4)


def small_sensor(faults="", **kw) -> UsbContactSensor:
    """A fast emulated sensor (64x48 ramp frames, no frame pacing)."""
    return from_url(f"emu://contact?frames=ramp&size=64x48&period_ms=0&faults={faults}", **kw)


def intact(frame: ContactFrame, source: np.ndarray) -> bool:
    data = frame.image.tobytes()
    return zlib.crc32(data) == frame.header["payload_crc"] and \
        any(np.array_equal(frame.image, f) for f in source)


# ------------------------------------------------------------------------------ protocol

@given(seq=st.integers(0, 2**32 - 1), w=st.integers(1, 24), h=st.integers(1, 24),
       ts=st.integers(0, 2**64 - 1), data=st.data())
@settings(max_examples=200, deadline=None, suppress_health_check=SLOW_OK)
def test_frame_roundtrip(seq, w, h, ts, data):
    payload = data.draw(st.binary(min_size=w * h, max_size=w * h))
    raw = P.encode_frame(seq, w, h, payload, ts)
    frame = P.decode_frame(raw)
    assert (frame.sequence, frame.header.width, frame.header.height, frame.header.timestamp_us) \
        == (seq, w, h, ts)
    assert frame.payload == payload
    assert frame.pixels().shape == (h, w)


def _mutations():
    good = P.encode_frame(7, 4, 3, bytes(range(12)), 99)
    return st.one_of(
        st.binary(max_size=120),
        st.builds(lambda i, b: good[:i] + bytes([b]) + good[i + 1:],
                  st.integers(0, len(good) - 1), st.integers(0, 255)),
        st.builds(lambda n: good[:n], st.integers(0, len(good))),
        st.builds(lambda junk: P.MAGIC + junk, st.binary(max_size=60)))


def _only_protocol_errors(raw: bytes) -> None:
    for fn in (P.decode_header, P.decode_frame, P.decode_identity, P.decode_exposure):
        try:
            fn(raw)
        except ProtocolError:
            pass


@given(_mutations())
@settings(max_examples=400, deadline=None, suppress_health_check=SLOW_OK)
def test_parsers_raise_only_protocol_error(raw):
    _only_protocol_errors(raw)


def _stream_items():
    frame = st.builds(lambda seq, w, h, b: ("frame", P.encode_frame(seq, w, h, bytes([b]) * (w * h), seq)),
                      st.integers(0, 50), st.integers(1, 9), st.integers(1, 9),
                      st.integers(0, 255))
    junk = st.builds(lambda b: ("junk", b), st.binary(max_size=40) | st.just(P.MAGIC + b"\0" * 40))
    return st.lists(st.one_of(frame, junk), max_size=12)


@given(items=_stream_items(), cuts=st.lists(st.integers(0, 2000), max_size=8))
@settings(max_examples=300, deadline=None, suppress_health_check=SLOW_OK)
def test_reassembler_finds_every_frame_in_any_split(items, cuts):
    stream = b"".join(raw for _, raw in items)
    expected = [raw for kind, raw in items if kind == "frame"]
    r = P.Reassembler()
    events = []
    last = 0
    for cut in sorted(c for c in cuts if c <= len(stream)) + [len(stream)]:
        events += r.feed(stream[last:cut])
        last = cut
    got = [e for e in events if isinstance(e, P.Frame)]
    assert [P.HEADER_SIZE + len(f.payload) for f in got] == [len(x) for x in expected]
    assert [f.payload for f in got] == [x[P.HEADER_SIZE:] for x in expected]
    assert r.buffered < P.HEADER_SIZE + 81 + 4


def _fuzz_reassembler(stream: bytes, chunk: int) -> None:
    r = P.Reassembler(max_payload=1 << 16)
    for i in range(0, len(stream), chunk):
        for event in r.feed(stream[i:i + chunk]):
            if isinstance(event, P.Frame):
                assert zlib.crc32(event.payload) == event.header.payload_crc
    assert r.buffered <= len(stream)


_damaged = st.builds(
    lambda frames, flips, junk: _damage(b"".join(frames), flips) + junk,
    st.lists(st.builds(lambda s, n: P.encode_frame(s, n, 2, bytes(range(n)) * 2, s),
                       st.integers(0, 9), st.integers(1, 20)), max_size=6),
    st.lists(st.tuples(st.integers(0, 10**4), st.integers(1, 255)), max_size=6),
    st.binary(max_size=50))


def _damage(raw: bytes, flips) -> bytes:
    buf = bytearray(raw)
    for pos, x in flips:
        if buf:
            buf[pos % len(buf)] ^= x
    return bytes(buf)


@given(_damaged, st.integers(1, 64))
@settings(max_examples=300, deadline=None, suppress_health_check=SLOW_OK)
def test_reassembler_fuzz_never_raises_and_returns_only_intact_frames(stream, chunk):
    _fuzz_reassembler(stream, chunk)


@pytest.mark.skipif(not FUZZ, reason="long fuzz run: set FPSTATION_FUZZ=1")
@given(_damaged | _mutations(), st.integers(1, 64))
@settings(max_examples=12_000, deadline=None, suppress_health_check=list(HealthCheck))
def test_fuzz_long_run(stream, chunk):
    _fuzz_reassembler(stream, chunk)
    _only_protocol_errors(stream)


def test_dropped_frames_and_restart_are_reported():
    r = P.Reassembler()
    mk = lambda s: P.encode_frame(s, 2, 2, b"abcd", s)  # noqa: E731
    events = r.feed(mk(4) + mk(5) + mk(9) + mk(2))
    kinds = [type(e).__name__ for e in events]
    assert kinds == ["Frame", "Frame", "DroppedFrames", "Frame", "SequenceRestart", "Frame"]
    assert events[2] == P.DroppedFrames(after=5, count=3)
    assert r.stats.dropped == 3 and r.stats.restarts == 1


def test_truncated_transfer_costs_only_that_frame():
    a, b, c = (P.encode_frame(s, 8, 8, bytes([s]) * 64, s) for s in (1, 2, 3))
    r = P.Reassembler()
    events = r.feed(a + b[:30 + P.HEADER_SIZE] + c)  # b cut inside its payload, c right after
    assert [e.sequence for e in events if isinstance(e, P.Frame)] == [1, 3]
    assert [e.sequence for e in events if isinstance(e, P.CorruptFrame)] == [2]
    assert P.DroppedFrames(after=1, count=1) in events
    # chunk by chunk: c's header inside b's announced payload ends b at once (no waiting for
    # payload bytes that will never come)
    r = P.Reassembler()
    r.feed(a + b[:10 + P.HEADER_SIZE])
    assert r.feed(c[:P.HEADER_SIZE]) == [P.CorruptFrame(2, "truncated transfer")]
    assert [e.sequence for e in r.feed(c[P.HEADER_SIZE:]) if isinstance(e, P.Frame)] == [3]


def test_garbage_with_false_magic_is_skipped():
    frame = P.encode_frame(0, 3, 3, b"x" * 9, 0)
    junk = b"\x00FTIR" + b"\xff" * 40 + b"FT"
    events = P.Reassembler().feed(junk + frame)
    assert isinstance(events[0], P.Garbage) and events[0].size == len(junk)
    assert isinstance(events[1], P.Frame)


def test_wrong_geometry_is_corrupt_not_delivered():
    r = P.Reassembler(expected_size=(4, 4))
    events = r.feed(P.encode_frame(0, 2, 8, b"z" * 16, 0))
    assert not [e for e in events if isinstance(e, P.Frame)]
    assert "announced 4x4" in events[0].reason


def test_identity_and_exposure_codecs():
    ident = P.Identity(1, "2.0.7", 640, 640, 500, 20000, "X")
    assert P.decode_identity(P.encode_identity(ident)) == ident
    with pytest.raises(ProtocolError, match="protocol version 9"):
        P.decode_identity(P.encode_identity(P.Identity(9, "1.0.0", 1, 1, 500, 0, "X")))
    with pytest.raises(ProtocolError, match="answered 3 bytes"):
        P.decode_identity(b"abc")
    assert P.decode_exposure(P.encode_exposure(1234)) == 1234
    with pytest.raises(ValueError, match="out of range"):
        P.encode_exposure(10)


def test_fault_script_grammar():
    faults = parse_faults("crc@3,garbage@1:20, unplug@9")
    assert [str(f) for f in faults] == ["garbage@1:20", "crc@3", "unplug@9"]
    with pytest.raises(ValueError, match="unknown fault kind 'melt'"):
        parse_faults("melt@2")
    with pytest.raises(ValueError, match="expected kind@frame"):
        parse_faults("crc")
    assert random_faults(60, seed=3) == random_faults(60, seed=3)
    assert len(parse_faults("random:55", seed=1)) == 55


# ------------------------------------------------------------------------------ emulator via pyusb

def test_emulator_is_a_pyusb_device():
    emu = FtirEmulator(SMALL)
    dev = usb.core.find(idVendor=VID, idProduct=PID, backend=emu)
    assert dev is not None
    assert dev.serial_number == "EMU-FTIR-0" and "FTIR" in dev.product
    dev.set_configuration()
    intf = dev.get_active_configuration()[(0, 0)]
    ep = usb.util.find_descriptor(intf)
    assert ep.bEndpointAddress == 0x81 and usb.util.endpoint_type(ep.bmAttributes) == \
        usb.util.ENDPOINT_TYPE_BULK
    ident = P.decode_identity(dev.ctrl_transfer(0xC0, P.REQ_IDENTIFY, 0, 0, 32))
    assert (ident.width, ident.height, ident.ppi) == (64, 48, 500)
    dev.ctrl_transfer(0x40, P.REQ_START, 0, 0, None)
    raw = dev.read(0x81, 4096, 1000)
    frame = P.decode_frame(bytes(raw))
    assert frame.payload == SMALL[0].tobytes()
    with pytest.raises(usb.core.USBError) as info:
        dev.ctrl_transfer(0x40, 0x7F, 0, 0, None)
    assert info.value.errno == errno.EPIPE
    usb.util.dispose_resources(dev)


def test_emulator_is_deterministic_by_seed():
    def run():
        s = small_sensor("random:30", seed=11)
        with s:
            r = s.capture_sequence(25, timeout=10)
        return [f.header["sequence"] for f in r.frames], s.emulator.log, r.meta

    assert run() == run()


def test_unknown_url_options_raise():
    with pytest.raises(DeviceURLError, match="unknown option"):
        UsbContactSensor("usb://1209:7f01?colour=red")
    with pytest.raises(DeviceURLError, match="VID:PID"):
        UsbContactSensor("usb://sensor")
    with pytest.raises(DeviceURLError, match="unknown fault kind"):
        from_url("emu://contact?faults=melt@1")
    with pytest.raises(DeviceURLError, match="emu://contact"):
        from_url("emu://camera")


# ------------------------------------------------------------------------------ adapter

def test_capture_sequence_and_identity():
    s = small_sensor()
    events = []
    s.subscribe(lambda e: events.append(e.new))
    with s:
        ident = s.describe()
        assert (ident.kind, ident.serial, ident.firmware) == ("contact-sensor", "EMU-FTIR-0", "1.4.2")
        result = s.capture_sequence(10, timeout=5)
        assert isinstance(result, SequenceResult) and len(result) == 10
        assert [f.index for f in result.frames] == list(range(10))
        assert result.meta["sequences"] == list(range(10))
        assert result.meta["dropped"] == 0
        assert all(intact(f, SMALL) for f in result.frames)
        assert s.emulator.log[-1] == "stop"
        live = s.read_frame(timeout=2)
        assert isinstance(live, ContactFrame) and intact(live, SMALL)
        s.stop_streaming()
    assert s.state == DeviceState.CLOSED
    assert DeviceState.READY in events and DeviceState.BUSY in events


def test_frames_play_back_and_forth():
    s = small_sensor()
    with s:
        r = s.capture_sequence(8, timeout=5)
    content = [next(i for i, f in enumerate(SMALL) if np.array_equal(f, fr.image))
               for fr in r.frames]
    assert content == [0, 1, 2, 3, 2, 1, 0, 1]


@pytest.mark.parametrize("faults, lost", [
    ("garbage@2", 0), ("garbage@2:5000", 0), ("crc@3", 1), ("corrupt@3", 1), ("truncate@3", 1),
    ("truncate@3:10", 1), ("drop@3", 1), ("drop@3,drop@4,crc@5", 3), ("slow@2:20", 0),
    ("no_answer@2:60", 0), ("stall@2", 0)])
def test_each_fault_is_survived(faults, lost):
    s = small_sensor(faults)
    with s:
        r = s.capture_sequence(8, timeout=5)
    assert len(r) == 8 and all(intact(f, SMALL) for f in r.frames)
    assert r.meta["dropped"] == lost
    seqs = r.meta["sequences"]
    assert seqs == sorted(seqs) and seqs[-1] == 7 + lost


def test_too_many_lost_frames_is_a_retry_result():
    s = from_url("emu://contact?frames=ramp&size=64x48&period_ms=0&faults=drop@2,drop@3")
    s2 = UsbContactSensor(s.url + "&max_dropped=1", backend=s.emulator)
    with s2:
        result = s2.capture_sequence(5, timeout=5)
    assert isinstance(result, RetryResult) and result.retry
    assert "roll the finger again" in result.message


def test_no_answer_longer_than_timeout_raises_timeout():
    s = small_sensor("no_answer@2:5000")
    with s:
        with pytest.raises(DeviceTimeoutError, match="no complete frame|did not finish"):
            s.capture_sequence(5, timeout=0.3)
        assert s.state == DeviceState.READY
        s.emulator.mute(0)  # the sensor answers again
        assert len(s.capture_sequence(3, timeout=5)) == 3


def test_unplug_is_disconnected_then_reopen():
    s = small_sensor("unplug@3", unplug_polls=2)
    lost = []
    s.subscribe(lambda e: lost.append(e.name))
    with s:
        with pytest.raises(DeviceDisconnectedError, match="disconnected"):
            s.capture_sequence(6, timeout=5)
        assert s.state == DeviceState.LOST
        with pytest.raises(DeviceDisconnectedError):
            s.read_frame(timeout=1)
        attempts = reconnect(s, backoff=(0.0, 0.0, 0.0, 0.0))
        assert attempts == 3  # two enumerations without it, back at the third
        assert s.state == DeviceState.READY and "restored" in lost
        r = s.capture_sequence(4, timeout=5)
        assert r.meta["sequences"] == [0, 1, 2, 3]  # the sensor restarted its count
    assert s.emulator.unplugs == 1 and s.emulator.replugs == 1


def test_open_errors_are_typed_with_hints():
    with pytest.raises(DevicePermissionError) as info:
        small_sensor(permission_denied=True).open()
    text = str(info.value)
    assert "udev" in text and 'ATTRS{idVendor}=="1209"' in text and "7f01" in text
    s = small_sensor()
    s.emulator.unplug()
    s.emulator.config.unplug_polls = 100
    with pytest.raises(DeviceUnavailableError, match="not found on the USB bus"):
        s.open()
    assert s.state == DeviceState.ERROR
    emu = FtirEmulator(SMALL)
    with pytest.raises(DeviceUnavailableError, match="no sensor with serial 'X9'.*EMU-FTIR-0"):
        UsbContactSensor("usb://1209:7f01?serial=X9", backend=emu).open()


@pytest.mark.parametrize("code, cls", [
    (errno.ETIMEDOUT, DeviceTimeoutError), (errno.EACCES, DevicePermissionError),
    (errno.ENODEV, DeviceDisconnectedError), (errno.EIO, DeviceDisconnectedError),
    (errno.EPIPE, ProtocolError), (errno.EOVERFLOW, ProtocolError)])
def test_usb_error_translation(code, cls):
    s = UsbContactSensor("usb://1209:7f01", backend=FtirEmulator(SMALL))
    exc = (usb.core.USBTimeoutError if code == errno.ETIMEDOUT else usb.core.USBError)(
        "text", None, code)
    err = s._translate(exc, opening=False)
    assert isinstance(err, cls)
    if cls is DevicePermissionError:
        assert "udev" in str(err)
    assert isinstance(s._translate(usb.core.USBError("gone", None, errno.ENODEV), opening=True),
                      DeviceUnavailableError)


def test_close_from_another_thread_ends_a_wait():
    s = small_sensor()
    s.open()
    s.read_frame(timeout=5)  # streaming
    s.emulator.mute(float("inf"))  # then it never answers
    outcome = []
    started = threading.Event()

    def wait():
        started.set()
        try:
            s.read_frame(timeout=30)
        except Exception as exc:  # noqa: BLE001 - the outcome is what we check
            outcome.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    started.wait(5)
    while s.state != DeviceState.BUSY and t.is_alive():
        time.sleep(0.001)
    s.close()
    t.join(10)
    assert not t.is_alive()
    assert isinstance(outcome[0], DeviceStateError)
    assert s.state == DeviceState.CLOSED


@pytest.fixture(scope="module")
def libusb_context():
    """libusb's context (its eventfd, timerfd, netlink socket) is a process-wide singleton that
    pyusb keeps: made once here, before the per-test descriptor snapshot."""
    from drivers.usb_sensor.adapter import _default_backend
    return _default_backend()   # libusb-package is a dependency: it must load


def test_real_libusb_without_the_sensor_is_unavailable(libusb_context):
    """The default backend (libusb through libusb-package) loads; the sensor asked for is not
    on the bus: a typed error; detection lists only sensors of the known ids (none on CI)."""
    assert libusb_context is not None, "libusb did not load (libusb-package is a dependency)"
    with pytest.raises(DeviceUnavailableError, match="serial=none|none"):
        UsbContactSensor("usb://1209:7f01?serial=none").open()
    from drivers.usb_sensor.adapter import KNOWN_IDS
    known = {f"usb://{vid:04x}:{pid:04x}" for vid, pid in KNOWN_IDS}
    found = detect()
    assert all(d.url.split("?")[0] in known and d.serial != "none" for d in found), found
    if not os.environ.get("FPSTATION_USB_SENSOR_ATTACHED"):
        assert found == []      # a CI machine has no sensor plugged in


def test_detect_lists_the_emulated_sensor():
    found = detect(backend=FtirEmulator(SMALL))
    assert len(found) == 1 and found[0].serial == "EMU-FTIR-0"
    assert found[0].url == "usb://1209:7f01?serial=EMU-FTIR-0"


# ------------------------------------------------------------------------------ fault injection

def reconnect(device, backoff=(0.01, 0.02, 0.05, 0.1, 0.2)) -> int:
    """Reopen a LOST device following ``backoff`` (seconds before each retry); attempts used."""
    for attempt, delay in enumerate(backoff, start=1):
        try:
            device.reopen()
            return attempt
        except DeviceUnavailableError:
            time.sleep(delay)
    raise AssertionError(f"device not back within the back-off schedule {backoff}")


def test_seeded_random_faults_across_a_sequence(tmp_path):
    """>= 50 random faults over a 120-frame phantom sequence: the roll completes, every acknowledged
    frame is intact and recorded with its sha256, and the supervisor brings the sensor back after
    every unplug within the configured back-off."""
    source = phantom_frames(0)
    faults = random_faults(60, seed=5, span=110)
    kinds = {f.kind for f in faults}
    assert len(faults) >= 50 and {"unplug", "crc", "truncate", "garbage", "drop"} <= kinds
    sensor = from_url("emu://contact?seed=0&period_ms=0&no_answer_ms=30&slow_ms=15",
                      faults=faults, unplug_polls=2)
    sensor.retries = 3  # a request STALLed twice is repeated by the base class
    backoff = Backoff(initial_s=0.01, factor=2.0, max_s=0.05)
    attempts: list[tuple[int, float, object]] = []
    frames: list[ContactFrame] = []
    writer = SessionWriter(tmp_path / "session", session_id="fault-run", station_id="test",
                           software_version="test", operator="pytest",
                           subject_pseudonym="phantom-0")
    supervisor = Supervisor(sensor, backoff=backoff,
                            on_attempt=lambda n, d, e: attempts.append((n, d, e)))
    with writer, writer.batch(), supervisor:
        identity = sensor.describe()
        while len(frames) < 120:
            try:
                frame = sensor.read_frame(timeout=10)
            except DeviceDisconnectedError:
                assert supervisor.wait_ready(10), "the sensor did not come back"
                continue
            assert intact(frame, source)
            writer.add_capture(2, "contact-roll", encode_image(frame.image, "png", ppi=500),
                               device=identity, frame_index=len(frames),
                               meta={"sequence": frame.header["sequence"]})
            frames.append(frame)
        sensor.stop_streaming()
    unplugs = sum(f.kind == "unplug" for f in faults)
    assert unplugs >= 2 and sensor.emulator.unplugs == unplugs
    assert supervisor.restorations == unplugs
    # two enumerations without the sensor, back at the third attempt, every time
    failures = [e for _, _, e in attempts if e is not None]
    assert len(attempts) == 3 * unplugs and len(failures) == 2 * unplugs
    assert all(isinstance(e, DeviceUnavailableError) for e in failures)
    assert supervisor.max_delay_used <= backoff.max_s
    session = read_session(tmp_path / "session", verify=True)
    recorded = session.captures(2, "contact-roll")
    assert len(recorded) == 120
    for cap, frame in zip(recorded, frames):
        data = session.path_of(cap).read_bytes()
        assert cap.sha256 == sha256_bytes(data)
        assert np.array_equal(ContactFrame(0, data=data).array(), frame.image)
    stats = sensor.stats
    assert stats["dropped"] > 0 and stats["corrupt"] > 0


def test_recording_tap_writes_a_faulty_sequence(tmp_path):
    """drivers.record around the USB sensor: what capture_sequence returns is on disk, hashed."""
    from drivers.record import record
    writer = SessionWriter(tmp_path / "s", session_id="tap", station_id="test",
                           software_version="test", operator="pytest", subject_pseudonym="p")
    with writer:
        sensor, recorder = record(small_sensor("garbage@1,crc@3,truncate@5,drop@8"), writer)
        recorder.set_target(2, "contact-roll")
        with sensor:
            result = sensor.capture_sequence(16, timeout=10)
    assert len(result.frames) == 16 and result.meta["dropped"] == 3
    session = read_session(tmp_path / "s", verify=True)
    caps = session.captures(2, "contact-roll")
    assert len(caps) == 16 and len(session.sampled_frames(2)) == 8
    for cap, frame in zip(caps, result.frames):
        assert np.array_equal(ContactFrame(0, data=session.path_of(cap).read_bytes()).array(),
                              frame.image)
        assert cap.meta["sequence"] == frame.header["sequence"]


def test_contact_emulator_default_is_the_phantom_at_500_ppi():
    s = from_url("emu://contact?period_ms=0")
    with s:
        frame = s.read_frame(timeout=5)
        s.stop_streaming()
    assert frame.image.shape == (640, 640) and frame.ppi == 500.0
    assert np.array_equal(frame.image, phantom_frames(0)[0])


# ------------------------------------------------------------------------------ contract

class TestEmulatedUsbContactSensor(ContactSensorContract):
    """The shared ContactSensor contract on the adapter over the emulated pyusb backend."""

    def make_device(self):
        return make_device("emu://contact?frames=ramp&size=64x48&period_ms=0")


class TestEmulatedUsbContactSensorFaulty(ContactSensorContract):
    """The same contract while the sensor sends garbage, bad CRCs and truncated transfers."""

    def make_device(self):
        return make_device("emu://contact?frames=ramp&size=64x48&period_ms=0"
                           "&faults=garbage@1,crc@2,truncate@4,drop@6,corrupt@9,stall@3")

    def test_sensor_pings(self, opened):
        opened.ping(timeout=2)
        opened.emulator.unplug()
        with pytest.raises(DeviceDisconnectedError):
            opened.ping(timeout=2)
        assert opened.state == DeviceState.LOST


@pytest.mark.skipif(not os.environ.get("FPSTATION_DEVICE_CONTACT"),
                    reason="set FPSTATION_DEVICE_CONTACT=usb://VID:PID?serial=... for hardware")
class TestHardwareUsbContactSensor(ContactSensorContract):
    def make_device(self):
        return make_device(os.environ["FPSTATION_DEVICE_CONTACT"])
