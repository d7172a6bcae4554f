"""``fpstation replay --tui``: a session recorded on the emulated booth (with a retake and a
skipped step) is played back in the operator's screens; the new session holds the same
captures (bytes and hashes, retaken ones included), the same skip with its reason, is
finished, and its finger is processed."""
from __future__ import annotations

import asyncio

from core.session import read_session
from station.capture import CaptureController, CaptureTimeouts
from station.headless import Capture, GoTo, Skip, enroll
from station.tui import make_app
from station.tui.replay import replay_config
from tests.tui_support import T0, booth_for, wait_for

SKIP_REASON = "bandage on the finger"


class Recorded:
    """The recorded operator: scans, a retake of scan-left after scan-right, the frontal photo,
    photo-left skipped with a reason, photo-right, the roll."""

    def __init__(self, booth, controller):
        self.booth, self.controller = booth, controller
        self.plan = [Capture(), Capture(), GoTo(2, "scan-left"), Capture(), Capture(),
                     Skip(SKIP_REASON), Capture(), Capture()]

    def next_action(self, snap):
        return self.plan.pop(0) if self.plan else None

    def before_capture(self, request, controller):
        self.booth.present(request, controller.phone_url)

    def after_capture(self, outcome, controller):
        assert outcome.acknowledged, outcome.message


def record(root):
    booth = booth_for((2,))
    controller = CaptureController(booth.devices(), station_id="test-booth", operator="pytest",
                                   sessions_root=root, roll_frames=10,
                                   timeouts=CaptureTimeouts(10.0, 10.0, 10.0, 5.0))
    try:
        controller.open_devices()
        for role in ("scanner", "contact", "phone"):
            assert controller.supervisor(role).wait_ready(60), role
        controller.start_session("P-0042", [2], session_id="20260302-093000-recorded")
        enroll(controller, None, Recorded(booth, controller))
        folder = controller.session_folder
        controller.finish_session()
        return folder
    finally:
        controller.close()


def steps_of(session):
    return {s.name: (s.status.value, s.reason, len(s.captures))
            for f in session.fingers for s in f.steps}


def test_replay_in_the_tui_repeats_the_recorded_session(tmp_path):
    recorded_folder = record(tmp_path / "recorded")
    recorded = read_session(recorded_folder, verify=True)
    assert steps_of(recorded)["scan-left"] == ("done", None, 2)

    config = replay_config(recorded_folder, database=f"sqlite:///{tmp_path / 'db.sqlite3'}",
                           data_dir=tmp_path / "data", sessions_root=tmp_path / "replayed",
                           workers=1, preview="halfcell", clock=lambda: T0)
    assert config.replay.session_id == "20260302-093000-recorded-replay-20260302093000"
    app = make_app(config)

    async def run():
        async with app.run_test(size=(140, 44)) as pilot:
            await wait_for(pilot, lambda: app.state.session is not None
                           and app.state.session.finished, 120, "the replayed session")
            assert type(app.screen).__name__ == "SummaryScreen"
            await wait_for(pilot, lambda: 2 in app.state.processing
                           and app.state.processing[2].finished, 180, "the processing")
            states = dict((k, s) for k, s, _p, _m in app.state.processing[2].stages)
            assert states["unwrap"] == "done" and states["extract"] == "done", states
            await pilot.press("ctrl+q")

    asyncio.run(run())
    replayed = read_session(tmp_path / "replayed" / config.replay.session_id, verify=True)
    assert replayed.manifest.finished is not None
    assert steps_of(replayed) == steps_of(recorded)
    assert sorted(c.sha256 for c in replayed.captures(include_retaken=True)) == \
        sorted(c.sha256 for c in recorded.captures(include_retaken=True))
