"""The capture controller: one protocol step at a time on the real device adapters, through the
recording tap, with supervision, reconnection, retries and the capture's quality verdict.

No UI here. Screens (and the headless commands) call it and subscribe to its notifications:
small frozen dataclasses, delivered on the thread that caused them (docs/station.md).
"""
from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping, Sequence

from core.capture import CaptureModality, DeviceIdentity, utc_now
from core.errors import FpstationError
from core.finger import FingerPosition
from core.session import MANIFEST_NAME, SessionCapture, SessionWriter, read_session
from core.version import __version__
from drivers.base import (ContactSensor, Device, DeviceEvent, DeviceState, PhoneCamera,
                          RetryResult, Scanner3D, TriggerEvent)
from drivers.config import ROLES, StationConfig
from drivers.errors import (DeviceDisconnectedError, DeviceStateError, DeviceTimeoutError,
                            DeviceUnavailableError, DriverError)
from drivers.record import Recorder, RecordingError
from drivers.supervise import Backoff, Supervisor
from station.errors import StationError
from station.protocol import CaptureRequest, Protocol, ProtocolSnapshot, StepKey

log = logging.getLogger(__name__)

__all__ = ["CaptureController", "CaptureOutcome", "CaptureTimeouts", "ControllerBusyError",
           "DeviceStatus", "ResumableSession", "unfinished_sessions",
           "DeviceChanged", "CaptureStarted", "CaptureWaiting", "CaptureRetry", "UploadRejected",
           "CaptureAcknowledged", "CaptureFailed", "StepSkipped", "ProtocolMoved",
           "FingerCaptured", "PedalPressed", "SessionStarted", "SessionFinished", "Notification"]

#: The device role of each capture modality (roles as in the station configuration).
ROLE_OF: dict[CaptureModality, str] = {CaptureModality.SCAN_3D: "scanner",
                                       CaptureModality.PHOTO: "phone",
                                       CaptureModality.CONTACT_FRAME: "contact"}


#: Device states in which a failed call means the device is gone (reconnect and try again).
_GONE = (DeviceState.LOST, DeviceState.ERROR, DeviceState.OPENING, DeviceState.CLOSED)


class ControllerBusyError(StationError):
    """Another capture is in progress (one capture at a time; wait for it or cancel it)."""


# --------------------------------------------------------------------------------------------
# Notifications (frozen; delivered to subscribers on the thread that caused them)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Notification:
    """Base of every notification; ``at`` is when it happened (aware UTC)."""

    at: datetime = field(default_factory=utc_now, kw_only=True)


@dataclass(frozen=True)
class DeviceChanged(Notification):
    """A device changed state; ``event`` is ``lost``, ``restored`` or ``state``."""

    role: str
    state: DeviceState
    event: str
    reason: str


@dataclass(frozen=True)
class SessionStarted(Notification):
    folder: Path
    session_id: str
    resumed: bool
    snapshot: ProtocolSnapshot


@dataclass(frozen=True)
class CaptureStarted(Notification):
    """The device was asked for the request's capture (the operator/subject acts now)."""

    request: CaptureRequest


@dataclass(frozen=True)
class CaptureWaiting(Notification):
    """The capture waits for a device to come back ("scanner disconnected, reconnecting")."""

    request: CaptureRequest
    role: str
    message: str


@dataclass(frozen=True)
class CaptureRetry(Notification):
    """The device asked the operator to try again (nothing was recorded)."""

    request: CaptureRequest
    reason: str
    message: str


@dataclass(frozen=True)
class UploadRejected(Notification):
    """The phone endpoint refused an upload (status code, reason code, what to do)."""

    status: int
    reason: str
    message: str


@dataclass(frozen=True)
class CaptureAcknowledged(Notification):
    """The capture is recorded (written atomically and hashed) and the protocol moved on.

    ``quality`` is the verdict on what was recorded (``core.quality.QualityReport``);
    ``preview`` a small grey (H, W) uint8 image of the capture for the screen, or None.
    """

    request: CaptureRequest
    capture_ids: tuple[str, ...]
    quality: object
    snapshot: ProtocolSnapshot
    preview: object = None


@dataclass(frozen=True)
class CaptureFailed(Notification):
    """The capture did not happen (timeout, device gone, bad data); ``kind`` as in the outcome."""

    request: CaptureRequest
    kind: str
    message: str


@dataclass(frozen=True)
class StepSkipped(Notification):
    key: StepKey
    reason: str
    snapshot: ProtocolSnapshot


@dataclass(frozen=True)
class ProtocolMoved(Notification):
    """The cursor moved (back, forward, go to, retake) without anything being recorded."""

    snapshot: ProtocolSnapshot


@dataclass(frozen=True)
class FingerCaptured(Notification):
    """Every step of a finger is done or skipped: it can be processed (sent again when a later
    retake changes the finger: process it again)."""

    position: int
    folder: Path
    session_id: str


@dataclass(frozen=True)
class PedalPressed(Notification):
    button: str


@dataclass(frozen=True)
class SessionFinished(Notification):
    folder: Path
    session_id: str
    snapshot: ProtocolSnapshot


# --------------------------------------------------------------------------------------------
# Values returned to callers
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CaptureTimeouts:
    """Seconds each kind of capture may take (the phone waits for the subject to upload)."""

    scan_s: float = 30.0
    photo_s: float = 180.0
    roll_s: float = 90.0
    reconnect_s: float = 30.0


@dataclass(frozen=True)
class CaptureOutcome:
    """What one :meth:`CaptureController.capture` call did.

    ``kind``: ``acknowledged`` (recorded; ``captures`` and ``quality`` set), ``retry`` (the
    device asked to try again), ``timeout``, ``lost`` (the device did not come back within
    ``reconnect_s``), ``cancelled``, ``error`` (bad data or a refused recording; ``message``).
    """

    kind: str
    request: CaptureRequest
    captures: tuple[SessionCapture, ...] = ()
    quality: object = None
    message: str = ""
    snapshot: ProtocolSnapshot | None = None

    @property
    def acknowledged(self) -> bool:
        return self.kind == "acknowledged"

    @property
    def needs_retake(self) -> bool:
        """Recorded, but the quality verdict asks for a retake."""
        return self.acknowledged and not getattr(self.quality, "passed", True)


@dataclass(frozen=True)
class DeviceStatus:
    """One configured device as the start screen lists it."""

    role: str
    url: str
    state: DeviceState
    identity: DeviceIdentity | None
    attempts: int
    last_error: str | None


@dataclass(frozen=True)
class ResumableSession:
    """An unfinished recorded session the station can resume."""

    folder: Path
    session_id: str
    subject: str
    operator: str
    started: datetime
    captures: int
    next_step: StepKey | None
    #: the capture is finished; only processing is left (offered with a database only)
    captured: bool = False
    #: complete fingers whose processing has not ended (known with a database only)
    unprocessed: tuple[int, ...] = ()


def unfinished_sessions(root: str | Path, database=None) -> list[ResumableSession]:
    """Sessions under ``root`` (one folder each) whose manifest says ``finished: null``,
    newest first; each is verified (a damaged one is left out and logged).

    With ``database``, also the finished sessions with fingers whose processing has not ended
    (the station was stopped while processing: ``captured`` is True; resume them with
    :func:`station.headless.process_session`), and ``unprocessed`` lists those fingers
    (:func:`station.pipeline.unprocessed_fingers`).
    """
    out = []
    root = Path(root)
    if not root.is_dir():
        return out
    for folder in sorted(p for p in root.iterdir() if (p / MANIFEST_NAME).is_file()):
        # sizes only first: most sessions are finished and not offered, so only the offered
        # ones are hashed (below), not every session ever recorded at each start-up
        session = _readable(folder, verify=False)
        if session is None:
            continue
        m = session.manifest
        unprocessed: tuple[int, ...] = ()
        if database is not None:
            from station.pipeline import unprocessed_fingers
            try:
                unprocessed = unprocessed_fingers(database, folder, session=session)
            except FpstationError as exc:
                log.warning("%s: processing state unknown: %s", folder, exc)
        if m.finished is not None and not unprocessed or _readable(folder, verify=True) is None:
            continue
        protocol = Protocol.from_manifest(m)
        out.append(ResumableSession(folder, m.session_id, m.subject_pseudonym, m.operator,
                                    m.started, len(m.all_captures()), protocol.cursor,
                                    captured=m.finished is not None, unprocessed=unprocessed))
    return sorted(out, key=lambda r: r.started, reverse=True)


def _readable(folder: Path, *, verify: bool):
    """``read_session(folder)``, or None (logged) when the session is damaged."""
    try:
        return read_session(folder, verify=verify)
    except FpstationError as exc:
        log.warning("%s: not offered for resume: %s", folder, exc)
        return None


def new_session_id(station_id: str, now: datetime | None = None) -> str:
    now = now or utc_now()
    return f"{now:%Y%m%d-%H%M%S}-{station_id}-{secrets.token_hex(2)}"


# --------------------------------------------------------------------------------------------
# The controller
# --------------------------------------------------------------------------------------------

class CaptureController:
    """Runs the capture protocol on the station's devices and records every capture.

    Threading: :meth:`capture` and :meth:`wait_pedal` block (run them on a worker thread, never
    on the UI's thread); one capture at a time (:class:`ControllerBusyError` otherwise). The
    navigation and skip methods return at once and refuse while a capture runs. Notifications
    go to every :meth:`subscribe` callback on the thread that caused them (the capture thread,
    a supervisor's thread for device changes, the caller's thread for navigation); a callback
    must only hand the notification over (``App.call_from_thread``, ``post_message``), and one
    that raises is logged and ignored.

    Parameters
    ----------
    devices : StationConfig or mapping of role -> URL or Device
        ``scanner``, ``contact``, ``phone``, ``trigger`` (each optional). URLs are built with
        ``drivers.registry.make_device``; a Device instance is used as given (not yet open).
    station_id, operator : str
        Recorded in each session's manifest.
    sessions_root : path, optional
        Folder holding one folder per session (default: the per-user data folder's
        ``sessions``).
    roll_frames : int
        Frames requested for a rolling sequence (eight of them are sampled).
    timeouts : CaptureTimeouts
    assess : callable, optional
        ``assess(target, result)`` -> quality figures, run before each capture is written (see
        ``drivers.record.Recorder``); default :func:`station.assess.assess_result`.
    judge : callable, optional
        ``judge(modality, figures_list, kind=finger kind)`` -> QualityReport; default
        ``core.quality.judge``.
    backoff, check_interval_s : supervision settings (from the configuration by default).
    clock : callable, optional
        Timestamps for the session header (captures keep the device's timestamps).
    """

    def __init__(self, devices: StationConfig | Mapping[str, str | Device], *,
                 station_id: str | None = None, operator: str = "operator",
                 sessions_root: str | Path | None = None, roll_frames: int = 80,
                 timeouts: CaptureTimeouts = CaptureTimeouts(),
                 assess: Callable | None = None, judge: Callable | None = None,
                 backoff: Backoff | None = None, check_interval_s: float | None = None,
                 clock: Callable[[], datetime] | None = None):
        if isinstance(devices, StationConfig):
            station_id = station_id or devices.station_id
            backoff = backoff or devices.backoff
            check_interval_s = check_interval_s if check_interval_s is not None \
                else devices.check_interval_s
            devices = devices.devices
        unknown = sorted(set(devices) - set(ROLES))
        if unknown:
            raise StationError(f"unknown device role(s) {', '.join(unknown)}; the roles are "
                               f"{', '.join(ROLES)}")
        if roll_frames < 8:
            raise StationError(f"a rolling sequence needs at least 8 frames, not {roll_frames}")
        self.station_id = station_id or "station"
        self.operator = operator
        if sessions_root is None:
            from core.paths import user_folder
            sessions_root = user_folder("data") / "sessions"
        self.sessions_root = Path(sessions_root)
        self.roll_frames = int(roll_frames)
        self.timeouts = timeouts
        self._clock = clock or utc_now
        if assess is None:
            from station.assess import assess_result
            assess = assess_result
        if judge is None:
            from core.quality import judge
        self._assess = assess
        self._judge = judge
        self._backoff = backoff or Backoff()
        self._check_interval_s = check_interval_s
        self._specs = dict(devices)
        self._devices: dict[str, Device] = {}
        self._supervisors: dict[str, Supervisor] = {}
        self._unsubscribe: list[Callable[[], None]] = []
        self._subscribers: list[Callable[[Notification], None]] = []
        self._sub_lock = threading.Lock()
        self._busy = threading.Lock()
        self._cancel = threading.Event()
        self._writer: SessionWriter | None = None
        self._recorder: Recorder | None = None
        self._tapped: dict[str, Device] = {}
        self._protocol: Protocol | None = None
        self._rejections_seen = 0
        self._finished_fingers: set[int] = set()

    # -- subscribers --------------------------------------------------------------------

    def subscribe(self, callback: Callable[[Notification], None]) -> Callable[[], None]:
        """Call ``callback(notification)`` for every notification; returns the unsubscriber."""
        with self._sub_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._sub_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _emit(self, note: Notification) -> None:
        with self._sub_lock:
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(note)
            except Exception:
                log.exception("notification subscriber %r failed on %s", callback,
                              type(note).__name__)

    # -- devices ------------------------------------------------------------------------

    def open_devices(self) -> dict[str, DeviceStatus]:
        """Build, open and supervise every configured device (an absent one is retried in the
        background; its state says so). Returns the device list. Call once."""
        from drivers.registry import make_device
        if self._devices:
            return self.device_states()
        for role, spec in self._specs.items():
            device = make_device(spec) if isinstance(spec, str) else spec
            if device.kind != ROLES[role]:
                raise StationError(f"the {role} is configured as {getattr(device, 'url', spec)!r}, "
                                   f"a {device.kind}, but the role needs a {ROLES[role]}")
            self._devices[role] = device
            self._unsubscribe.append(device.subscribe(
                lambda event, role=role: self._on_device_event(role, event)))
            self._supervisors[role] = Supervisor(device, backoff=self._backoff,
                                                 check_interval_s=self._check_interval_s).start()
        return self.device_states()

    def _on_device_event(self, role: str, event: DeviceEvent) -> None:
        self._emit(DeviceChanged(role, event.new, event.name, event.reason))

    def device_states(self) -> dict[str, DeviceStatus]:
        out = {}
        for role in ROLES:
            device = self._devices.get(role)
            if device is None:
                continue
            sup = self._supervisors[role]
            identity = None
            if device.state in (DeviceState.READY, DeviceState.BUSY):
                try:
                    identity = device.describe()
                except DriverError:
                    pass
            out[role] = DeviceStatus(role, device.url, device.state, identity, sup.attempts,
                                     str(sup.last_error) if sup.last_error else None)
        return out

    def device(self, role: str) -> Device:
        """The (supervised, not recording) device of a role; raises if not configured."""
        try:
            return self._devices[role]
        except KeyError:
            raise StationError(f"no {role} is configured; add it to [devices] in the station "
                               "configuration") from None

    def supervisor(self, role: str) -> Supervisor:
        self.device(role)
        return self._supervisors[role]

    @property
    def phone_url(self) -> str | None:
        """The phone upload URL (with its token) to show as text and QR code, when open."""
        phone = self._devices.get("phone")
        try:
            return getattr(phone, "phone_url", None) if phone is not None else None
        except DriverError:
            return None

    # -- sessions -----------------------------------------------------------------------

    @property
    def protocol(self) -> Protocol:
        if self._protocol is None:
            raise StationError("no session is open; start or resume one first")
        return self._protocol

    @property
    def session_folder(self) -> Path | None:
        return self._writer.folder if self._writer is not None else None

    @property
    def session_id(self) -> str | None:
        return self._writer.manifest.session_id if self._writer is not None else None

    def snapshot(self) -> ProtocolSnapshot:
        return self.protocol.snapshot()

    def start_session(self, subject: str, fingers: Iterable[int] | None = None, *,
                      folder: str | Path | None = None,
                      session_id: str | None = None) -> ProtocolSnapshot:
        """Start a new session for ``subject`` (a pseudonym) over the chosen fingers."""
        self._need_no_session()
        protocol = Protocol(subject, fingers)
        session_id = session_id or new_session_id(self.station_id, self._clock())
        folder = Path(folder) if folder is not None else self.sessions_root / session_id
        writer = SessionWriter(folder, session_id=session_id, station_id=self.station_id,
                               software_version=__version__, operator=self.operator,
                               subject_pseudonym=subject, started=self._clock(),
                               clock=self._clock, fingers=protocol.fingers)
        self._bind(writer, protocol)
        snap = protocol.snapshot()
        self._emit(SessionStarted(writer.folder, session_id, False, snap))
        return snap

    def resume_session(self, folder: str | Path,
                       fingers: Iterable[int] | None = None) -> ProtocolSnapshot:
        """Resume an unfinished session (verified first): the protocol restarts at the first
        step not done or skipped; every acknowledged capture is kept."""
        self._need_no_session()
        writer = SessionWriter(folder, resume=True, clock=self._clock)
        protocol = Protocol.from_manifest(writer.manifest, fingers)
        self._bind(writer, protocol)
        self._finished_fingers = {p for p in protocol.fingers if protocol.finger_complete(p)}
        snap = protocol.snapshot()
        self._emit(SessionStarted(writer.folder, writer.manifest.session_id, True, snap))
        return snap

    def _need_no_session(self) -> None:
        if self._writer is not None:
            raise StationError(f"session {self.session_id} is open; finish or close it first")

    def _bind(self, writer: SessionWriter, protocol: Protocol) -> None:
        self._writer, self._protocol = writer, protocol
        self._recorder = Recorder(writer, assess=self._assess)
        self._tapped = {role: self._recorder.wrap(dev) for role, dev in self._devices.items()
                        if role != "trigger"}
        self._finished_fingers = set()

    def finish_session(self, *, force: bool = False) -> Path:
        """Finish the session (``finished`` is set; it can no longer be resumed).

        Refuses while steps are pending unless ``force`` (they stay pending in the record).
        """
        with self._guard():
            protocol = self.protocol
            if not protocol.complete and not force:
                snap = protocol.snapshot()
                pending = snap.total - snap.done - snap.skipped
                raise StationError(f"{pending} steps are still pending; capture or skip them, "
                                   "or finish with force")
            folder, sid = self._writer.folder, self.session_id
            self._writer.finish()
            snap = protocol.snapshot()
            self._writer = self._recorder = self._protocol = None
            self._tapped = {}
        self._emit(SessionFinished(folder, sid, snap))
        return folder

    def close_session(self) -> None:
        """Stop recording without finishing (the session stays resumable)."""
        with self._guard():
            if self._writer is not None:
                self._writer.close()
            self._writer = self._recorder = self._protocol = None
            self._tapped = {}

    def close(self) -> None:
        """Close the session (resumable) and every device; joins every supervisor thread."""
        self.cancel()
        if self._busy.acquire(timeout=max(self.timeouts.roll_s, self.timeouts.scan_s) + 5):
            self._busy.release()
        if self._writer is not None:
            self._writer.close()
            self._writer = self._recorder = self._protocol = None
        for unsub in self._unsubscribe:
            unsub()
        self._unsubscribe.clear()
        for sup in self._supervisors.values():
            sup.close()
        self._supervisors.clear()
        self._devices.clear()

    def __enter__(self) -> "CaptureController":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- navigation and skips (quick; refused during a capture) ------------------------------

    @contextlib.contextmanager
    def _guard(self) -> Iterator[None]:
        if not self._busy.acquire(blocking=False):
            raise ControllerBusyError("a capture is in progress; wait for it or cancel it")
        try:
            yield
        finally:
            self._busy.release()

    def skip(self, reason: str) -> ProtocolSnapshot:
        """Skip the current step with a reason (recorded in the session before the protocol
        moves on)."""
        with self._guard():
            protocol = self.protocol
            key = protocol.cursor
            if key is None:
                raise StationError("the protocol is complete; nothing to skip")
            if protocol.status(key.position, key.step).value == "done":
                raise StationError(f"{key} is done; retake it instead of skipping it")
            if not isinstance(reason, str) or not reason.strip():
                raise StationError(f"{key}: say why the step is skipped")
            self._writer.mark_step(key.position, key.step, "skipped", reason=reason)
            protocol.skip(reason)
            snap = protocol.snapshot()
        self._emit(StepSkipped(key, reason.strip(), snap))
        self._check_finger(key.position)
        return snap

    def skip_finger(self, reason: str) -> ProtocolSnapshot:
        """Skip every step of the current finger that is not done (a missing finger)."""
        key = self.protocol.cursor
        if key is None:
            raise StationError("the protocol is complete; nothing to skip")
        snap = self.snapshot()
        while True:
            cur = self.protocol.cursor
            if cur is None or cur.position != key.position:
                break
            snap = self.skip(reason)
        return snap

    def _move(self, action: Callable[[Protocol], object]) -> ProtocolSnapshot:
        with self._guard():
            action(self.protocol)
            snap = self.protocol.snapshot()
        self._emit(ProtocolMoved(snap))
        return snap

    def back(self) -> ProtocolSnapshot:
        return self._move(lambda p: p.back())

    def forward(self) -> ProtocolSnapshot:
        return self._move(lambda p: p.forward())

    def go_to(self, position: int, step: str) -> ProtocolSnapshot:
        return self._move(lambda p: p.go_to(position, step))

    def retake(self, position: int | None = None, step: str | None = None) -> ProtocolSnapshot:
        """Put the cursor on a step to retake (default: the last acknowledged one)."""
        return self._move(lambda p: p.retake(position, step))

    def cancel(self) -> None:
        """End a capture that waits (for a photo upload, for a device to come back) as soon as
        possible; a scan or roll in progress ends within its own timeout. Any thread."""
        self._cancel.set()

    # -- the pedal ----------------------------------------------------------------------

    def wait_pedal(self, timeout: float) -> TriggerEvent | None:
        """Block until the pedal is pressed (None on timeout, or when no pedal is configured
        or it is not connected). Run it on its own worker thread."""
        pedal = self._devices.get("trigger")
        if pedal is None:
            time.sleep(min(timeout, 0.2))
            return None
        try:
            event = pedal.wait_press(timeout)
        except (DeviceTimeoutError, DeviceStateError):
            return None
        except DeviceDisconnectedError:
            self._supervisors["trigger"].wait_ready(timeout)
            return None
        self._emit(PedalPressed(event.button))
        return event

    # -- capturing ----------------------------------------------------------------------

    def capture(self) -> CaptureOutcome:
        """Capture the protocol's current request and record it; blocks (worker thread).

        Reconnects (through the supervisor) when the device is lost during the capture and
        tries again; a phone upload the endpoint refuses is reported (:class:`UploadRejected`)
        and the wait goes on. The quality verdict is in the outcome; a failing verdict does not
        undo anything (the operator retakes: :meth:`retake`).
        """
        if not self._busy.acquire(blocking=False):
            raise ControllerBusyError("a capture is already in progress")
        try:
            self._cancel.clear()
            request = self.protocol.request()
            if request is None:
                raise StationError("the protocol is complete; nothing to capture")
            try:
                outcome = self._capture(request)
            except FpstationError as exc:   # never let a worker thread die on a bad capture
                log.warning("capture of %s failed", request.key, exc_info=True)
                outcome = CaptureOutcome("error", request, message=str(exc))
        finally:
            self._busy.release()
        if outcome.acknowledged:
            self._emit(CaptureAcknowledged(request, tuple(c.id for c in outcome.captures),
                                           outcome.quality, outcome.snapshot,
                                           _preview(self._writer, outcome.captures)))
            self._check_finger(request.position, changed=True)
        elif outcome.kind == "retry":
            self._emit(CaptureRetry(request, outcome.quality or "other", outcome.message))
        else:
            self._emit(CaptureFailed(request, outcome.kind, outcome.message))
        return outcome

    def _check_finger(self, position: int, *, changed: bool = False) -> None:
        """Announce a finger whose steps are all finished: when it becomes so, and again when a
        capture changes it afterwards (a retake: its results must be computed again)."""
        protocol = self._protocol
        if protocol is None:
            return
        if protocol.finger_complete(position):
            if position not in self._finished_fingers or changed:
                self._finished_fingers.add(position)
                self._emit(FingerCaptured(position, self._writer.folder,
                                          self._writer.manifest.session_id))
        else:
            self._finished_fingers.discard(position)

    def _capture(self, request: CaptureRequest) -> CaptureOutcome:
        role = ROLE_OF[request.modality]
        device = self._tapped.get(role)
        if device is None:
            return CaptureOutcome("error", request, message=f"no {role} is configured; skip "
                                  "the step or configure the device")
        supervisor = self._supervisors[role]
        deadline = time.monotonic() + self._timeout(request.modality)
        recorder = self._recorder
        self._emit(CaptureStarted(request))
        with recorder.target(request.position, request.step, retake_of=request.retake_of):
            while True:
                before = len(recorder.recorded)
                remaining = deadline - time.monotonic()
                if self._cancel.is_set():
                    return CaptureOutcome("cancelled", request, message="cancelled")
                if remaining <= 0:
                    return CaptureOutcome("timeout", request, message=f"the {role} gave nothing "
                                          f"within {self._timeout(request.modality):g} s")
                try:
                    result = self._call(device, request, remaining)
                except DriverError as exc:
                    outcome = self._failed(request, role, device, supervisor, exc)
                    if outcome is None:     # the device came back: capture again
                        continue
                    return outcome
                if isinstance(result, RetryResult):
                    return CaptureOutcome("retry", request, quality=result.reason.value,
                                          message=result.message)
                captures = tuple(recorder.recorded[before:])
                break
        self.protocol.acknowledge(list(captures))
        extra = {}
        if request.modality == CaptureModality.CONTACT_FRAME:
            pads = [c.quality.get("pad_area_mm2") for step in ("scan-left", "scan-right")
                    for c in self.protocol.captures_in_use(request.position, step)]
            pads = [p for p in pads if p]
            if pads:
                extra["scan_pad_area_mm2"] = float(sum(pads) / len(pads))
        report = self._judge(request.modality, [dict(c.quality) for c in captures],
                             kind=FingerPosition(request.position).kind.value, **extra)
        return CaptureOutcome("acknowledged", request, captures, report,
                              snapshot=self.protocol.snapshot())

    def _failed(self, request: CaptureRequest, role: str, device: Device,
                supervisor: Supervisor, exc: DriverError) -> CaptureOutcome | None:
        """How a device error ends the capture, or None when the device was lost and came back
        within ``reconnect_s`` (then the capture is tried again)."""
        if isinstance(exc, (DeviceDisconnectedError, DeviceUnavailableError)):
            lost_message = f"{role} did not come back: {exc}"
        elif isinstance(exc, DeviceStateError) and not isinstance(exc, RecordingError) \
                and device.state in _GONE:
            lost_message = str(exc)
        elif isinstance(exc, DeviceStateError):     # a refused recording, a device not ready
            return CaptureOutcome("error", request, message=str(exc))
        elif isinstance(exc, DeviceTimeoutError):
            if self._cancel.is_set():
                return CaptureOutcome("cancelled", request, message="cancelled")
            return CaptureOutcome("timeout", request, message=str(exc))
        else:
            return CaptureOutcome("error", request, message=f"{role}: {exc}; try again")
        if self._reconnect(request, role, supervisor, exc):
            return None
        kind = "cancelled" if self._cancel.is_set() else "lost"
        return CaptureOutcome(kind, request, message=lost_message)

    def _timeout(self, modality: CaptureModality) -> float:
        t = self.timeouts
        return {CaptureModality.SCAN_3D: t.scan_s, CaptureModality.PHOTO: t.photo_s,
                CaptureModality.CONTACT_FRAME: t.roll_s}[modality]

    def _call(self, device: Device, request: CaptureRequest, remaining: float):
        if isinstance(device, Scanner3D):
            return device.capture(remaining)
        if isinstance(device, ContactSensor):
            return device.capture_sequence(self.roll_frames, remaining)
        if isinstance(device, PhoneCamera):
            return self._wait_photo(device, remaining)
        raise StationError(f"cannot capture with {device!r}")  # pragma: no cover

    def _wait_photo(self, device: PhoneCamera, remaining: float):
        """Wait in short slices: report refused uploads and notice a cancel while waiting."""
        end = time.monotonic() + remaining
        while True:
            self._report_rejections()
            left = end - time.monotonic()
            if self._cancel.is_set():
                raise DeviceTimeoutError("cancelled")
            if left <= 0:
                raise DeviceTimeoutError(f"no photo arrived within {remaining:.0f} s; ask the "
                                         "subject to take the photo and press Send")
            try:
                return device.wait_photo(min(0.25, left))
            except DeviceTimeoutError:
                continue
            finally:
                self._report_rejections()

    def _report_rejections(self) -> None:
        phone = self._devices.get("phone")
        server = getattr(phone, "server", None)
        if server is None:
            return
        total = sum(n for status, n in server.counts.items() if status >= 400)
        new = total - self._rejections_seen
        if new <= 0:
            return
        self._rejections_seen = total
        for entry in list(server.rejections)[-new:]:
            self._emit(UploadRejected(int(entry["status"]), str(entry["reason"]),
                                      str(entry["message"])))

    def _reconnect(self, request: CaptureRequest, role: str, supervisor: Supervisor,
                   exc: Exception) -> bool:
        self._emit(CaptureWaiting(request, role, f"{role} disconnected, reconnecting ({exc})"))
        end = time.monotonic() + self.timeouts.reconnect_s
        while time.monotonic() < end:
            if self._cancel.is_set():
                return False
            if supervisor.wait_ready(min(0.25, max(0.01, end - time.monotonic()))):
                return True
        return False


def _preview(writer: SessionWriter | None, captures: Sequence[SessionCapture]):
    """A small grey preview of a photo or the middle sampled frame (None for scans)."""
    if writer is None or not captures:
        return None
    cap = captures[0]
    if cap.modality == CaptureModality.CONTACT_FRAME:
        sampled = [c for c in captures if c.sampled]
        cap = sampled[len(sampled) // 2] if sampled else captures[len(captures) // 2]
    elif cap.modality != CaptureModality.PHOTO:
        return None
    try:
        import cv2
        import numpy as np
        data = np.frombuffer((writer.folder / cap.path).read_bytes(), np.uint8)
        grey = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        if grey is None:
            return None
        scale = 160.0 / max(grey.shape)
        return cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) \
            if scale < 1 else grey
    except OSError:
        return None
