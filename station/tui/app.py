"""The operator's station as a Textual app: screens over one :class:`StationState`, the capture
controller and the pipeline runner behind them, every blocking call on a worker thread.

Threads never touch a widget: controller notifications and pipeline events are posted as
messages (``station.tui.messages``) and folded into the state on the UI's thread, then the
visible screen redraws. Build it with :func:`make_app` (docs/station.md).
"""
from __future__ import annotations

import asyncio
import logging
import threading
from pathlib import Path
from typing import Iterable

from textual import work
from textual.app import App, SystemCommand
from textual.binding import Binding
from textual.css.query import NoMatches
from textual.screen import Screen
from textual.worker import Worker, WorkerState

from core.capture import CaptureModality
from core.errors import FpstationError
from station import capture as notes
from station.capture import CaptureController, ControllerBusyError, unfinished_sessions
from station.pipeline import STAGE_ORDER, PipelineRunner, StageState, stage_infos
from station.tui import collector
from station.tui.config import TuiConfig
from station.tui.messages import (ControllerNote, DevicesRefreshed, ExportDone, ReplayStep,
                                  ResumeOffer, StageNote, StationOpened, StationProblem)
from station.tui.screens.base import StationScreen
from station.tui.screens.capture import CaptureScreen
from station.tui.screens.help import HelpScreen
from station.tui.screens.modals import (ConfirmModal, ErrorModal, ExportModal, ResumeModal,
                                        SkipModal)
from station.tui.screens.processing import ProcessingScreen
from station.tui.screens.results import ResultsScreen
from station.tui.screens.start import StartScreen
from station.tui.screens.subject import SubjectChoice, SubjectScreen
from station.tui.screens.summary import SummaryScreen
from station.tui.state import StationState, finger_label
from station.tui.widgets.redraw import Throttle

log = logging.getLogger(__name__)

__all__ = ["StationApp", "make_app", "SCREEN_NAMES"]

#: Installed screens by name (F2..F6 and the palette switch between them).
SCREEN_NAMES = {"start": StartScreen, "subject": SubjectScreen, "capture": CaptureScreen,
                "processing": ProcessingScreen, "results": ResultsScreen,
                "summary": SummaryScreen}

#: Seconds between two redraws for a running stage's progress (state changes draw at once).
PROGRESS_REDRAW_S = 0.2

#: What a failed capture's modal says, by outcome kind: the title (the text is the message).
FAILURE_TITLES = {"timeout": "Nothing arrived in time", "lost": "A device did not come back",
                  "error": "The capture could not be recorded"}


class StationApp(App):
    """The enrollment station (start it with :func:`make_app`)."""

    TITLE = "fpstation"
    SUB_TITLE = "enrollment station"
    BINDINGS = [
        Binding("f1,question_mark", "help", "Help"),
        Binding("f2", "show('start')", "Start"),
        Binding("f3", "show('capture')", "Capture"),
        Binding("f4", "show('processing')", "Processing"),
        Binding("f5", "show('results')", "Results"),
        Binding("f6", "show('summary')", "Summary"),
        Binding("ctrl+q", "quit", "Quit", priority=True),
    ]

    def __init__(self, config: TuiConfig):
        super().__init__()
        self.config = config
        self.state = StationState(config.clock)
        self.controller: CaptureController | None = None
        self.runner: PipelineRunner | None = None
        self.database = None
        self.stages = config.stages if config.stages is not None else STAGE_ORDER
        self.stage_infos = stage_infos(self.stages)
        self.workers_count = config.workers
        if config.sessions_root is not None:
            self.sessions_root = Path(config.sessions_root)
        else:
            from core.paths import user_folder
            self.sessions_root = user_folder("data") / "sessions"
        self._stop = threading.Event()
        self._station_closed = False
        self._loading: set[int] = set()
        self._progress = Throttle(self, PROGRESS_REDRAW_S, self._redraw)
        self.title = f"fpstation · {config.station_name}"
        # Textual replaces sys.stderr once it runs, and multiprocessing's resource tracker
        # (started with the runner's first queue) passes sys.stderr's descriptor to its
        # process: start the tracker now, while the descriptor is real.
        from multiprocessing import resource_tracker
        resource_tracker.ensure_running()

    @property
    def worker_processes(self) -> int:
        """The pipeline's worker processes (``workers`` is Textual's worker manager)."""
        return self.runner.workers if self.runner is not None else (self.workers_count or 0)

    # -- life -----------------------------------------------------------------------------

    def on_mount(self) -> None:
        collector.install()
        for name, cls in SCREEN_NAMES.items():
            self.install_screen(cls(), name)
        self.push_screen("start")
        try:
            self.controller = CaptureController(
                self.config.devices, station_id=self.config.station_id,
                operator=self.config.operator or "operator", sessions_root=self.sessions_root,
                roll_frames=self.config.roll_frames, timeouts=self.config.timeouts,
                clock=self.config.clock)
        except FpstationError as exc:
            self.state.devices_opening = False
            self._problem("The station configuration is wrong", str(exc))
            return
        self.controller.subscribe(self._on_controller_thread)
        self.open_station()

    def _on_controller_thread(self, note) -> None:
        """Controller callback (any thread): hand the notification to the UI's thread."""
        if not self._station_closed:
            self.post_message(ControllerNote(note))

    def _on_runner_thread(self, event) -> None:
        if not self._station_closed:
            self.post_message(StageNote(event))

    @work(thread=True, group="station", exit_on_error=False)
    def open_station(self) -> None:
        """Open the devices (absent ones keep being retried), connect the database, start the
        runner, look for unfinished sessions (worker thread)."""
        problem = None
        try:
            devices = self.controller.open_devices()
        except FpstationError as exc:
            devices, problem = {}, ("A device cannot be used", str(exc))
        phone_url = self.controller.phone_url
        url = ""
        try:
            from sqlalchemy.engine import make_url

            from db.engine import connect
            self.database = connect(self.config.database, self.config.data_dir)
            url = make_url(self.database.url).render_as_string(hide_password=True)
            self.runner = PipelineRunner(self.database, workers=self.config.workers,
                                         stages=self.stages)
            self.runner.subscribe(self._on_runner_thread)
        except FpstationError as exc:
            problem = ("The database cannot be opened", str(exc))
        if self._station_closed:
            return
        self.post_message(StationOpened(devices, phone_url, url))
        if problem:
            self.post_message(StationProblem(*problem))
        if "trigger" in devices:
            self.pedal_loop()
        if self.config.replay is not None:
            return
        if self.config.offer_resume:
            self.post_message(ResumeOffer(unfinished_sessions(self.sessions_root)))

    @work(thread=True, group="pedal", exit_on_error=False)
    def pedal_loop(self) -> None:
        """Wait for pedal presses until the app closes (the controller emits PedalPressed)."""
        while not self._stop.is_set():
            try:
                self.controller.wait_pedal(self.config.pedal_poll_s)
            except FpstationError as exc:
                log.warning("pedal: %s", exc)
                self._stop.wait(self.config.pedal_poll_s)

    def on_unmount(self) -> None:
        self.shutdown()
        collector.uninstall()

    def shutdown(self) -> None:
        """Stop the pedal thread, close the devices (the session stays resumable), stop the
        runner (stages not finished run again on resume) and the database. Blocks."""
        if self._station_closed:
            return
        self._station_closed = True
        self._stop.set()
        if self.controller is not None:
            self.controller.cancel()
            self.controller.close()
        if self.runner is not None:
            self.runner.close(cancel=True)
        if self.database is not None:
            self.database.close()

    async def action_quit(self) -> None:
        active = self.state.processing_active()
        if active and not self._station_closed:
            names = ", ".join(finger_label(p) for p in active)
            self.push_screen(ConfirmModal(
                "Processing is still running",
                f"{names}: stages not stored yet run again when the session is resumed. "
                "Quit now?", yes="Quit", no="Stay"), self._quit_confirmed)
            return
        await self._quit()

    def _quit_confirmed(self, yes: bool | None) -> None:
        if yes:
            self.run_worker(self._quit(), group="quit", exclusive=True)

    async def _quit(self) -> None:
        self.notify("Closing the devices and the pipeline…", timeout=3)
        await asyncio.to_thread(self.shutdown)
        self.exit()

    # -- drawing --------------------------------------------------------------------------

    def _redraw(self, changed: frozenset[str]) -> None:
        if not changed or self._station_closed:
            return
        if changed & {"processing", "session"}:
            queue = self.get_screen("processing")
            if queue.is_mounted and queue is not self.screen:
                queue.sync_rows(self.state)     # F4 then shows them without building them
        for screen in reversed(self.screen_stack):
            if isinstance(screen, StationScreen):
                if screen.is_mounted:
                    try:
                        screen.render_state(self.state, changed)
                    except NoMatches:      # the screen is being built or taken down
                        pass
                break

    def _problem(self, title: str, text: str) -> None:
        self.push_screen(ErrorModal(title, text))

    # -- messages from the threads ----------------------------------------------------------

    def on_station_opened(self, message: StationOpened) -> None:
        changed = self.state.set_devices(message.devices)
        changed |= self.state.set_phone_url(message.phone_url)
        changed |= self.state.set_database(message.database)
        self._redraw(changed)
        collector.collect_all()           # the station's libraries are loaded: freeze them
        self.set_interval(2.0, self.refresh_devices)
        if self.config.replay is not None:
            self._start_replay()

    def on_worker_state_changed(self, event: Worker.StateChanged) -> None:
        """A worker that raised: logged with its traceback, and the operator is told."""
        if event.state == WorkerState.ERROR:
            error = event.worker.error
            log.error("worker %s failed", event.worker.name, exc_info=error)
            self._problem("Something went wrong inside the station", _failure(
                error, "note what you did and tell the station's maintainer (the log has the "
                       "details)"))

    def on_station_problem(self, message: StationProblem) -> None:
        self._problem(message.title, message.text)

    def on_resume_offer(self, message: ResumeOffer) -> None:
        if message.sessions and self.state.session is None:
            self.push_screen(ResumeModal(message.sessions), self._resume_chosen)
        elif not message.sessions and message.asked:
            self.notify("No unfinished session to resume.")

    @work(thread=True, group="devices", exclusive=True, exit_on_error=False)
    def refresh_devices(self) -> None:
        if self.controller is None or self._station_closed:
            return
        try:
            statuses = self.controller.device_states()
            phone = self.controller.phone_url
        except FpstationError:
            return
        self.post_message(DevicesRefreshed(statuses, phone))

    def on_devices_refreshed(self, message: DevicesRefreshed) -> None:
        self._redraw(self.state.set_devices(message.devices)
                     | self.state.set_phone_url(message.phone_url))

    def on_controller_note(self, message: ControllerNote) -> None:
        note = message.note
        changed = self.state.apply(note)
        if isinstance(note, notes.FingerCaptured):
            self._submit(note.folder, note.position)
        elif isinstance(note, notes.SessionStarted) and note.resumed:
            self._resubmit(note.folder)
        elif isinstance(note, notes.StepSkipped):
            self._replay_next()
        elif isinstance(note, notes.PedalPressed):
            self.action_capture()
        elif isinstance(note, notes.CaptureFailed) and note.kind in FAILURE_TITLES:
            self._problem(FAILURE_TITLES[note.kind], note.message)
        elif isinstance(note, notes.DeviceChanged) and note.role == "phone":
            changed |= self.state.set_phone_url(self.controller.phone_url)
        self._redraw(changed)
        if isinstance(note, notes.SessionFinished):
            collector.collect_all()       # between subjects: a pause does not matter

    def on_stage_note(self, message: StageNote) -> None:
        event = message.event
        if self.state.session is None or event.session_id not in ("", self.state.session.session_id):
            return
        finger = self.state.processing.get(event.position)
        was = next((s for k, s, _p, _m in finger.stages if k == event.stage), None) \
            if finger is not None else None
        changed = self.state.apply(event)
        if event.state == was == StageState.RUNNING:
            # a running stage's progress: drawn at most every PROGRESS_REDRAW_S (a stage may
            # report per image); the state is current at once for everything that reads it
            self._progress.note(changed)
            return
        self._redraw(changed)

    def on_export_done(self, message: ExportDone) -> None:
        if message.error:
            self._redraw(self.state.set_export(f"Export failed: {message.error}"))
            self._problem("The export did not finish", message.error)
            return
        s = message.summary
        self._redraw(self.state.set_export(
            f"Exported to {s.path}: {s.files} files, {s.templates} templates, "
            f"{s.bytes / 1e6:.1f} MB" + (f"; problems: {'; '.join(s.problems)}" if s.problems
                                        else "")))
        self.notify(f"Export written to {s.path}")

    # -- processing ---------------------------------------------------------------------------

    def _submit(self, folder: Path, position: int) -> None:
        if self.runner is None:
            self._problem("Processing is not available",
                          "The database is not open, so the finger cannot be processed; fix the "
                          "database setting and resume the session.")
            return
        job = self.runner.submit(folder, position)
        self._redraw(self.state.set_processing(position, job, self.runner.job_state(job)))

    def _resubmit(self, folder: Path) -> None:
        """A resumed session: every finished finger goes to the runner again (stages already
        stored by the earlier run show as stored and are not run again)."""
        if self.runner is None:
            return
        from station.headless import process_session
        changed = frozenset()
        for job in process_session(self.runner, folder):
            finger = self.runner.job_state(job)
            changed |= self.state.set_processing(finger.position, job, finger)
        self._redraw(changed)

    def action_cancel_processing(self) -> None:
        active = self.state.processing_active()
        if not active:
            self.notify("Nothing is being processed.")
            return
        for p in active:
            self.runner.cancel(self.state.jobs[p])
        self.notify(f"Processing cancelled for {', '.join(finger_label(p) for p in active)}.")

    def load_report(self, position: int, *, force: bool = False) -> None:
        if self.database is None or self.state.session is None:
            return
        if position in self._loading and not force:
            return
        self._loading.add(position)
        self._read_report(position, self.state.session.session_id)

    @work(thread=True, group="report", exit_on_error=False)
    def _read_report(self, position: int, session_uid: str) -> None:
        from station.tui.report import FigureRow, FingerReport, finger_report
        try:
            report = finger_report(self.database, session_uid, position, self.stage_infos)
        except Exception as exc:   # a report that cannot be read must not stop the station
            log.exception("results of finger %d", position)
            # shown in place of the figures, and not read again at each redraw (each stage
            # event would retry and notify again) until Ctrl+R or a stage's next result
            why = f"cannot be read: {exc}; Ctrl+R on the results screen reads them again"
            report = FingerReport(int(position), (FigureRow("results", "-", why),))
            self.call_from_thread(self.notify, f"Results of {finger_label(position)} {why}",
                                  severity="error")
        self.call_from_thread(self._report_read, position, session_uid, report)

    def _report_read(self, position: int, session_uid: str, report) -> None:
        self._loading.discard(position)
        if self.state.session is None or self.state.session.session_id != session_uid:
            return
        self._redraw(self.state.set_report(position, report))

    # -- actions: navigation ----------------------------------------------------------------

    def action_show(self, name: str) -> None:
        if name not in SCREEN_NAMES:
            return
        if isinstance(self.screen, SCREEN_NAMES[name]):
            return
        while len(self.screen_stack) > 1 and not isinstance(self.screen, StationScreen):
            self.pop_screen()
        self.switch_screen(name)

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def get_system_commands(self, screen: Screen) -> Iterable[SystemCommand]:
        yield from super().get_system_commands(screen)
        yield SystemCommand("Help", "Keys and the capture protocol", self.action_help)
        for name, title in (("start", "Start screen: operator and devices"),
                            ("capture", "Capture screen"), ("processing", "Processing queue"),
                            ("results", "Results per finger"),
                            ("summary", "Session summary and export")):
            yield SystemCommand(title.split(":")[0], title,
                                lambda name=name: self.action_show(name))
        yield SystemCommand("New session", "Enroll a new subject", self.action_new_session)
        yield SystemCommand("Resume session", "Resume an unfinished session",
                            self.action_offer_resume)
        if self.state.session is not None:
            yield SystemCommand("Capture", "Capture the current step", self.action_capture)
            yield SystemCommand("Retake", "Retake the last capture", self.action_retake)
            yield SystemCommand("Skip step", "Skip the current step with a reason",
                                self.action_skip_step)
            yield SystemCommand("Skip finger", "Skip every remaining step of the finger",
                                self.action_skip_finger)
            yield SystemCommand("Export", "Export the subject's records", self.action_export)
            yield SystemCommand("Finish session", "Finish the session",
                                self.action_finish_session)
        for p in self.state.processing_active():
            yield SystemCommand(f"Cancel processing of {finger_label(p)}",
                                "Stop its stages (they run again when the session is resumed)",
                                lambda p=p: self.runner.cancel(self.state.jobs[p]))

    # -- actions: sessions ------------------------------------------------------------------

    def _need_controller(self) -> bool:
        if self.controller is None:
            self._problem("The station is not ready",
                          "The device configuration could not be read; fix it and start again.")
            return False
        if any(w.group == "resume-session" and not w.is_finished for w in self.workers):
            self.notify("A session is being resumed: its captures are being checked.")
            return False
        return True

    def action_new_session(self) -> None:
        if not self._need_controller():
            return
        if self.state.session is not None and not self.state.session.finished:
            self._problem("A session is open",
                          "Finish it on the summary screen (F6) or press N there for the next "
                          "subject before starting another.")
            return
        start = self.get_screen("start")
        operator = start.operator if start.is_mounted else self.config.operator
        if not operator:
            self.action_show("start")
            self._problem("Who is operating?",
                          "Type your name or operator code on the start screen, then start the "
                          "session.")
            return
        self.controller.operator = operator
        if self.state.session is not None:
            self._redraw(self.state.close_session())
        subject = self.get_screen("subject")
        self.action_show("subject")
        if subject.is_mounted:
            subject.reset()

    def start_session(self, choice: SubjectChoice) -> None:
        ids = self.config.session_ids
        try:
            self.controller.start_session(choice.pseudonym, choice.fingers,
                                          session_id=ids() if ids is not None else None)
        except FpstationError as exc:
            self._problem("The session cannot start", str(exc))
            return
        self.record_consent(choice.pseudonym)
        self.action_show("capture")

    @work(thread=True, group="consent", exit_on_error=False)
    def record_consent(self, pseudonym: str) -> None:
        """Store the subject's consent with its time (the session's file has no place for it)."""
        if self.database is None:
            return
        try:
            from station.tui.consent import record_consent
            record_consent(self.database, pseudonym, self.state.clock())
        except Exception as exc:
            log.exception("consent of %s", pseudonym)
            self.post_message(StationProblem("The consent was not stored", _failure(
                exc, "note it on paper and tell the data manager")))

    def action_offer_resume(self) -> None:
        if not self._need_controller():
            return
        if self.state.session is not None and not self.state.session.finished:
            self._problem("A session is open",
                          "Finish it on the summary screen (F6) before resuming another.")
            return
        self._find_unfinished()

    @work(thread=True, group="resume", exclusive=True, exit_on_error=False)
    def _find_unfinished(self) -> None:
        self.post_message(ResumeOffer(unfinished_sessions(self.sessions_root), asked=True))

    def _resume_chosen(self, folder: Path | None) -> None:
        if folder is None:
            return
        start = self.get_screen("start")
        if start.is_mounted and start.operator:
            self.controller.operator = start.operator
        if self.state.session is not None:
            self._redraw(self.state.close_session())
        self.resume_session(folder)

    @work(thread=True, group="resume-session", exclusive=True, exit_on_error=False)
    def resume_session(self, folder: Path) -> None:
        """Resume ``folder`` (worker thread: every capture file is hashed again first, which
        takes seconds for a long session); SessionStarted reaches the UI as a notification."""
        try:
            self.controller.resume_session(folder)
        except FpstationError as exc:
            self.post_message(StationProblem("The session cannot be resumed", str(exc)))
            return
        if not self._station_closed:
            self.call_from_thread(self.action_show, "capture")

    def action_finish_session(self) -> None:
        snap = self.state.protocol
        if snap is None or self.state.session is None:
            self.notify("No session is open.")
            return
        if self.state.session.finished:
            self.notify("The session is finished: press N for the next subject.")
            return
        if self.state.capture_busy:
            self.notify("A capture is in progress: wait for it or press Escape.",
                        severity="warning")
            return
        if not snap.complete:
            pending = snap.total - snap.done - snap.skipped
            self.push_screen(ConfirmModal(
                "Steps are still pending",
                f"{pending} steps were neither captured nor skipped; finish anyway (they stay "
                "pending in the record and the session cannot be resumed)?",
                yes="Finish", no="Go back"),
                lambda yes: yes and self._finish(force=True))
            return
        self._finish(force=False)

    def _finish(self, *, force: bool) -> None:
        try:
            self.controller.finish_session(force=force)
        except FpstationError as exc:
            self._problem("The session cannot be finished", str(exc))
            return
        self.notify("Session finished.")

    def action_next_subject(self) -> None:
        session = self.state.session
        if session is not None and not session.finished:
            self.push_screen(ConfirmModal(
                "The session is not finished",
                "Close it without finishing? It can be resumed at the next start.",
                yes="Close", no="Stay"), lambda yes: yes and self._next_subject())
            return
        self._next_subject()

    def _next_subject(self) -> None:
        if self.state.session is not None and not self.state.session.finished:
            try:
                self.controller.close_session()
            except FpstationError as exc:
                self._problem("The session cannot be closed", str(exc))
                return
        self._redraw(self.state.close_session())
        collector.collect_all()           # between subjects: a pause does not matter
        self.action_new_session()

    def action_export(self) -> None:
        session = self.state.session
        if session is None or self.database is None:
            self.notify("Open a session first; the export is of its subject's records.")
            return
        default = Path.cwd() / f"export-{session.subject}"
        self.push_screen(ExportModal(default), self._export_to)

    def _export_to(self, folder: Path | None) -> None:
        if folder is None:
            return
        self._redraw(self.state.set_export(f"Exporting to {folder}…"))
        self.run_export(folder, self.state.session.folder, self.state.session.subject)

    @work(thread=True, group="export", exclusive=True, exit_on_error=False)
    def run_export(self, folder: Path, session_folder: Path, subject: str) -> None:
        try:
            from db.export import ExportOptions, export
            from db.sync import sync_session
            sync_session(self.database, session_folder)
            summary = export(self.database, ExportOptions(out=folder, subjects=[subject]))
        except FpstationError as exc:
            self.post_message(ExportDone(error=str(exc)))
            return
        self.post_message(ExportDone(summary))

    # -- actions: capturing -----------------------------------------------------------------

    def _guarded(self, call) -> bool:
        """Run a quick controller call on the UI's thread; errors reach the operator."""
        try:
            call()
        except ControllerBusyError:
            self.notify("A capture is in progress: wait for it or press Escape.",
                        severity="warning")
            return False
        except FpstationError as exc:
            self._problem("Not possible now", str(exc))
            return False
        return True

    def _session_ready(self) -> bool:
        if self.controller is None or self.state.session is None or self.state.session.finished:
            self.notify("Start or resume a session first (F2).", severity="warning")
            return False
        return True

    def action_capture(self) -> None:
        if not self._session_ready():
            return
        if self.state.capture_busy:
            self.notify("A capture is in progress: wait for it or press Escape.",
                        severity="warning")
            return
        request = self.state.current_request
        if request is None:
            self.notify("Every step is captured or skipped: open the summary (F6).")
            return
        self.action_show("capture")
        self._redraw(self.state.set_capture_phase("capturing", request))
        self.run_capture()

    @work(thread=True, group="capture", exit_on_error=False)
    def run_capture(self) -> None:
        """One capture (blocks on the device); the controller's notifications tell the UI."""
        outcome, error = None, ""
        try:
            outcome = self.controller.capture()
        except ControllerBusyError:
            error = "a capture is already in progress"
        except FpstationError as exc:
            error = str(exc)
        except Exception as exc:   # the capture thread must report, never die silently
            log.exception("capture")
            error = _failure(exc, "the capture was not acknowledged, try again")
        self.call_from_thread(self._capture_ended, outcome, error)
        if outcome is not None and outcome.acknowledged and self.config.preview != "none" \
                and outcome.request.modality == CaptureModality.SCAN_3D and outcome.captures:
            self._draw_scan(outcome)

    def _draw_scan(self, outcome) -> None:
        from station.tui.widgets.preview import scan_depth_preview
        folder = self.controller.session_folder
        if folder is None:
            return
        try:
            array = scan_depth_preview((folder / outcome.captures[0].path).read_bytes())
        except (OSError, FpstationError) as exc:
            log.warning("scan preview: %s", exc)
            return
        self.call_from_thread(self._scan_drawn, outcome.request.key, array)

    def _scan_drawn(self, key, array) -> None:
        self._redraw(self.state.set_preview(key, array))

    def _capture_ended(self, outcome, error: str) -> None:
        if error:
            request = self.state.capture.request
            self._redraw(self.state.set_capture_phase("failed", request, error))
            self._problem("The capture did not happen", error)
        elif outcome is not None and outcome.acknowledged:
            self._replay_next()   # the capture has returned: the controller is free again

    def action_retake(self) -> None:
        if not self._session_ready():
            return
        if self._guarded(lambda: self.controller.retake()):
            self.action_capture()

    def action_skip_step(self) -> None:
        self._ask_skip(lambda pos, step: f"{finger_label(pos)} {step}", "skip")

    def action_skip_finger(self) -> None:
        self._ask_skip(lambda pos, _step: f"every remaining step of {finger_label(pos)}",
                       "skip_finger")

    def _ask_skip(self, what, method: str) -> None:
        """Ask for the reason of a skip (what: the cursor's position and step -> the text), then
        call the controller's ``method`` with it."""
        if not self._session_ready():
            return
        if self.state.capture_busy:
            self.notify("A capture is in progress: press Escape first.", severity="warning")
            return
        cursor = self.state.protocol.cursor if self.state.protocol is not None else None
        if cursor is None:
            self.notify("Every step is captured or skipped.")
            return
        self.push_screen(SkipModal(what(cursor.position, cursor.step)),
                         lambda reason: reason and self._guarded(
                             lambda: getattr(self.controller, method)(reason)))

    def action_back(self) -> None:
        if self._session_ready():
            self._guarded(lambda: self.controller.back())

    def action_forward(self) -> None:
        if self._session_ready():
            self._guarded(lambda: self.controller.forward())

    def action_cancel_capture(self) -> None:
        if self.controller is not None and self.state.capture_busy:
            self.controller.cancel()
            self.notify("Cancelling the capture…")

    # -- replay mode ------------------------------------------------------------------------

    def _start_replay(self) -> None:
        plan = self.config.replay
        self.controller.operator = self.config.operator or "replay"
        try:
            self.controller.start_session(plan.subject, plan.fingers, session_id=plan.session_id)
        except FpstationError as exc:
            self._problem("The replay cannot start", str(exc))
            return
        self.action_show("capture")
        self._replay_next()

    def _replay_next(self) -> None:
        """After each acknowledged capture or skip: the recorded operator's next action."""
        if self.config.replay is not None and self.controller is not None:
            self.post_message(ReplayStep())

    def on_replay_step(self, _message: ReplayStep) -> None:
        """Go where the recorded operator went, then capture or skip as they did; at the end
        the session is finished and the summary shown."""
        from station.headless import GoTo, Skip
        if self._station_closed or self.controller is None:
            return
        operator = self.config.replay.operator
        for _ in range(100):                      # a few go-tos at most before an action
            action = operator.next_action(self.controller.snapshot())
            if isinstance(action, GoTo):
                if not self._guarded(lambda: self.controller.go_to(action.position,
                                                                   action.step)):
                    return
                continue
            if isinstance(action, Skip):
                self._guarded(lambda: self.controller.skip(action.reason))
            elif action is None:
                self._finish(force=True)
                self.notify("Replay finished: every recorded step was captured again.")
                self.action_show("summary")
            else:
                self.action_capture()
            return


def _failure(exc: BaseException, advice: str) -> str:
    """An unexpected exception and what to do, as one sentence: the error modal shows only a
    message's first sentence, so the exception's text is cut to its own first one (else the
    advice after it would never be shown)."""
    text = " ".join(str(exc).split()).partition(". ")[0].rstrip(".")
    return f"{type(exc).__name__}{': ' + text if text else ''}; {advice}"


def make_app(config: TuiConfig) -> StationApp:
    """The station app for ``config`` (the booth, the tests and the snapshots build it here)."""
    return StationApp(config)
