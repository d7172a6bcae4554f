"""Tests of the foot pedal over HID: report parser (hypothesis), debouncer, adapter over the emulator.

The adapter talks to an object with hidapi's device interface (the emulator), as it would to
``hid.device()``; the shared TriggerInput contract runs on it.
"""
from __future__ import annotations

import os
import threading

import hid
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import DeviceState, TriggerEvent
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceStateError,
                            DeviceTimeoutError, DeviceUnavailableError, DeviceURLError,
                            ProtocolError)
from drivers.hid_pedal import protocol as P
from drivers.hid_pedal.adapter import HidPedal, detect
from drivers.hid_pedal.emulator import (EmulatedHidApi, EmulatedPedal, PedalConfig, Step,
                                        from_url, parse_script)
from drivers.registry import make_device
from drivers.supervise import Backoff, Supervisor

from test_drivers_contract import TriggerInputContract, no_leaked_fds  # noqa: F401,E402

FUZZ = os.environ.get("FPSTATION_FUZZ") == "1"
#: the machine is shared: slow example generation is load, not a broken strategy
SLOW_OK = [HealthCheck.too_slow]


# ------------------------------------------------------------------------------ reports

@given(st.integers(0, 7), st.integers(0, 255), st.integers(0, 2**32 - 1))
@settings(deadline=None, suppress_health_check=SLOW_OK)
def test_report_roundtrip(buttons, counter, time_ms):
    report = P.decode_report(P.encode_report(buttons, counter, time_ms))
    assert (report.buttons, report.counter, report.time_ms) == (buttons, counter, time_ms)
    assert len(report.pressed()) == bin(buttons).count("1")


def _decode_or_protocol_error(data) -> None:
    try:
        P.decode_report(data)
    except ProtocolError:
        pass


@given(st.one_of(st.binary(max_size=20), st.lists(st.integers(0, 255), max_size=12),
                 st.lists(st.integers(-5, 300), max_size=9)))
@settings(max_examples=400, deadline=None, suppress_health_check=SLOW_OK)
def test_report_parser_raises_only_protocol_error(data):
    _decode_or_protocol_error(data)


@pytest.mark.skipif(not FUZZ, reason="long fuzz run: set FPSTATION_FUZZ=1")
@given(st.one_of(st.binary(max_size=20), st.lists(st.integers(-5, 300), max_size=12)))
@settings(max_examples=12_000, deadline=None, suppress_health_check=SLOW_OK)
def test_report_parser_fuzz_long_run(data):
    _decode_or_protocol_error(data)


def test_report_errors_name_the_problem():
    with pytest.raises(ProtocolError, match="5 bytes, expected 8"):
        P.decode_report(b"\x01\x00\x00\x00\x00")
    with pytest.raises(ProtocolError, match="report ID 0x7e"):
        P.decode_report(bytes([0x7E] + [0] * 7))
    with pytest.raises(ProtocolError, match="unknown bits"):
        P.decode_report(P.encode_report(0x80, 0, 0))


# ------------------------------------------------------------------------------ debouncer

def feed(debouncer, changes):
    edges = []
    for k, (t, buttons) in enumerate(changes):
        edges += debouncer.feed(P.PedalReport(buttons, k & 0xFF, t))
    return edges


@given(bounces=st.integers(0, 6), spacing=st.integers(1, 4), hold=st.integers(60, 2000),
       window=st.integers(49, 59))  # the bounces (at most 6 * 2 * 4 = 48 ms) end inside it
@settings(deadline=None, suppress_health_check=SLOW_OK)
def test_bounces_inside_the_window_give_one_press_and_one_release(bounces, spacing, hold, window):
    changes = []
    for t0, level in ((1000, 1), (1000 + hold, 0)):
        changes.append((t0, level))
        for k in range(bounces):
            changes.append((t0 + (2 * k + 1) * spacing, 1 - level))
            changes.append((t0 + (2 * k + 2) * spacing, level))
    d = P.Debouncer(window)
    edges = feed(d, changes)
    assert [(e.pressed, e.time_ms) for e in edges] == [(True, 1000), (False, 1000 + hold)]
    assert d.bounces == 2 * bounces and d.state == 0


def test_a_change_inside_the_window_is_accepted_when_it_lasts():
    d = P.Debouncer(30)
    # press at 0, released at 10 for good (a very short tap); the next report comes at 500
    edges = feed(d, [(0, 1), (10, 0), (500, 1)])
    assert [(e.pressed, e.time_ms) for e in edges] == [(True, 0), (False, 30), (True, 500)]


def test_idle_repeat_resolves_a_press_inside_the_window():
    d = P.Debouncer(30)
    edges = feed(d, [(0, 1), (100, 0), (110, 1), (210, 1)])  # 210: the pedal's idle repeat
    assert [(e.pressed, e.time_ms) for e in edges] == [(True, 0), (False, 100), (True, 130)]


def test_lost_reports_are_counted_and_buttons_are_independent():
    d = P.Debouncer(30)
    d.feed(P.PedalReport(0b001, 5, 0))
    edges = d.feed(P.PedalReport(0b011, 9, 10))  # 3 reports lost; left pressed 10 ms later
    assert [(e.button, e.pressed) for e in edges] == [("left", True)]
    assert d.lost_reports == 3


# ------------------------------------------------------------------------------ emulator

def test_emulated_device_has_hidapis_interface():
    names = {"open", "open_path", "close", "read", "write", "set_nonblocking",
             "get_manufacturer_string", "get_product_string", "get_serial_number_string",
             "get_report_descriptor", "error"}
    assert names <= set(dir(hid.device))
    api = EmulatedHidApi(EmulatedPedal(PedalConfig(script=parse_script("press@10:50"))))
    assert names <= set(dir(api.device()))
    listed = api.enumerate(0x1209, 0x7F02)
    assert listed[0]["serial_number"] == "EMU-PEDAL-0" and listed[0]["path"]
    dev = api.device()
    with pytest.raises(ValueError, match="not open"):
        dev.read(8, 10)
    with pytest.raises(OSError, match="open failed"):
        dev.open(0x1209, 0x7F02, "other")
    dev.open(0x1209, 0x7F02)
    first = dev.read(64, 100)
    assert isinstance(first, list) and P.decode_report(first).buttons == 1
    dev.close()


def test_script_grammar():
    steps = parse_script("press@100:50/left, unplug@300, no_answer@10:40")
    assert steps[0] == Step("no_answer", 10, 40.0)
    assert steps[1] == Step("press", 100, 50.0, "left")
    with pytest.raises(ValueError, match="unknown pedal button"):
        parse_script("press@1/middle")
    with pytest.raises(ValueError, match="expected kind@T"):
        parse_script("press")
    with pytest.raises(DeviceURLError, match="unknown option"):
        from_url("emu://pedal?colour=red")
    with pytest.raises(DeviceURLError, match="unknown option"):
        HidPedal("hid://1209:7f02?speed=3")


# ------------------------------------------------------------------------------ adapter

def test_presses_with_bounces_and_bad_reports():
    pedal = from_url("emu://pedal?presses=3&bounces=4&script=garbage@50,short@60,"
                     "press@2000:100/left")
    with pedal:
        events = [pedal.wait_press(5) for _ in range(4)]
        assert all(isinstance(e, TriggerEvent) for e in events)
        assert [e.button for e in events] == ["main", "main", "main", "left"]
        assert [e.meta["device_time_ms"] for e in events] == [100, 500, 900, 2000]
        # 3 presses read to their end, 2 edges each, 4 counter-level bounces per edge
        assert events[-1].meta["bounces"] == 3 * 2 * 4
        assert pedal.bad_reports == 2
        assert events[0].device.serial == "EMU-PEDAL-0"


def test_button_filter():
    pedal = from_url("emu://pedal?script=press@10/left,press@400/right,press@800")
    pedal2 = HidPedal(pedal.url + "&button=right", hidapi=pedal.hidapi)
    with pedal2:
        assert pedal2.wait_press(5).button == "right"


def test_no_answer_and_slow_still_give_the_press():
    pedal = from_url("emu://pedal?script=no_answer@0:400,slow@100:30,press@100")
    with pedal:
        assert pedal.wait_press(5).meta["device_time_ms"] == 100


def test_quiet_pedal_times_out_and_stays_ready():
    pedal = from_url("emu://pedal")
    with pedal:
        with pytest.raises(DeviceTimeoutError, match="no press within"):
            pedal.wait_press(0.2)
        assert pedal.state == DeviceState.READY
        pedal.hidapi.pedal.press()
        assert pedal.wait_press(5).button == "main"


def test_realtime_pedal():
    pedal = from_url("emu://pedal?realtime=true&script=press@30:40,press@150:40")
    with pedal:
        assert [pedal.wait_press(5).meta["device_time_ms"] for _ in range(2)] == [30, 150]


def test_unplug_then_supervisor_reconnects_within_the_backoff():
    pedal = make_device("emu://pedal?presses=4&script=unplug@300,unplug@1000&unplug_polls=2")
    attempts = []
    backoff = Backoff(initial_s=0.01, factor=2.0, max_s=0.05)
    presses = []
    with Supervisor(pedal, backoff=backoff,
                    on_attempt=lambda n, d, e: attempts.append(e)) as supervisor:
        while len(presses) < 4:
            try:
                presses.append(pedal.wait_press(5))
            except DeviceDisconnectedError:
                assert supervisor.wait_ready(10)
    assert [p.meta["device_time_ms"] for p in presses] == [100, 500, 900, 1300]
    assert supervisor.restorations == 2 and pedal.hidapi.pedal.unplugs == 2
    assert supervisor.max_delay_used <= backoff.max_s
    # each time the pedal is listed again at the second attempt (two enumerations per failed open)
    assert len(attempts) == 4 and all(isinstance(e, DeviceUnavailableError) for e in attempts[::2])


def test_open_errors_are_typed_with_hints():
    with pytest.raises(DevicePermissionError) as info:
        from_url("emu://pedal", permission_denied=True).open()
    assert 'SUBSYSTEM=="hidraw"' in str(info.value) and "1209" in str(info.value)
    with pytest.raises(DeviceUnavailableError, match="not found.*found serials 'EMU-PEDAL-0'"):
        HidPedal("hid://1209:7f02?serial=P2", hidapi=EmulatedHidApi()).open()
    with pytest.raises(DeviceUnavailableError, match="not found; check"):
        HidPedal("hid://1209:0001", hidapi=EmulatedHidApi()).open()


def test_ping_notices_an_unplug():
    pedal = from_url("emu://pedal")
    with pedal:
        pedal.ping(timeout=1)
        pedal.hidapi.pedal.unplug()
        with pytest.raises(DeviceDisconnectedError):
            pedal.ping(timeout=1)
        assert pedal.state == DeviceState.LOST


def test_close_from_another_thread_ends_a_wait():
    pedal = from_url("emu://pedal")
    pedal.open()
    busy = threading.Event()
    pedal.subscribe(lambda e: busy.set() if e.new == DeviceState.BUSY else None)
    outcome = []

    def wait():
        try:
            pedal.wait_press(30)
        except Exception as exc:  # noqa: BLE001 - the outcome is what we check
            outcome.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    assert busy.wait(10)
    pedal.close()
    t.join(10)
    assert not t.is_alive() and isinstance(outcome[0], DeviceStateError)


def test_real_hidapi_without_the_pedal_is_unavailable():
    """The default transport (the hid module): no pedal here, a typed error."""
    with pytest.raises(DeviceUnavailableError):
        HidPedal("hid://1209:7f02?serial=none").open()
    assert isinstance(detect(), list)


def test_detect_lists_the_emulated_pedal():
    found = detect(hidapi=EmulatedHidApi())
    assert [d.url for d in found] == ["hid://1209:7f02?serial=EMU-PEDAL-0"]


# ------------------------------------------------------------------------------ contract

class TestEmulatedHidPedal(TriggerInputContract):
    """The shared TriggerInput contract on the adapter over the emulated hidapi device."""

    def make_device(self):
        return make_device("emu://pedal?bounces=3")

    def press(self, device):
        device.hidapi.pedal.press()


@pytest.mark.skipif(not os.environ.get("FPSTATION_DEVICE_PEDAL"),
                    reason="set FPSTATION_DEVICE_PEDAL=hid://VID:PID to run on hardware")
class TestHardwareHidPedal(TriggerInputContract):
    def make_device(self):
        return make_device(os.environ["FPSTATION_DEVICE_PEDAL"])

    def press(self, device):
        print("press the pedal now")


def test_seeded_run_of_fifty_random_faults_keeps_every_press():
    """55 seeded random faults (unplug, no answer, slow, garbage, short) between 30 presses:
    every press arrives once, in order, and each unplug is restored within the back-off."""
    import random

    rng = random.Random(20261213)
    n_presses, every = 30, 400
    steps = []
    for _ in range(55):
        gap = rng.randrange(n_presses - 1)            # faults fall between presses, never during one
        at = gap * every + 100 + 120 + rng.randrange(30, 150)
        kind = rng.choice(["unplug", "no_answer", "slow", "garbage", "short"])
        if kind == "no_answer":
            steps.append(f"no_answer@{at}:{rng.randrange(10, 120)}")
        elif kind == "slow":
            steps.append(f"slow@{at}:{rng.randrange(1, 10)}")
        else:
            steps.append(f"{kind}@{at}")
    unplugs = sum(s.startswith("unplug") for s in steps)
    pedal = make_device(f"emu://pedal?presses={n_presses}&every_ms={every}&unplug_polls=1"
                        f"&script={','.join(steps)}")
    backoff = Backoff(initial_s=0.005, factor=2.0, max_s=0.04)
    presses = []
    with Supervisor(pedal, backoff=backoff) as supervisor:
        while len(presses) < n_presses:
            try:
                presses.append(pedal.wait_press(5))
            except DeviceDisconnectedError:
                assert supervisor.wait_ready(10)
    assert [p.meta["device_time_ms"] for p in presses] == [100 + k * every for k in range(n_presses)]
    assert pedal.hidapi.pedal.unplugs == unplugs and supervisor.restorations == unplugs
    assert supervisor.max_delay_used <= backoff.max_s
