"""Helpers of the station TUI tests: the emulated booth's content (simulated once per test
process), the app's configuration on it, and Pilot steps that act as the operator and the
subject (keys for the operator, the booth's devices for the subject)."""
from __future__ import annotations

import time
from datetime import datetime, timedelta, timezone
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

from station.booth import PhantomBooth, simulate_content
from station.capture import CaptureTimeouts
from station.tui import TuiConfig

T0 = datetime(2026, 3, 2, 9, 30, 0, tzinfo=timezone.utc)
SEED = 7


@lru_cache(maxsize=None)
def finger_content(position: int = 2):
    """One phantom finger (small profile, seed 7), simulated once per test process."""
    return simulate_content(SEED, position, "small")


class FixedClock:
    """A station clock that starts at T0 and advances one second per reading."""

    def __init__(self, start: datetime = T0):
        self.now = start

    def __call__(self) -> datetime:
        self.now += timedelta(seconds=1)
        return self.now


def booth_for(positions=(2, 3), *, scan_s: float = 0.02) -> PhantomBooth:
    """A booth whose every finger shows the same simulated content (one simulation)."""
    content = finger_content(2)
    return PhantomBooth(SEED, positions, "small", scan_s=scan_s,
                        prepared={p: content for p in positions})


def config_for(tmp_path: Path, devices, **overrides) -> TuiConfig:
    """The app's configuration for a test: temporary SQLite and sessions, short timings."""
    ids = iter(f"20260302-0930{n:02d}-test-booth" for n in range(100))
    values = dict(devices=devices, database=f"sqlite:///{tmp_path / 'station.sqlite3'}",
                  data_dir=tmp_path / "data", sessions_root=tmp_path / "sessions",
                  operator="", station_id="test-booth", config_source="pytest", workers=1,
                  roll_frames=10, timeouts=CaptureTimeouts(10.0, 10.0, 10.0, 5.0),
                  clock=FixedClock(), session_ids=lambda: next(ids), preview="halfcell",
                  fingers=(2, 3), pedal_poll_s=0.2)
    values.update(overrides)
    return TuiConfig(**values)


async def wait_for(pilot, condition, timeout: float = 30.0, what: str = "a condition"):
    """Let the app run until ``condition()`` is true (fails after ``timeout`` seconds)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        await pilot.pause(0.05)
    app = pilot.app
    cap = app.state.capture
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (screen "
                         f"{type(app.screen).__name__}, capture {cap.phase}: {cap.message!r}, "
                         f"devices {[(r, d.state) for r, d in app.state.devices.items()]})")


async def type_text(pilot, text: str) -> None:
    await pilot.press(*text)


async def open_station(pilot, app, timeout: float = 60.0) -> None:
    """Wait until the devices are open and the database and runner are ready."""
    await wait_for(pilot, lambda: app.runner is not None and app.state.devices and all(
        d.state in ("ready", "busy") for d in app.state.devices.values()), timeout,
        "the devices and the database")


async def start_session(pilot, app, operator: str = "pytest", subject: str = "P-0007") -> None:
    """Start screen -> subject screen -> capture screen, by keys (fingers: the default)."""
    await pilot.click("#operator")
    await type_text(pilot, operator)
    await pilot.press("enter")
    await wait_for(pilot, lambda: type(app.screen).__name__ == "SubjectScreen", 5,
                   "the subject screen")
    await type_text(pilot, subject)
    await pilot.press("enter")          # to the consent box
    await pilot.press("space")          # tick it
    await pilot.press("ctrl+s")
    await wait_for(pilot, lambda: app.state.session is not None, 10, "the session")


def request_for(key, modality, retake: bool = False):
    """What the booth needs to put a finger on a device (position, step, modality)."""
    return SimpleNamespace(position=key.position, step=key.step, modality=modality,
                           is_retake=retake)


def acks(app) -> int:
    snap = app.state.protocol
    return 0 if snap is None else sum(v.attempts for v in snap.steps)


async def capture_current(pilot, app, booth, *, key: str = "space", pedal: bool = False,
                          timeout: float = 30.0):
    """The subject presents the finger the current step asks for; the operator captures it
    (Space, or the pedal); waits for the acknowledgement."""
    request = app.state.current_request
    assert request is not None, "nothing to capture"
    before = app.state.capture.capture_ids, app.state.capture.request
    if request.modality.value != "photo":
        booth.present(request, app.controller.phone_url)
    if pedal:
        booth.press_pedal()
    else:
        await pilot.press(key)
    if request.modality.value == "photo":
        await wait_for(pilot, lambda: app.state.capture.busy, 10, "the photo wait")
        booth.present(request, app.controller.phone_url)
    await wait_for(pilot, lambda: app.state.capture.phase == "acknowledged" and (
        app.state.capture.capture_ids, app.state.capture.request) != before, timeout,
        f"the acknowledgement of {request.position} {request.step}")
    return app.state.capture
