"""Snapshots of every screen of the station TUI at 140x44 (pytest-textual-snapshot; refresh
with ``--snapshot-update`` after checking the pictures by eye).

Deterministic content: the booth's phantom (seed 7), a constant station clock, fixed session
ids, relative paths, and a phone endpoint shown at a fixed documentation address (its real
port is random). Screens with results come from one session processed headlessly once and
resumed by each app (its stored stages are not run again).
"""
from __future__ import annotations

import os
import shutil
from datetime import datetime, timezone
from pathlib import Path

import pytest

from core.capture import DeviceIdentity
from drivers.phone.adapter import PhoneHttpCamera
from station.capture import CaptureController, CaptureTimeouts
from station.pipeline import STAGE_ORDER
from tests.tui_support import booth_for, config_for, open_station, wait_for

SIZE = (140, 44)
NOON = datetime(2026, 3, 2, 9, 30, 0, tzinfo=timezone.utc)
SHOWN = "http://192.0.2.10:8765/"           # a documentation address (RFC 5737)
TOKEN = "snapshot-token-0001"
#: The stages the pictures show: fixed, so that a stage landing from another issue changes
#: neither the pictures nor the time the processed session takes.
STAGES = tuple(s for s in STAGE_ORDER if s[0] in ("unwrap", "extract"))


def constant_clock() -> datetime:
    return NOON


class ShownPhone(PhoneHttpCamera):
    """The real upload endpoint on a random port, shown at a fixed address and token."""

    @property
    def phone_url(self) -> str:
        super().phone_url                     # still refuses when the endpoint is closed
        return f"{SHOWN}?token={TOKEN}"

    @property
    def real_url(self) -> str:
        return self.server.url

    def _describe(self) -> DeviceIdentity:
        return DeviceIdentity(PhoneHttpCamera.kind, model="browser upload",
                              serial="192.0.2.10:8765", firmware="fpstation-phone/1", url=SHOWN)


def snapshot_booth(positions=(2, 3)):
    booth = booth_for(positions)
    devices = booth.devices()
    devices["phone"] = ShownPhone(f"http://127.0.0.1:0?spool=none&token={TOKEN}")
    return booth, devices


def snapshot_config(devices, **overrides):
    """Relative paths (the test runs in its own folder), constant clock, fixed ids."""
    ids = iter(f"20260302-09300{n}-test-booth" for n in range(10))
    values = dict(database="sqlite:///station.sqlite3", data_dir=Path("data"), operator="pytest",
                  sessions_root=Path("sessions"), clock=constant_clock,
                  session_ids=lambda: next(ids), offer_resume=False, stages=STAGES)
    values.update(overrides)
    return config_for(Path("."), devices, **values)


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(scope="module")
def processed(tmp_path_factory) -> Path:
    """A session of fingers 2 and 3 with finger 2 captured and processed, finger 3 pending
    (so it is offered for resume), made headlessly with the capture controller and runner."""
    from db.engine import connect
    from station.headless import enroll, process_session, wait_all
    from station.pipeline import PipelineRunner

    root = tmp_path_factory.mktemp("processed")
    booth, devices = snapshot_booth()
    controller = CaptureController(devices, station_id="test-booth", operator="pytest",
                                   sessions_root=root / "sessions", roll_frames=10,
                                   timeouts=CaptureTimeouts(10.0, 10.0, 10.0, 5.0),
                                   clock=constant_clock)
    database = connect(f"sqlite:///{root / 'station.sqlite3'}", root / "data")
    try:
        controller.open_devices()
        for role in devices:
            assert controller.supervisor(role).wait_ready(60), role
        controller.start_session("P-0007", [2, 3], session_id="20260302-093000-test-booth")

        class FingerTwo:
            def next_action(self, snap):
                from station.headless import Capture
                return Capture() if snap.cursor is not None and snap.cursor.position == 2 \
                    else None

            def before_capture(self, request, c):
                booth.present(request, devices["phone"].real_url)

            def after_capture(self, outcome, c):
                assert outcome.acknowledged, outcome.message

        enroll(controller, None, FingerTwo())
        with PipelineRunner(database, workers=1, stages=STAGES) as runner:
            assert wait_all(runner, process_session(runner, controller.session_folder), 180)
        controller.close_session()
    finally:
        controller.close()
        database.close()
    return root


def copy_processed(processed: Path, here: Path) -> None:
    for name in ("sessions", "data", "station.sqlite3"):
        src = processed / name
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, here / name)


def make(devices, **overrides):
    from station.tui import make_app
    return make_app(snapshot_config(devices, **overrides))


async def opened(pilot):
    await open_station(pilot, pilot.app)
    await pilot.pause(0.2)


async def into_capture(pilot):
    """Subject form filled and started (the form's own widgets and action: key presses cost
    a second each under Pilot while the booth's threads run, and the Pilot test types)."""
    app = pilot.app
    await opened(pilot)
    app.action_new_session()
    await wait_for(pilot, lambda: type(app.screen).__name__ == "SubjectScreen"
                   and app.screen.query("#pseudonym"), 120, "subject")
    fill_subject(app.screen)
    app.screen.action_start()
    await wait_for(pilot, lambda: app.state.session is not None, 120, "the session")


def fill_subject(screen) -> None:
    screen.query_one("#pseudonym").value = "P-0007"
    screen.query_one("#consent").value = True


def captured(booth, devices, count: int):
    """run_before: into the capture screen, then ``count`` steps captured by Space."""
    async def run(pilot):
        app = pilot.app
        await into_capture(pilot)
        for _ in range(count):
            request = app.state.current_request
            done = app.state.protocol.done
            booth.present(request, devices["phone"].real_url)
            app.action_capture()
            await wait_for(pilot, lambda: app.state.protocol.done > done
                           and not app.state.capture.busy, 120, "the capture")
        key = app.state.capture.request.key
        if app.config.preview != "none" and key.step.startswith("scan"):
            await wait_for(pilot, lambda: key in app.state.previews, 120, "the scan preview")
        await pilot.pause(0.3)
    return run


def shoot(snap_compare, app, run_before) -> bool:
    """The snapshot at SIZE after ``run_before``, with text cursors steady (a blinking cursor
    would be caught on or off)."""
    from textual.widgets import Input

    async def run(pilot):
        await run_before(pilot)
        for widget in pilot.app.screen.query(Input):
            widget.cursor_blink = False
        await pilot.pause(0.1)
    return snap_compare(app, terminal_size=SIZE, run_before=run)


def test_start_screen(snap_compare, here):
    _booth, devices = snapshot_booth()
    assert shoot(snap_compare, make(devices), opened)


def test_subject_screen(snap_compare, here):
    _booth, devices = snapshot_booth()

    async def run(pilot):
        await opened(pilot)
        pilot.app.action_new_session()
        await wait_for(pilot, lambda: type(pilot.app.screen).__name__ == "SubjectScreen"
                       and pilot.app.screen.query("#pseudonym"), 120, "subject")
        fill_subject(pilot.app.screen)
        pilot.app.screen.query_one("#fingers").focus()
    assert shoot(snap_compare, make(devices), run)


def test_capture_screen_scans_judged_phone_step_next(snap_compare, here):
    """Both scans captured: the quality of scan-right, its top view, and the phone link with
    its QR code for the next step (photo-frontal)."""
    booth, devices = snapshot_booth()
    assert shoot(snap_compare, make(devices), captured(booth, devices, 2))


def test_capture_screen_after_the_roll(snap_compare, here):
    """A whole finger captured: the contact sequence's quality and its middle sampled frame;
    the cursor on the next finger."""
    booth, devices = snapshot_booth()
    assert shoot(snap_compare, make(devices, stages=()), captured(booth, devices, 6))


@pytest.mark.skipif(not os.environ.get("FPSTATION_TUI_TIMING"),
                    reason="the device events' timing shows in this picture (it failed on CI): "
                           "set FPSTATION_TUI_TIMING=1")
def test_start_screen_with_lost_and_restored(snap_compare, here):
    """The device list and its events after the scanner was unplugged during a scan."""
    booth, devices = snapshot_booth()

    async def run(pilot):
        import threading

        from station.capture import CaptureStarted
        app = pilot.app
        await into_capture(pilot)
        booth.present(app.state.current_request)
        booth.scanner_emulator.scan_s = 1.0

        def pull():
            unsubscribe()
            booth.unplug("scanner", 0.3)
            booth.scanner_emulator.scan_s = 0.02
        unsubscribe = app.controller.subscribe(
            lambda n: isinstance(n, CaptureStarted) and threading.Timer(0.1, pull).start())
        app.action_capture()
        await wait_for(pilot, lambda: app.state.capture.phase == "acknowledged", 120, "the scan")
        app.action_show("start")
        await pilot.pause(0.3)
    assert shoot(snap_compare, make(devices), run)


def test_skip_dialog(snap_compare, here):
    _booth, devices = snapshot_booth()

    async def run(pilot):
        await into_capture(pilot)
        pilot.app.action_skip_step()
        await wait_for(pilot, lambda: type(pilot.app.screen).__name__ == "SkipModal", 120, "skip")
    assert shoot(snap_compare, make(devices), run)


def test_error_modal(snap_compare, here):
    """A photo step with no phone configured: the failure as a modal (title, one sentence)."""
    _booth, devices = snapshot_booth()
    del devices["phone"]

    async def run(pilot):
        await into_capture(pilot)
        app = pilot.app
        app.action_forward()
        app.action_forward()                      # to photo-frontal
        app.action_capture()
        await wait_for(pilot, lambda: type(pilot.app.screen).__name__ == "ErrorModal", 120,
                       "the error")
    assert shoot(snap_compare, make(devices), run)


def test_help_screen(snap_compare, here):
    _booth, devices = snapshot_booth()

    async def run(pilot):
        await opened(pilot)
        pilot.app.action_help()
    assert shoot(snap_compare, make(devices), run)


def resumed(screen_key: str | None):
    """run_before: accept the offer to resume, then show a screen; with no screen, the offer
    itself, over the start screen once its devices are open."""
    async def run(pilot):
        app = pilot.app
        await wait_for(pilot, lambda: type(app.screen).__name__ == "ResumeModal"
                       and app.screen.query("#resume"), 120,
                       "the offer to resume")
        if screen_key is None:
            await open_station(pilot, app)
            await pilot.pause(0.3)
            return
        app.screen.query_one("#resume").press()
        await wait_for(pilot, lambda: 2 in app.state.processing
                       and app.state.processing[2].finished, 120, "the stored stages")
        app.action_show(screen_key)
        if screen_key == "results":
            await wait_for(pilot, lambda: 2 in app.state.reports, 120, "the results")
        await pilot.pause(0.3)
    return run


@pytest.mark.parametrize("screen_key", [None, "processing", "results", "summary"],
                         ids=["resume-offer", "processing", "results", "summary"])
def test_resumed_session_screens(snap_compare, here, processed, screen_key):
    copy_processed(processed, here)
    _booth, devices = snapshot_booth()
    app = make(devices, offer_resume=True)
    assert shoot(snap_compare, app, resumed(screen_key))
