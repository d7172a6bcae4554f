"""The device framework: base class behaviour, errors, URLs, registry, configuration, supervision
and the ``fpstation devices`` command, on small in-test backends."""
from __future__ import annotations

import errno
import json
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.capture import DeviceIdentity
from core.errors import FpstationError
from drivers import errors as E
from drivers.base import DeviceState, RetryReason, RetryResult, Scanner3D, ScanResult
from drivers.config import parse_config
from drivers.registry import (backend_for, make_device, open_device, register_backend,
                              unregister_backend)
from drivers.supervise import Backoff, Supervisor
from drivers.url import Option, format_url, parse_url

from test_drivers_contract import no_leaked_fds  # noqa: F401 (autouse fd guard)


@pytest.fixture(scope="module", autouse=True)
def _backends_initialised():
    """libusb and hidapi keep process-wide descriptors once a detection initialised them
    (a second detection opens none); initialise them before the per-test fd guard."""
    from drivers.registry import detect_devices
    detect_devices()


class ScriptedScanner(Scanner3D):
    """A backend whose ``_open`` and ``_capture`` follow a script of outcomes."""

    def __init__(self, url="test://scripted", *, opens=(), captures=(), serial="SN1", **kw):
        super().__init__(url, **kw)
        self.opens = list(opens)
        self.captures = list(captures)
        self.serial = serial
        self.open_calls = 0
        self.closed = 0
        self.gate = threading.Event()

    def _open(self):
        self.open_calls += 1
        if self.opens:
            outcome = self.opens.pop(0)
            if isinstance(outcome, BaseException):
                raise outcome

    def _close(self):
        self.closed += 1
        self.gate.set()

    def _describe(self):
        return DeviceIdentity(self.kind, "scripted", self.serial, "1", self.url)

    def _capture(self, timeout):
        outcome = self.captures.pop(0) if self.captures else b"ply\n"
        if outcome == "block":
            self.gate.wait(timeout)
            raise OSError(errno.EIO, "closed under us")
        if isinstance(outcome, BaseException):
            raise outcome
        if isinstance(outcome, RetryResult):
            return outcome
        return ScanResult(outcome, self.describe())


# ------------------------------------------------------------------------------ base

def test_error_tree():
    for cls in (E.DeviceUnavailableError, E.DevicePermissionError, E.DeviceTimeoutError,
                E.DeviceDisconnectedError, E.ProtocolError, E.DeviceStateError,
                E.DeviceURLError, E.DeviceConfigError):
        assert issubclass(cls, E.DriverError) and issubclass(cls, FpstationError)
    assert issubclass(E.DevicePermissionError, E.DeviceUnavailableError)
    hint = E.udev_hint("usb", 0x1d6b, 0x0104)
    assert 'ATTRS{idVendor}=="1d6b"' in hint and "udevadm" in hint and "plugdev" in hint


@pytest.mark.parametrize("code,opening,cls", [
    (errno.EACCES, True, E.DevicePermissionError), (errno.EACCES, False, E.DevicePermissionError),
    (errno.ENOENT, True, E.DeviceUnavailableError), (errno.EIO, False, E.DeviceDisconnectedError),
    (errno.ETIMEDOUT, False, E.DeviceTimeoutError), (errno.ENODEV, False,
                                                      E.DeviceDisconnectedError)])
def test_os_errors_are_translated(code, opening, cls):
    err = E.translate_os_error(OSError(code, "boom"), "thing", opening=opening)
    assert type(err) is cls and "thing" in str(err)


def test_life_cycle_events_and_results():
    dev = ScriptedScanner(captures=[b"ply\nA", RetryResult("lift-finger", "lift it")])
    events = []
    dev.subscribe(lambda e: events.append((e.name, e.new.value)))
    with pytest.raises(E.DeviceStateError, match="open"):
        dev.describe()
    with dev:
        assert dev.capture(1).data == b"ply\nA"
        retry = dev.capture(1)
        assert isinstance(retry, RetryResult) and retry.reason == RetryReason.LIFT_FINGER
        assert dev.describe().serial == "SN1"
        dev.ping(1)                       # a health check publishes no busy/ready events
    assert [v for _, v in events] == ["opening", "ready", "busy", "ready", "busy", "ready",
                                      "closed"]


def test_protocol_errors_are_retried_within_the_limit():
    dev = ScriptedScanner(captures=[E.ProtocolError("bad"), E.ProtocolError("bad"), b"ply\n"],
                          retries=2)
    with dev:
        assert dev.capture(5).data == b"ply\n"
    dev = ScriptedScanner(captures=[E.ProtocolError("bad")] * 3, retries=1)
    with dev, pytest.raises(E.ProtocolError):
        dev.capture(5)
    dev = ScriptedScanner(captures=[E.DeviceTimeoutError("slow"), b"ply\n"], retries=3)
    with dev, pytest.raises(E.DeviceTimeoutError):   # timeouts are not repeated
        dev.capture(5)


def test_library_errors_become_lost_state_and_reopen_restores():
    dev = ScriptedScanner(captures=[OSError(errno.EIO, "gone")])
    names = []
    dev.subscribe(lambda e: names.append(e.name))
    dev.open()
    with pytest.raises(E.DeviceDisconnectedError):
        dev.capture(1)
    assert dev.state == DeviceState.LOST
    with pytest.raises(E.DeviceDisconnectedError, match="disconnected"):
        dev.capture(1)
    dev.reopen()
    assert dev.state == DeviceState.READY and names.count("lost") == 1
    assert names.count("restored") == 1
    dev.close()


def test_failed_open_is_error_state_and_translated():
    dev = ScriptedScanner(opens=[PermissionError(errno.EACCES, "denied")])
    with pytest.raises(E.DevicePermissionError, match="udev"):
        dev.open()
    assert dev.state == DeviceState.ERROR and dev.closed == 1
    dev.open()
    assert dev.state == DeviceState.READY
    dev.close()


def test_unexpected_serial_is_refused():
    dev = ScriptedScanner(serial="OTHER")
    dev.expected_serial = "SN1"
    with pytest.raises(E.DeviceUnavailableError, match="expected serial SN1"):
        dev.open()


def test_close_from_another_thread_interrupts_a_call():
    dev = ScriptedScanner(captures=["block"])
    dev.open()
    busy = threading.Event()
    dev.subscribe(lambda e: busy.set() if e.new == DeviceState.BUSY else None)
    errors = []
    t = threading.Thread(target=lambda: _catch(errors, dev.capture, 60))
    t.start()
    assert busy.wait(10)
    dev.close()
    t.join()
    assert isinstance(errors[0], E.DeviceStateError) and "closed" in str(errors[0])
    assert dev.state == DeviceState.CLOSED


def _catch(errors, fn, *args):
    try:
        fn(*args)
    except Exception as exc:  # noqa: BLE001 - the test inspects it
        errors.append(exc)


# ------------------------------------------------------------------------------ URLs, registry

def test_url_grammar_and_options():
    u = parse_url("serial:///dev/ttyUSB0?baud=921600&exclusive=yes")
    assert (u.scheme, u.netloc, u.path, u.location) == ("serial", "", "/dev/ttyUSB0",
                                                        "/dev/ttyUSB0")
    opts = u.options([Option("baud", int, 115200), Option("exclusive", bool, False),
                      Option("parity", str, "N", choices=("N", "E"))])
    assert opts == {"baud": 921600, "exclusive": True, "parity": "N"}
    with pytest.raises(E.DeviceURLError, match="unknown option.*known options: baud"):
        u.options([Option("baud", int)])
    with pytest.raises(E.DeviceURLError, match="at least"):
        parse_url("x://?n=0").options([Option("n", int, minimum=1)])
    with pytest.raises(E.DeviceURLError, match="twice"):
        parse_url("x://a?n=1&n=2")
    with pytest.raises(E.DeviceURLError, match="scheme"):
        parse_url("/dev/ttyUSB0")
    assert parse_url("usb://1D6B:0104?serial=A").vid_pid() == (0x1D6B, 0x0104)
    with pytest.raises(E.DeviceURLError, match="VID:PID"):
        parse_url("usb://1d6b").vid_pid()
    assert parse_url("replay://rel/dir?speed=max").location == "rel/dir"
    assert parse_url(format_url("folder", "", "/srv/my export", {"a": "b c"})).query == \
        {"a": "b c"}


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=80))
def test_url_parser_raises_only_url_errors(text):
    try:
        u = parse_url(text)
    except E.DeviceURLError:
        return
    try:
        u.options([Option("n", int, 0), Option("f", float, 0.0), Option("b", bool, False)])
    except E.DeviceURLError:
        pass


def test_registry_lookup_and_extension():
    with pytest.raises(E.DeviceURLError, match="unknown device URL scheme 'nope'"):
        make_device("nope://x")
    with pytest.raises(E.DeviceURLError, match="no device 'kettle'"):
        make_device("emu://kettle")
    register_backend("test", lambda url, **kw: ScriptedScanner(url.raw, **kw))
    register_backend("lazy", "drivers.not_written_yet:from_url")
    try:
        with open_device("test://a", retries=2) as dev:
            assert dev.retries == 2 and dev.capture(1).data == b"ply\n"
        assert backend_for("test://b")[0] == "test"
        with pytest.raises(E.DeviceUnavailableError, match="not available"):
            make_device("lazy://x")
    finally:
        unregister_backend("test")
        unregister_backend("lazy")


# ------------------------------------------------------------------------------ config

def test_config_file():
    cfg = parse_config("""
[station]
id = "booth-2"
[devices]
scanner = "emu://scanner?seed=3"
phone = "http://127.0.0.1:8080"
[supervise]
backoff_initial_s = 0.5
backoff_max_s = 8
check_interval_s = 2
""")
    assert cfg.station_id == "booth-2" and cfg.devices["scanner"] == "emu://scanner?seed=3"
    assert cfg.backoff == Backoff(0.5, 2.0, 8.0) and cfg.check_interval_s == 2.0
    for text, match in [("[devices]\nprinter = \"x://y\"", "unknown device role"),
                        ("[devices]\nscanner = \"no url\"", "scanner"),
                        ("[devics]\n", "unknown section"), ("devices = 3", "devices"),
                        ("[devices\n", "TOML"),
                        ("[devices]\n[supervise]\nbackoff_max_s = -1", "positive"),
                        ("[devices]\n[supervise]\nbackof = 1", "accepts only")]:
        with pytest.raises(E.DeviceConfigError, match=match):
            parse_config(text)


# ------------------------------------------------------------------------------ supervision

def test_supervisor_reconnects_with_backoff_to_the_same_serial():
    unavailable = E.DeviceUnavailableError("unplugged")
    dev = ScriptedScanner(captures=[OSError(errno.EIO, "gone"), b"ply\n"])
    attempts = []
    sup = Supervisor(dev, backoff=Backoff(0.01, 2.0, 0.04),
                     on_attempt=lambda n, d, err: attempts.append((n, d, err is None)))
    restored = threading.Event()
    dev.subscribe(lambda e: restored.set() if e.name == "restored" else None)
    with sup:
        assert sup.wait_ready(10) and dev.expected_serial == "SN1"
        dev.opens = [unavailable, unavailable, unavailable]
        with pytest.raises(E.DeviceDisconnectedError):
            dev.capture(5)
        assert restored.wait(10)
        assert sup.wait_ready(10)
        assert dev.capture(5).data == b"ply\n"
    assert [d for _, d, _ in attempts] == [0.01, 0.02, 0.04, 0.04]
    assert [ok for _, _, ok in attempts] == [False, False, False, True]
    assert sup.restorations == 1 and dev.state == DeviceState.CLOSED


def test_supervisor_keeps_trying_a_device_absent_at_start_and_close_joins():
    dev = ScriptedScanner(opens=[E.DeviceUnavailableError("absent")] * 1000)
    sup = Supervisor(dev, backoff=Backoff(0.01, 1.5, 0.05)).start()
    assert not sup.wait_ready(0.2)
    sup.close()                 # the reconnect thread is joined (conftest checks)
    assert dev.state == DeviceState.CLOSED and sup.attempts >= 1


def test_supervisor_health_check_notices_a_loss():
    dev = ScriptedScanner()
    lost = threading.Event()
    dev.subscribe(lambda e: lost.set() if e.name == "lost" else None)
    dev._ping = lambda timeout: (_ for _ in ()).throw(OSError(errno.EIO, "gone"))
    with Supervisor(dev, backoff=Backoff(0.01, 2, 0.02), check_interval_s=0.01):
        assert lost.wait(10)


# ------------------------------------------------------------------------------ CLI

def test_fpstation_devices(tmp_path, capsys):
    from station.cli import main
    cfg = tmp_path / "station.toml"
    cfg.write_text('[devices]\nscanner = "emu://scanner?seed=4&spacing_mm=0.3"\n'
                   'contact = "replay://fixtures/phantom-small-seed7-index?device=contact"\n'
                   'trigger = "emu://scanner?seed=1"\n')
    rc = main(["devices", "--config", str(cfg), "--json"])
    out = json.loads(capsys.readouterr().out)
    rows = {r["role"]: r for r in out["configured"]}
    assert rows["scanner"]["state"] == "ready"
    assert rows["scanner"]["identity"]["serial"] == "EMU-SL-0004"
    assert rows["trigger"]["state"] == "wrong-kind"
    assert rows["phone"]["state"] == "not-configured"
    assert rc == 1
    cfg.write_text('[devices]\nscanner = "emu://scanner?seed=4&spacing_mm=0.3"\n')
    assert main(["devices", "--config", str(cfg)]) == 0
    text = capsys.readouterr().out
    assert "scanner  ready" in text and "EMU-SL-0004" in text and "detected devices" in text
    assert main(["devices", "--config", str(tmp_path / "missing.toml")]) == 1
    assert "not found" in capsys.readouterr().err


def test_fpstation_devices_as_a_command(tmp_path):
    """The real command in a child process: the table, and exit status 0."""
    import subprocess
    import sys
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    cfg = tmp_path / "station.toml"
    fixture = repo / "fixtures" / "phantom-small-seed7-index"
    cfg.write_text(f'[devices]\nscanner = "replay://{fixture}?device=scanner"\n'
                   f'phone = "replay://{fixture}?device=phone"\n')
    proc = subprocess.run([sys.executable, "-m", "station.cli", "devices", "--config", str(cfg)],
                          cwd=repo, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "scanner  ready" in proc.stdout and "phone    ready" in proc.stdout
    assert "PHANTOM-CAM-1" in proc.stdout and "contact  not-configured" in proc.stdout
