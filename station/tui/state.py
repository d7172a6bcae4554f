"""What the station's screens show, kept in one place on the UI's thread: the device list, the
session and protocol, the capture in progress, the processing queue (no Textual here).

The app folds each controller notification and pipeline event into :class:`StationState` with
:meth:`StationState.apply` (on the UI's thread only); screens read it and render, they own none
of it. Every view is a small frozen dataclass, so a screen can compare what it drew last.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

from core.capture import CaptureModality, utc_now
from core.finger import FingerPosition
from station import capture as notes
from station.pipeline import FingerState, StageEvent, StageState
from station.protocol import CaptureRequest, ProtocolSnapshot, StepKey

__all__ = ["CaptureView", "DeviceEventView", "DeviceView", "SessionView", "StationState",
           "finger_label", "PARTS"]

#: The parts of the state a change can touch (screens redraw only what changed).
PARTS = ("devices", "session", "protocol", "capture", "processing", "phone", "results",
         "export")

FINAL_STATES = StageState.FINAL

#: Roles whose busy/ready flapping (short polling waits) is not shown.
QUIET_BUSY = frozenset({"trigger", "phone"})

#: How many device events and upload rejections the state keeps.
HISTORY = 50


def finger_label(position: int) -> str:
    """``"02 right index"``: the ISO position and its name."""
    return f"{int(position):02d} {FingerPosition(int(position)).label}"


@dataclass(frozen=True)
class DeviceView:
    """One configured device as the screens list it."""

    role: str
    url: str
    state: str
    identity: str = ""
    attempts: int = 0
    problem: str = ""


@dataclass(frozen=True)
class DeviceEventView:
    """A device lost or restored (``at`` is the station clock's ``HH:MM:SS``)."""

    at: str
    role: str
    event: str
    state: str
    reason: str


@dataclass(frozen=True)
class SessionView:
    folder: Path
    session_id: str
    subject: str
    resumed: bool
    finished: bool = False


@dataclass(frozen=True)
class CaptureView:
    """The capture screen's subject: the last capture request and how it went.

    ``phase``: ``idle`` (nothing asked yet), ``capturing`` (the device was asked; transfer in
    progress), ``waiting`` (a device went away; reconnecting), ``acknowledged`` (recorded:
    ``quality`` and ``preview`` set), ``retry`` (the device asked to try again), ``failed``
    (timeout, lost, error), ``cancelled``.
    """

    phase: str = "idle"
    request: CaptureRequest | None = None
    message: str = ""
    quality: Any = None
    preview: Any = None
    capture_ids: tuple[str, ...] = ()

    @property
    def busy(self) -> bool:
        return self.phase in ("capturing", "waiting")


@dataclass(frozen=True)
class RejectionView:
    status: int
    reason: str
    message: str


class StationState:
    """Everything the screens show. Mutated only on the UI's thread, by :meth:`apply` and the
    few setters below, each returning the parts it changed."""

    def __init__(self, clock: Callable[[], datetime] | None = None):
        self.clock = clock or utc_now
        self.devices: dict[str, DeviceView] = {}
        self.device_events: deque[DeviceEventView] = deque(maxlen=HISTORY)
        self.devices_opening = True
        self.session: SessionView | None = None
        self.protocol: ProtocolSnapshot | None = None
        self.capture = CaptureView()
        #: Quality report of each step's capture in use, as acknowledged in this run.
        self.quality: dict[StepKey, Any] = {}
        self.previews: dict[StepKey, Any] = {}
        self.rejections: deque[RejectionView] = deque(maxlen=HISTORY)
        self.phone_url: str | None = None
        #: finger position -> its processing (the newest job of the finger in this session).
        self.processing: dict[int, FingerState] = {}
        self.jobs: dict[int, int] = {}
        #: finger position -> its results (``station.tui.report.FingerReport``), once read.
        self.reports: dict[int, Any] = {}
        self.export_text = ""
        self.database: str = ""

    # -- bookkeeping ------------------------------------------------------------------------

    @staticmethod
    def _touch(*parts: str) -> frozenset[str]:
        return frozenset(parts)

    def _now(self) -> str:
        return self.clock().strftime("%H:%M:%S")

    # -- setters the app calls --------------------------------------------------------------

    def set_devices(self, statuses: dict) -> frozenset[str]:
        """The controller's device list (``{role: DeviceStatus}``); nothing changes when it is
        the list shown already (the 2-s refresh mostly reads the same)."""
        devices = {role: _device_view(s) for role, s in statuses.items()}
        if devices == self.devices and not self.devices_opening:
            return frozenset()
        self.devices_opening = False
        self.devices = devices
        return self._touch("devices")

    def set_phone_url(self, url: str | None) -> frozenset[str]:
        if url == self.phone_url:
            return frozenset()
        self.phone_url = url
        return self._touch("phone")

    def set_processing(self, position: int, job_id: int, finger: FingerState) -> frozenset[str]:
        self.jobs[int(position)] = job_id
        self.processing[int(position)] = finger
        return self._touch("processing")

    def set_capture_phase(self, phase: str, request: CaptureRequest | None,
                          message: str = "") -> frozenset[str]:
        """The app asked for a capture (before the controller's first notification)."""
        self.capture = CaptureView(phase, request, message)
        return self._touch("capture")

    def set_preview(self, key: StepKey, array) -> frozenset[str]:
        """A preview drawn after the capture (a scan's top view)."""
        self.previews[key] = array
        req = self.capture.request
        if req is not None and req.key == key and self.capture.phase == "acknowledged":
            self.capture = replace(self.capture, preview=array)
        return self._touch("capture")

    def set_report(self, position: int, report) -> frozenset[str]:
        self.reports[int(position)] = report
        return self._touch("results")

    def set_export(self, text: str) -> frozenset[str]:
        self.export_text = text
        return self._touch("export")

    def set_database(self, url: str) -> frozenset[str]:
        self.database = url
        return self._touch("session")

    def _new_session(self, session: SessionView | None,
                     protocol: ProtocolSnapshot | None) -> frozenset[str]:
        """Show ``session`` (None: none open) and forget everything of the one before."""
        self.session, self.protocol = session, protocol
        self.capture = CaptureView()
        for part in (self.quality, self.previews, self.processing, self.jobs, self.reports):
            part.clear()
        self.export_text = ""
        return self._touch("session", "protocol", "capture", "processing", "results", "export")

    def close_session(self) -> frozenset[str]:
        self.rejections.clear()
        return self._new_session(None, None)

    # -- notifications ------------------------------------------------------------------------

    def apply(self, note: object) -> frozenset[str]:
        """Fold one controller notification or pipeline event in; returns the parts changed."""
        handler = _HANDLERS.get(type(note))
        if handler is None:
            return frozenset()
        return handler(self, note)

    def _device_changed(self, n: notes.DeviceChanged) -> frozenset[str]:
        old = self.devices.get(n.role)
        state = getattr(n.state, "value", str(n.state))
        if n.role in QUIET_BUSY and n.event == "state" and state in ("busy", "ready"):
            # the pedal and the phone are "busy" for each short wait of the station's polling
            # loop: shown as ready, and no redraw for each slice
            if old is not None and old.state == "ready":
                return frozenset()
            state = "ready"
        if old is not None:
            problem = n.reason if n.event == "lost" or state == "error" else \
                ("" if state in ("ready", "busy") else old.problem)
            self.devices[n.role] = replace(old, state=state, problem=problem)
        else:
            self.devices[n.role] = DeviceView(n.role, "", state, problem=n.reason)
        if n.event in ("lost", "restored"):
            self.device_events.appendleft(DeviceEventView(self._now(), n.role, n.event, state,
                                                          n.reason))
        return self._touch("devices")

    def _session_started(self, n: notes.SessionStarted) -> frozenset[str]:
        return self._new_session(
            SessionView(Path(n.folder), n.session_id, n.snapshot.subject, n.resumed), n.snapshot)

    def _capture_started(self, n: notes.CaptureStarted) -> frozenset[str]:
        self.capture = CaptureView("capturing", n.request)
        return self._touch("capture")

    def _capture_waiting(self, n: notes.CaptureWaiting) -> frozenset[str]:
        self.capture = CaptureView("waiting", n.request, n.message)
        return self._touch("capture")

    def _capture_retry(self, n: notes.CaptureRetry) -> frozenset[str]:
        self.capture = CaptureView("retry", n.request, n.message or n.reason)
        return self._touch("capture")

    def _upload_rejected(self, n: notes.UploadRejected) -> frozenset[str]:
        self.rejections.appendleft(RejectionView(n.status, n.reason, n.message))
        return self._touch("phone", "capture")

    def _acknowledged(self, n: notes.CaptureAcknowledged) -> frozenset[str]:
        self.capture = CaptureView("acknowledged", n.request, "", n.quality, n.preview,
                                   tuple(n.capture_ids))
        self.quality[n.request.key] = n.quality
        if n.preview is not None:
            self.previews[n.request.key] = n.preview
        self.protocol = n.snapshot
        return self._touch("capture", "protocol")

    def _failed(self, n: notes.CaptureFailed) -> frozenset[str]:
        phase = "cancelled" if n.kind == "cancelled" else "failed"
        self.capture = CaptureView(phase, n.request, n.message)
        return self._touch("capture")

    def _skipped(self, n: notes.StepSkipped) -> frozenset[str]:
        self.protocol = n.snapshot
        self.quality.pop(n.key, None)
        if self.capture.request is not None and self.capture.request.key == n.key:
            self.capture = CaptureView()
        return self._touch("protocol", "capture")

    def _moved(self, n: notes.ProtocolMoved) -> frozenset[str]:
        self.protocol = n.snapshot
        if not self.capture.busy:
            self.capture = replace(self.capture, phase="idle") if self.capture.phase in (
                "failed", "cancelled", "retry") else self.capture
        return self._touch("protocol", "capture")

    def _finished(self, n: notes.SessionFinished) -> frozenset[str]:
        if self.session is not None:
            self.session = replace(self.session, finished=True)
        self.protocol = n.snapshot
        return self._touch("session", "protocol")

    def _stage_event(self, e: StageEvent) -> frozenset[str]:
        # the app replaces the whole finger state from the runner (set_processing); an event of
        # a finger it does not know yet is ignored
        finger = self.processing.get(e.position)
        if finger is None:
            return frozenset()
        stages = tuple((k, e.state, e.progress, e.message) if k == e.stage else (k, s, p, m)
                       for k, s, p, m in finger.stages)
        self.processing[e.position] = replace(finger, stages=stages,
                                              session_id=e.session_id or finger.session_id)
        if e.state in FINAL_STATES:
            self.reports.pop(e.position, None)     # read again: a stage stored something
            return self._touch("processing", "results")
        return self._touch("processing")

    # -- queries the screens use --------------------------------------------------------------

    @property
    def current_request(self) -> CaptureRequest | None:
        return self.protocol.request if self.protocol is not None else None

    @property
    def capture_busy(self) -> bool:
        return self.capture.busy

    def processing_active(self) -> list[int]:
        """Fingers whose processing has not finished."""
        return [p for p, f in self.processing.items() if not f.finished]

    def wants_phone(self) -> bool:
        req = self.capture.request if self.capture.busy else self.current_request
        return req is not None and req.modality == CaptureModality.PHOTO


def _device_view(status) -> DeviceView:
    ident = status.identity
    identity = f"{ident.model} #{ident.serial}" if ident is not None else ""
    state = getattr(status.state, "value", str(status.state))
    if status.role in QUIET_BUSY and state == "busy":
        state = "ready"
    return DeviceView(status.role, status.url, state, identity, int(status.attempts or 0),
                      status.last_error or "")


_HANDLERS: dict[type, Callable[[StationState, Any], frozenset[str]]] = {
    notes.DeviceChanged: StationState._device_changed,
    notes.SessionStarted: StationState._session_started,
    notes.CaptureStarted: StationState._capture_started,
    notes.CaptureWaiting: StationState._capture_waiting,
    notes.CaptureRetry: StationState._capture_retry,
    notes.UploadRejected: StationState._upload_rejected,
    notes.CaptureAcknowledged: StationState._acknowledged,
    notes.CaptureFailed: StationState._failed,
    notes.StepSkipped: StationState._skipped,
    notes.ProtocolMoved: StationState._moved,
    notes.SessionFinished: StationState._finished,
    StageEvent: StationState._stage_event,
}

# FingerCaptured and PedalPressed are handled by the app (it submits the finger to the runner;
# it captures).
