"""The station TUI driven by Pilot (``App.run_test``) on the emulated booth: a complete
enrollment of two fingers with a retake, a skipped step with its reason, the scanner unplugged
and restored mid-capture and a refused phone upload; processing overlaps the next finger;
results, summary and export; every capture on disk and verified."""
from __future__ import annotations

import asyncio
import threading

from core.capture import CaptureModality
from core.session import read_session
from station.capture import CaptureStarted
from station.results import session_results
from station.tui.screens.modals import SKIP_REASONS
from tests.tui_support import (booth_for, capture_current, config_for, open_station,
                               request_for, start_session, wait_for)


def visible(app, selector: str) -> str:
    """The text one widget shows now (its rendered lines)."""
    from textual.geometry import Region
    widget = app.screen.query_one(selector)
    lines = widget.render_lines(Region(0, 0, widget.size.width, widget.size.height))
    return "\n".join(line.text for line in lines)


def test_enrollment_of_two_fingers(tmp_path, monkeypatch):
    from station.tui import make_app
    monkeypatch.chdir(tmp_path)
    booth = booth_for((2, 3))
    app = make_app(config_for(tmp_path, booth.devices()))

    async def run():
        async with app.run_test(size=(140, 44)) as pilot:
            await open_station(pilot, app)
            await start_session(pilot, app)
            assert type(app.screen).__name__ == "CaptureScreen"
            snap = app.state.protocol
            assert snap.fingers == (2, 3) and snap.cursor.step == "scan-left"

            # finger 2, scan-left by the pedal, then a retake (r) of it
            first = await capture_current(pilot, app, booth, pedal=True)
            assert first.request.step == "scan-left"
            verdict = " PASS " if first.quality.verdict == "pass" else " RETAKE "
            assert f"scan-left: {verdict}" in visible(app, "#quality")   # the verdict judged
            last = app.state.protocol.last
            booth.present(request_for(last, CaptureModality.SCAN_3D, retake=True))
            await pilot.press("r")
            await wait_for(pilot, lambda: app.state.capture.phase == "acknowledged"
                           and app.state.capture.request.is_retake, 20, "the retake")
            assert app.state.protocol.step(2, "scan-left").attempts == 2

            # scan-right: the scanner's cable is pulled during the scan and comes back
            booth.present(app.state.current_request)
            booth.scanner_emulator.scan_s = 1.0          # a slow scan, to pull the cable in it
            unsubscribe = app.controller.subscribe(lambda note: isinstance(
                note, CaptureStarted) and threading.Timer(0.1, pull_cable).start())

            def pull_cable():
                unsubscribe()
                booth.unplug("scanner", 0.3)
                booth.scanner_emulator.scan_s = 0.02

            await pilot.press("space")
            await wait_for(pilot, lambda: app.state.capture.phase == "acknowledged", 30,
                           "the scan after the reconnection")
            events = [(e.role, e.event) for e in app.state.device_events]
            assert ("scanner", "lost") in events and ("scanner", "restored") in events
            assert app.state.capture.request.step == "scan-right"

            # photo-frontal: first upload refused (not an image), then the real one
            assert app.state.current_request.step == "photo-frontal"
            await pilot.press("space")
            await wait_for(pilot, lambda: app.state.capture.busy, 5, "the photo wait")
            assert app.state.phone_url and "token=" in app.state.phone_url
            phone = visible(app, "#phone")
            assert app.state.phone_url in "".join(line.strip() for line in phone.splitlines())
            assert "█" in phone                                        # and its QR code
            booth.reject_upload(app.controller.phone_url)
            await wait_for(pilot, lambda: app.state.rejections, 10, "the refusal")
            assert "Last upload refused (415" in visible(app, "#rejections")
            assert app.state.capture.busy                              # still waiting
            booth.present(app.state.capture.request, app.controller.phone_url)
            await wait_for(pilot, lambda: app.state.capture.phase == "acknowledged", 20,
                           "the good photo")

            for _ in range(3):                                         # photos, then the roll
                await capture_current(pilot, app, booth)
            await wait_for(pilot, lambda: 2 in app.state.processing, 10, "finger 2 submitted")

            # finger 3: scan-left skipped with a reason (the skip dialog)
            assert app.state.current_request.position == 3
            await pilot.press("s")
            await wait_for(pilot, lambda: type(app.screen).__name__ == "SkipModal", 5, "dialog")
            await pilot.press("down", "enter")     # the list's second reason
            await wait_for(pilot, lambda: app.state.protocol.step(3, "scan-left").status.value
                           == "skipped", 5, "the skip")
            assert app.state.protocol.step(3, "scan-left").reason == SKIP_REASONS[1]
            # finger 2 is still being processed while finger 3 is captured
            assert not app.state.processing[2].finished, app.state.processing[2]
            for _ in range(5):
                await capture_current(pilot, app, booth)
            assert app.state.protocol.complete

            # the processing screen shows both fingers; wait for the pipeline
            await pilot.press("f4")
            await wait_for(pilot, lambda: type(app.screen).__name__ == "ProcessingScreen", 5,
                           "the processing screen")
            await wait_for(pilot, lambda: 3 in app.state.processing and not
                           app.state.processing_active(), 180, "the pipeline")
            assert len(app.screen.query("FingerProgress")) == 2

            # summary: the skip reason; finish; export
            await pilot.press("f6")
            await wait_for(pilot, lambda: type(app.screen).__name__ == "SummaryScreen", 5,
                           "the summary")
            assert SKIP_REASONS[1] in visible(app, "#summary-table")
            await pilot.press("f")
            await wait_for(pilot, lambda: app.state.session.finished, 5, "finish")
            await pilot.press("e")
            await wait_for(pilot, lambda: type(app.screen).__name__ == "ExportModal", 5,
                           "the export dialog")
            await pilot.press("enter")
            await wait_for(pilot, lambda: app.state.export_text.startswith("Exported"), 60,
                           "the export")

            # results of finger 2
            await pilot.press("f5")
            await wait_for(pilot, lambda: 2 in app.state.reports, 20, "the results")
            await pilot.pause(0.2)
            table = visible(app, "#results-table")
            assert "unwrapped scans" in table and "templates" in table
            folder = app.state.session.folder
            session_uid = app.state.session.session_id
            await pilot.press("ctrl+q")
        return folder, session_uid

    folder, session_uid = asyncio.run(run())
    session = read_session(folder, verify=True)             # every file re-hashed
    assert session.manifest.finished is not None
    assert session.finger(3).step("scan-left").reason == SKIP_REASONS[1]
    assert (tmp_path / "export-P-0007").is_dir()
    from sqlalchemy import select

    from db.engine import connect
    from db.models import Subject
    database = connect(f"sqlite:///{tmp_path / 'station.sqlite3'}", tmp_path / "data")
    try:
        results = session_results(database, session_uid)
        assert [r.position for r in results] == [2, 3]
        assert len(results[0].stage("unwrap-generic").rows) == 2
        assert len(results[1].stage("unwrap-generic").rows) == 1     # its scan-left skipped
        assert all(r.stage("extract") is not None for r in results)
        assert results[0].retakes == 1                                # the retaken scan
        with database.read_session() as s:
            subject = s.scalar(select(Subject).where(Subject.pseudonym == "P-0007"))
            assert subject.consent is True and subject.consent_at is not None
    finally:
        database.close()
