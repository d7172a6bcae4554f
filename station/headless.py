"""Headless enrollment: the capture controller and the pipeline runner driven without a screen,
with a progress display on the terminal (``fpstation demo``, ``fpstation replay``).

A *driver* decides what the operator does at each step (the demo's scripted operator, or the
replay of what a recorded session's operator did); :func:`enroll` runs it, submits each
finished finger to the runner while the next one is captured, and waits for the processing.
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol as TypingProtocol

from core.session import read_session
from station.capture import (CaptureAcknowledged, CaptureController, CaptureFailed,
                             CaptureOutcome, CaptureRetry, CaptureWaiting, DeviceChanged,
                             FingerCaptured, Notification, UploadRejected)
from station.errors import StationError
from station.pipeline import PipelineRunner, StageEvent, StageState
from station.protocol import CaptureRequest, ProtocolSnapshot

__all__ = ["Capture", "Skip", "GoTo", "Driver", "ScriptedOperator", "TerminalProgress",
           "enroll", "process_session"]


@dataclass(frozen=True)
class Capture:
    """Capture the protocol's request (``retake`` first puts the cursor back on a step)."""


@dataclass(frozen=True)
class Skip:
    reason: str


@dataclass(frozen=True)
class GoTo:
    position: int
    step: str


class Driver(TypingProtocol):
    def next_action(self, snapshot: ProtocolSnapshot) -> Capture | Skip | GoTo | None: ...
    def before_capture(self, request: CaptureRequest, controller: CaptureController) -> None: ...
    def after_capture(self, outcome: CaptureOutcome, controller: CaptureController) -> None: ...


class ScriptedOperator:
    """The demo's operator: captures each step in order; retakes a capture whose quality
    verdict says so (at most ``max_retakes`` times per step); skips a step whose device gave
    nothing (after ``max_failures`` tries) with the reason; advances with the pedal."""

    def __init__(self, present: Callable[[CaptureRequest, CaptureController], None], *,
                 pedal: Callable[[], None] | None = None, max_retakes: int = 1,
                 max_failures: int = 3):
        self.present = present
        self.pedal = pedal
        self.max_retakes = max_retakes
        self.max_failures = max_failures
        self._retakes: dict = {}
        self._failures: dict = {}
        self._pending_skip: Skip | None = None
        self._retake_next: tuple | None = None

    def next_action(self, snapshot: ProtocolSnapshot):
        if self._pending_skip is not None:
            action, self._pending_skip = self._pending_skip, None
            return action
        if self._retake_next is not None:
            key, self._retake_next = self._retake_next, None
            return GoTo(*key)
        return Capture() if snapshot.request is not None else None

    def before_capture(self, request: CaptureRequest, controller: CaptureController) -> None:
        self.present(request, controller)
        if self.pedal is not None:
            self.pedal()
            controller.wait_pedal(5.0)

    def after_capture(self, outcome: CaptureOutcome, controller: CaptureController) -> None:
        key = (outcome.request.position, outcome.request.step)
        if outcome.needs_retake and self._retakes.get(key, 0) < self.max_retakes:
            self._retakes[key] = self._retakes.get(key, 0) + 1
            self._retake_next = key
        elif not outcome.acknowledged and outcome.kind != "retry":
            self._failures[key] = self._failures.get(key, 0) + 1
            if self._failures[key] >= self.max_failures:
                self._pending_skip = Skip(f"device gave nothing: {outcome.message}")


class TerminalProgress:
    """Progress of capture and processing on a terminal (rich), or plain lines elsewhere.

    Subscribed to the controller and the runner; their callbacks come from other threads, so
    everything here takes a lock and only prints or updates rich's thread-safe progress.
    """

    def __init__(self, total_steps: int, fingers: int, stages: int, *, stream=None,
                 quiet: bool = False):
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self._lock = threading.Lock()
        self._progress = None
        self._tasks: dict = {}
        self.events: list[str] = []
        if not quiet and getattr(self.stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, \
                TimeElapsedColumn
            self._progress = Progress(TextColumn("{task.description:<28}"), BarColumn(),
                                      MofNCompleteColumn(), TimeElapsedColumn(),
                                      console=Console(file=self.stream), transient=False)
            self._tasks["capture"] = self._progress.add_task("capture", total=total_steps)
            self._tasks["process"] = self._progress.add_task("processing",
                                                             total=fingers * stages)
            self._progress.start()
        self._steps_done = 0
        self._stages_done = 0
        self._total_steps = total_steps
        self._total_stages = fingers * stages

    def say(self, text: str) -> None:
        with self._lock:
            self.events.append(text)
            if self.quiet:
                return
            if self._progress is not None:
                self._progress.console.print(text)
            else:
                print(text, file=self.stream, flush=True)

    def steps(self, done: int) -> None:
        with self._lock:
            self._steps_done = done
            if self._progress is not None:
                self._progress.update(self._tasks["capture"], completed=done)

    def on_note(self, note: Notification) -> None:
        if isinstance(note, CaptureAcknowledged):
            snap = note.snapshot
            self.steps(snap.done + snap.skipped)
            verdict = getattr(note.quality, "verdict", "?")
            req = note.request
            line = (f"captured  {req.position:02d} {req.step:<13} {verdict}"
                    + (" (retake)" if req.is_retake else ""))
            if verdict != "pass":
                line += ": " + "; ".join(getattr(note.quality, "reasons", ()))[:160]
            if self._progress is None:
                line = f"[{snap.done + snap.skipped}/{snap.total}] " + line
            self.say(line)
        elif isinstance(note, CaptureRetry):
            self.say(f"try again {note.request.position:02d} {note.request.step}: {note.message}")
        elif isinstance(note, CaptureWaiting):
            self.say(f"waiting   {note.message}")
        elif isinstance(note, CaptureFailed):
            self.say(f"failed    {note.request.position:02d} {note.request.step}: {note.kind}: "
                     f"{note.message}")
        elif isinstance(note, UploadRejected):
            self.say(f"upload refused ({note.status} {note.reason}): {note.message}")
        elif isinstance(note, DeviceChanged) and note.event in ("lost", "restored"):
            self.say(f"device    {note.role} {note.event} ({note.reason})")

    def on_stage(self, event: StageEvent) -> None:
        if event.state in StageState.FINAL:
            with self._lock:
                self._stages_done += 1
                done = self._stages_done
                if self._progress is not None:
                    self._progress.update(self._tasks["process"], completed=done)
            if event.state not in (StageState.UNAVAILABLE,):
                extra = f": {event.message}" if event.message else ""
                timing = f" in {event.seconds:.1f} s" if event.seconds else ""
                prefix = "" if self._progress is not None else \
                    f"[{done}/{self._total_stages}] "
                self.say(f"{prefix}processed {event.position:02d} {event.stage:<24} "
                         f"{event.state}{timing}{extra[:160]}")

    def close(self) -> None:
        with self._lock:
            if self._progress is not None:
                self._progress.stop()
                self._progress = None


def enroll(controller: CaptureController, runner: PipelineRunner | None, driver,
           progress: TerminalProgress | None = None, *, max_actions: int = 10000) -> None:
    """Run the protocol to its end with ``driver`` deciding each action; each finger whose
    steps are all done or skipped goes to ``runner`` at once (processing overlaps capture)."""
    folder = controller.session_folder

    def on_note(note: Notification) -> None:
        if isinstance(note, FingerCaptured) and runner is not None:
            runner.submit(note.folder, note.position)
        if progress is not None:
            progress.on_note(note)

    unsubscribe = controller.subscribe(on_note)
    try:
        if progress is not None:
            snap = controller.snapshot()
            progress.steps(snap.done + snap.skipped)
        for _ in range(max_actions):
            snap = controller.snapshot()
            action = driver.next_action(snap)
            if action is None:
                break
            if isinstance(action, Skip):
                controller.skip(action.reason)
            elif isinstance(action, GoTo):
                controller.go_to(action.position, action.step)
            else:
                request = controller.protocol.request()
                if request is None:
                    break
                driver.before_capture(request, controller)
                outcome = controller.capture()
                driver.after_capture(outcome, controller)
        else:
            raise StationError(f"the session in {folder} did not finish within "
                               f"{max_actions} operator actions")
    finally:
        unsubscribe()


def process_session(runner: PipelineRunner, folder: str | Path, *, positions=None,
                    every_finger: bool = False) -> list[int]:
    """Submit every finger of a recorded session (or ``positions``) whose steps are finished
    (``every_finger``: whatever their state, for imported sessions); stages already stored
    are not run again. Returns the job ids. (The TUI calls this on resume, too.)"""
    session = read_session(folder, verify=False)
    jobs = []
    for finger in session.fingers:
        if positions is not None and int(finger.position) not in positions:
            continue
        if every_finger or all(s.status.value != "pending" for s in finger.steps):
            jobs.append(runner.submit(folder, int(finger.position)))
    return jobs


def wait_all(runner: PipelineRunner, jobs, timeout: float | None = None) -> bool:
    end = None if timeout is None else time.monotonic() + timeout
    for j in jobs:
        if not runner.wait(j, None if end is None else max(0.0, end - time.monotonic())):
            return False
    return True


class ReplayOperator:
    """What the operator of a recorded session did, in recorded time order: each capture
    (retakes included: the replay devices hand them out in that order), going back where the
    operator went back, and each skip with its recorded reason."""

    def __init__(self, session):
        from core.capture import CaptureModality
        self.skips = {(int(f.position), s.name): s.reason or "skipped"
                      for f in session.fingers for s in f.steps if s.status.value == "skipped"}
        events = []
        for cap in session.captures(include_retaken=True):
            if cap.modality != CaptureModality.CONTACT_FRAME:
                events.append((cap.timestamp, int(cap.position), cap.step))
        for finger in session.fingers:   # one replayed roll per step (its frames in use)
            frames = session.captures(finger.position, "contact-roll")
            if frames:
                events.append((min(c.timestamp for c in frames), int(finger.position),
                               "contact-roll"))
        events.sort(key=lambda e: e[0])
        self.events = [(p, s) for _t, p, s in events]
        self.roll_frames = max([len(session.captures(f.position, "contact-roll"))
                                for f in session.fingers] + [8])

    def next_action(self, snapshot: ProtocolSnapshot):
        cursor = snapshot.cursor
        here = (cursor.position, cursor.step) if cursor is not None else None
        pending_events = set(self.events)
        if here is not None and here in self.skips and here not in pending_events:
            return Skip(self.skips.pop(here))
        if not self.events:
            return None
        if here != self.events[0]:
            return GoTo(*self.events[0])
        self.events.pop(0)
        return Capture()

    def before_capture(self, request: CaptureRequest, controller: CaptureController) -> None:
        pass

    def after_capture(self, outcome: CaptureOutcome, controller: CaptureController) -> None:
        if not outcome.acknowledged:
            raise StationError(f"replay: {outcome.request.position:02d} {outcome.request.step}: "
                               f"the replayed device gave no capture ({outcome.kind}: "
                               f"{outcome.message})")
