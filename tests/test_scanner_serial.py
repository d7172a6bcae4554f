"""Serial scanner: protocol round trips, parser fuzzing, and the adapter on the emulator's pty.

Fault runs go through the real transport (pyserial on a pseudo-terminal), the supervisor and
the recording tap; FPSTATION_FUZZ=1 runs the parser fuzzers with 10,000+ inputs each.
"""
from __future__ import annotations

import errno
import os
import struct

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.capture import sha256_file
from core.session import SessionWriter, read_session, verify_session
from drivers.base import DeviceState, RetryReason, RetryResult, ScanResult
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceTimeoutError,
                            DeviceUnavailableError, DeviceURLError, ProtocolError)
from drivers.record import record
from drivers.registry import make_device, open_device
from drivers.scanner_serial import protocol as P
from drivers.scanner_serial.adapter import EmulatedSerialScanner, SerialScanner
from drivers.scanner_serial.emulator import (Fault, ScannerEmulator, parse_faults,
                                             random_faults)
from drivers.supervise import Backoff, Supervisor

FUZZ = os.environ.get("FPSTATION_FUZZ") == "1"
N_FUZZ = 10_000 if FUZZ else 300
FUZZ_SETTINGS = settings(max_examples=N_FUZZ, deadline=None,
                         suppress_health_check=[HealthCheck.too_slow])
FAST = "spacing_mm=0.3&response_timeout=0.1&slow_s=0.15&down_s=0.1&baud=4000000"


@pytest.fixture(autouse=True)
def no_leaked_fds():
    before = set(os.listdir("/proc/self/fd"))
    yield
    leaked = {fd for fd in set(os.listdir("/proc/self/fd")) - before
              if os.path.exists(f"/proc/self/fd/{fd}")}
    assert not leaked, [os.readlink(f"/proc/self/fd/{fd}") for fd in leaked]


# ------------------------------------------------------------------------------ protocol

types = st.sampled_from(list(P.MsgType))
payloads = st.binary(max_size=2048)


@given(types, st.integers(0, 255), payloads)
def test_frame_round_trip(mtype, seq, payload):
    frame = P.decode_frame(P.encode_frame(mtype, seq, payload))
    assert frame == P.Frame(mtype, seq, payload)


@given(st.lists(st.tuples(types, st.integers(0, 255), payloads), max_size=6),
       st.lists(st.integers(1, 5000), max_size=10))
def test_stream_decoder_any_split(frames, cuts):
    stream = b"".join(P.encode_frame(*f) for f in frames)
    dec = P.FrameDecoder()
    got = []
    pos = 0
    for cut in cuts + [len(stream)]:
        dec.feed(stream[pos:pos + cut])
        pos += cut
        while (f := dec.next()) is not None:
            got.append(f)
    dec.feed(stream[pos:])
    while (f := dec.next()) is not None:
        got.append(f)
    assert got == [P.Frame(*f) for f in frames]


def test_decoder_resynchronises_after_garbage_and_corruption():
    good = P.encode_frame(P.MsgType.STATE, 7, b'{"x":1}')
    bad = bytearray(P.encode_frame(P.MsgType.CHUNK, 6, b"abcdef"))
    bad[P.HEADER_SIZE + 2] ^= 0x40
    dec = P.FrameDecoder()
    dec.feed(b"\x00\xa5\x13garbage" + bytes(bad) + good)
    with pytest.raises(P.FrameCRCError) as info:
        dec.next()
    assert info.value.seq == 6
    assert dec.next() == P.Frame(P.MsgType.STATE, 7, b'{"x":1}')
    assert dec.next() is None
    assert dec.skipped > 0


def test_header_limits():
    head = struct.pack("<2sBBI", P.MAGIC, P.MsgType.CHUNK, 1, P.MAX_PAYLOAD + 1)
    frame = head + struct.pack("<I", P.crc32(head))
    with pytest.raises(P.FrameError, match="limit"):
        P.decode_frame(frame + b"\0" * 4)
    with pytest.raises(P.FrameError, match="truncated"):
        P.decode_frame(P.encode_frame(P.MsgType.STATE, 1, b"abc")[:-1])
    with pytest.raises(ValueError):
        P.encode_frame(P.MsgType.STATE, 256)


def test_messages_round_trip():
    ident = P.Identity("m", "s", "f")
    assert P.Identity.decode(ident.encode()) == ident
    cfg = P.Config(5.0, "fast", 4096)
    assert P.Config.decode(cfg.encode()) == cfg
    status = P.Status("ready", 3, 1000, 256, 4, "0" * 64, 10, meta={"a": 1})
    assert P.Status.decode(status.encode()) == status
    assert P.decode_chunk(P.encode_chunk(3, 2, b"xyz")) == (3, 2, b"xyz")
    assert P.decode_chunk_request(P.encode_chunk_request(3, 2)) == (3, 2)
    assert P.decode_scan_ref(P.encode_scan_ref(9), "X") == 9
    nak = P.decode_nak(P.encode_nak("busy", "a scan is in progress"))
    assert nak.code == "busy" and "busy" in str(nak)
    with pytest.raises(ProtocolError, match="chunks"):
        P.Status.decode(P.Status("ready", 3, 1000, 256, 3, "0" * 64).encode())
    with pytest.raises(ProtocolError, match="mode"):
        P.Config.decode(P.Config(5.0, "turbo", 4096).encode())


_DECODERS = [P.decode_frame, P.Identity.decode, P.Config.decode, P.Status.decode,
             P.decode_chunk, P.decode_chunk_request, P.decode_nak,
             lambda b: P.decode_scan_ref(b, "RELEASE")]


def _decode_stream(data: bytes) -> None:
    dec = P.FrameDecoder()
    dec.feed(data)
    for _ in range(len(data) + 1):
        try:
            if dec.next() is None:
                break
        except ProtocolError:
            continue
    dec.needed()


@FUZZ_SETTINGS
@given(st.binary(max_size=512))
def test_fuzz_parsers_raise_only_protocol_error(data):
    for decode in _DECODERS:
        try:
            decode(data)
        except ProtocolError:
            pass
    _decode_stream(data)


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() |
                           st.text(max_size=20),
                           lambda c: st.lists(c, max_size=3) |
                           st.dictionaries(st.text(max_size=10), c, max_size=4), max_leaves=8)
_FIELDS = ["model", "serial", "firmware", "protocol", "max_chunk", "exposure_ms", "mode",
           "chunk_size", "state", "scan_id", "size", "chunks", "sha256", "points", "reason",
           "message", "meta", "code"]


@FUZZ_SETTINGS
@given(st.dictionaries(st.sampled_from(_FIELDS), json_values, max_size=len(_FIELDS)))
def test_fuzz_message_fields_raise_only_protocol_error(obj):
    import json
    payload = json.dumps(obj).encode()
    for decode in _DECODERS[1:]:
        try:
            decode(payload)
        except ProtocolError:
            pass


@FUZZ_SETTINGS
@given(st.tuples(types, st.integers(0, 255), payloads),
       st.lists(st.tuples(st.integers(0, 4000), st.integers(0, 255)), min_size=1, max_size=8),
       st.integers(0, 4000))
def test_fuzz_mutated_frames(frame, flips, cut):
    data = bytearray(P.encode_frame(*frame))
    for pos, value in flips:
        data[pos % len(data)] = value
    data = bytes(data[:max(1, cut % (len(data) + 1))])
    try:
        P.decode_frame(data)
    except ProtocolError:
        pass
    _decode_stream(data)


def test_fault_grammar():
    assert parse_faults("crc@3,slow@5:0.4, unplug@9") == (
        Fault("bad-crc", 3), Fault("slow", 5, 0.4), Fault("unplug", 9))
    with pytest.raises(ValueError):
        parse_faults("melt@3")
    with pytest.raises(ValueError):
        parse_faults("crc")
    faults = random_faults(50, seed=1, span=200)
    assert len({f.at for f in faults}) == 50 and faults == random_faults(50, seed=1, span=200)
    with pytest.raises(DeviceURLError, match="faults"):
        make_device("emu://scanner?faults=melt@3")
    with pytest.raises(DeviceURLError, match="unknown option"):
        make_device("emu://scanner?sede=3")


# ------------------------------------------------------------------------------ adapter

def test_identify_configure_and_capture_over_pty():
    with open_device(f"emu://scanner?seed=4&{FAST}&chunk_size=8192&exposure_ms=12") as dev:
        ident = dev.describe()
        assert (ident.kind, ident.serial) == ("scanner-3d", "EMU-SL-0004")
        assert os.path.realpath(dev.path).startswith("/dev/pts/")
        assert dev.emulator.config == P.Config(12.0, "fine", 8192)
        results = [dev.capture(10) for _ in range(3)]
        scans = dev.emulator.scans()
        for i, r in enumerate(results):
            assert r.data == scans[i % 2]
            assert r.meta["sha256"] == dev.emulator.served[r.meta["scan_id"]]
            assert r.meta["chunks"] > 1 and r.quality["points"] > 0
        assert dev.last_transfer["resends"] == 0


@pytest.mark.parametrize("kind", ["no-answer", "slow", "corrupt", "bad-crc", "garbage",
                                  "truncate"])
def test_each_fault_is_recovered_by_resending(kind):
    # requests: 1 IDENTIFY, 2 CONFIGURE, 3 TRIGGER, then STATUS polls and GET_CHUNKs
    url = f"emu://scanner?seed=4&{FAST}&chunk_size=8192&faults={kind}@3,{kind}@6,{kind}@7"
    with open_device(url) as dev:
        r = dev.capture(10)
        assert isinstance(r, ScanResult)
        assert r.data == dev.emulator.scans()[0]
        assert [f.kind for f in dev.emulator.fired] == [kind] * 3
        if kind == "garbage":      # skipped by resynchronisation, no resend needed
            assert dev._link.decoder.skipped >= 3 * 64
        elif kind != "slow":       # a slow answer may still arrive before the resend
            assert dev.last_transfer["resends"] >= 2


def test_retry_is_a_result_not_an_error():
    with open_device(f"emu://scanner?seed=4&{FAST}&faults=retry@1") as dev:
        r = dev.capture(10)
        assert isinstance(r, RetryResult) and r.reason == RetryReason.OFF_CENTRE
        assert "centre" in r.message and dev.state == DeviceState.READY
        assert isinstance(dev.capture(10), ScanResult)


def test_silent_device_times_out():
    emu = ScannerEmulator(seed=4, scans=[b"ply\n"], faults=[Fault("no-answer", n)
                                                            for n in range(3, 40)])
    with EmulatedSerialScanner(emu, settings={"response_timeout": 0.05, "resends": 2,
                                              "retries": 0}) as dev:
        with pytest.raises(DeviceTimeoutError, match="no answer"):
            dev.capture(10)
        assert dev.state == DeviceState.READY


def test_unplug_is_disconnected_then_reopen_works():
    with open_device(f"emu://scanner?seed=4&{FAST}&faults=unplug@4:0.2") as dev:
        with pytest.raises(DeviceDisconnectedError):
            dev.capture(10)
        assert dev.state == DeviceState.LOST
        with pytest.raises(DeviceDisconnectedError):
            dev.capture(10)          # refused at once while lost
        assert dev.emulator.wait_replugged(10)
        dev.reopen()
        assert dev.state == DeviceState.READY
        assert isinstance(dev.capture(10), ScanResult)


def test_missing_port_and_wrong_serial():
    with pytest.raises(DeviceUnavailableError, match="cannot be opened"):
        open_device("serial:///dev/does-not-exist-fpstation")
    emu = ScannerEmulator(seed=4, scans=[b"ply\n"])
    with pytest.raises(DeviceUnavailableError, match="expected serial OTHER"):
        EmulatedSerialScanner(emu, settings={"serial": "OTHER"}).open()
    emu.stop()


def test_permission_error_carries_the_udev_hint():
    dev = SerialScanner("/dev/ttyUSB7")
    exc = serial.SerialException(errno.EACCES, "could not open port /dev/ttyUSB7: denied")
    err = dev._translate(exc, opening=True)
    assert isinstance(err, DevicePermissionError)
    assert "udev" in str(err) and "dialout" in str(err)
    assert isinstance(dev._translate(serial.SerialException("read failed"), opening=False),
                      DeviceDisconnectedError)


def test_random_fault_run_keeps_every_acknowledged_capture(tmp_path):
    """>= 50 random faults over 20 captures: each acknowledged capture is on disk, right hash."""
    url = (f"emu://scanner?seed=4&{FAST}&chunk_size=8192&random_faults=55&fault_span=200"
           "&retries=1")
    device = make_device(url)
    writer = SessionWriter(tmp_path / "session", session_id="fault-run", station_id="test",
                           software_version="test", operator="op", subject_pseudonym="p1")
    tapped, recorder = record(device, writer)
    backoff = Backoff(initial_s=0.02, factor=2.0, max_s=0.2)
    acknowledged = []
    lost = []
    device.subscribe(lambda e: lost.append(e.name) if e.name in ("lost", "restored") else None)
    with Supervisor(device, backoff=backoff) as sup:
        assert sup.wait_ready(10)
        for position in range(1, 11):
            for step in ("scan-left", "scan-right"):
                recorder.set_target(position, step)
                for _attempt in range(30):
                    try:
                        result = tapped.capture(10)
                    except DeviceDisconnectedError:
                        assert sup.wait_ready(10), "device not back after an unplug"
                        continue
                    except (ProtocolError, DeviceTimeoutError):
                        continue
                    assert isinstance(result, ScanResult)
                    acknowledged.append((result.meta["capture_id"],
                                         device.emulator.served[result.meta["scan_id"]]))
                    break
                else:
                    pytest.fail(f"finger {position} {step}: no capture after 30 attempts")
        emu = device.emulator
        fired = list(emu.fired)
        restorations, max_delay = sup.restorations, sup.max_delay_used
    writer.finish()
    assert len(fired) >= 50, f"only {len(fired)} faults fired"
    # an unplug during a reconnection only prolongs that loss: losses == restorations
    assert emu.unplugs >= 1 and restorations >= 1
    assert lost.count("lost") == lost.count("restored") == restorations
    assert max_delay <= backoff.max_s
    session = read_session(tmp_path / "session")          # re-hashes every file
    assert [p for p in verify_session(tmp_path / "session") if p.severity != "warning"] == []
    assert len(acknowledged) == 20
    for cap_id, served_sha in acknowledged:
        cap = session.capture(cap_id)
        assert cap.sha256 == served_sha == sha256_file(session.path_of(cap))
    assert device.state == DeviceState.CLOSED


def test_health_check_notices_an_idle_unplug_and_a_swapped_scanner_is_refused():
    import threading
    dev = make_device(f"emu://scanner?seed=4&{FAST}")
    names = []
    restored = threading.Event()
    attempts = []

    def on_event(e):
        names.append(e.name)
        if e.name == "restored":
            restored.set()
    dev.subscribe(on_event)
    swapped = threading.Event()

    def on_attempt(n, delay, err):
        attempts.append(err)
        if err is not None and "expected serial EMU-SL-0004" in str(err):
            swapped.set()
    with Supervisor(dev, backoff=Backoff(0.02, 2.0, 0.1), check_interval_s=0.02,
                    on_attempt=on_attempt) as sup:
        assert sup.wait_ready(10)
        dev.emulator.unplug(0.05, serial="EMU-SL-9999")   # another scanner comes back
        assert swapped.wait(10)                            # ... and is refused
        assert not restored.is_set()
        dev.emulator.unplug(0.05, serial="EMU-SL-0004")   # the right one is back
        assert restored.wait(10) and sup.wait_ready(10)
        assert dev.describe().serial == "EMU-SL-0004"
        assert isinstance(dev.capture(10), ScanResult)
    assert names.count("lost") == 1 and names.count("restored") == 1
