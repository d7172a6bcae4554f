"""Device framework: states, events, results and one abstract base class per device kind.

The base classes implement the public calls (open, capture, ...) around small ``_open``,
``_close``, ``_describe`` and ``_capture``-style methods that each backend overrides; timeouts,
retries, state changes, events and the translation of library errors live here, once.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from datetime import datetime
from enum import Enum
from typing import Any, Callable, ClassVar, TypeVar

import numpy as np

from core.capture import DeviceIdentity, utc_now
from drivers.errors import (DeviceDisconnectedError, DeviceStateError, DeviceTimeoutError,
                            DeviceUnavailableError, DriverError, ProtocolError,
                            translate_os_error)

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Timeout used when a call passes ``timeout=None`` and the device was built without one.
DEFAULT_TIMEOUT_S = 10.0


class DeviceState(str, Enum):
    """Where a device is in its life; every change is published as a :class:`DeviceEvent`."""

    CLOSED = "closed"      # not open (initial and final state)
    OPENING = "opening"    # open() in progress
    READY = "ready"        # open and idle
    BUSY = "busy"          # a call (capture, wait) is in progress
    LOST = "lost"          # was open, the device went away; a supervisor may restore it
    ERROR = "error"        # open failed, or the device is unusable until closed and reopened


@dataclass(frozen=True)
class DeviceEvent:
    """A state change of a device, given to the callbacks registered with ``subscribe``.

    ``name`` is ``"lost"`` (the device went away), ``"restored"`` (it is back after a loss),
    or ``"state"`` for any other change.
    """

    device: "Device"
    old: DeviceState
    new: DeviceState
    reason: str = ""
    timestamp: datetime = field(default_factory=utc_now)

    @property
    def name(self) -> str:
        if self.new == DeviceState.LOST and self.old != DeviceState.LOST:
            return "lost"
        if self.old == DeviceState.LOST and self.new == DeviceState.READY:
            return "restored"
        return "state"


@dataclass(frozen=True)
class DeviceInfo:
    """A device found by ``detect()``: the URL that opens it and what is known before opening."""

    url: str
    kind: str
    description: str = ""
    serial: str | None = None
    available: bool = True
    problem: str = ""          # why it cannot be opened (permission, busy), if known


# ------------------------------------------------------------------------------ results

class RetryReason(str, Enum):
    """Why the operator must try again (libfprint's RETRY codes, for our devices)."""

    TOO_SHORT = "too-short"          # roll or swipe too short
    OFF_CENTRE = "off-centre"        # finger not centred on the sensor or in the scan volume
    LIFT_FINGER = "lift-finger"      # remove the finger and place it again
    TOO_FAST = "too-fast"            # moved too fast
    NO_FINGER = "no-finger"          # nothing in the field of view
    POOR_QUALITY = "poor-quality"    # the device judged the capture unusable
    OTHER = "other"


@dataclass(frozen=True)
class RetryResult:
    """A capture the operator must repeat; a result, not an error (nothing is broken)."""

    reason: RetryReason
    message: str = ""
    device: DeviceIdentity | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "reason", RetryReason(self.reason))

    @property
    def retry(self) -> bool:
        return True


@dataclass(frozen=True)
class ScanResult:
    """One 3D scan: the PLY bytes as they will be stored, and the device's metadata."""

    data: bytes
    device: DeviceIdentity
    timestamp: datetime = field(default_factory=utc_now)
    meta: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)
    content_type: str = "application/x-ply"

    retry: ClassVar[bool] = False


@dataclass(frozen=True)
class ContactFrame:
    """One FTIR frame: PNG bytes or a (H, W) uint8 array (or both), and its frame header.

    ``header`` holds what the sensor said about the frame (sequence number, exposure, finger
    detected, ...). Use :meth:`png` and :meth:`array` to get either form.
    """

    index: int
    data: bytes | None = None
    image: np.ndarray | None = None
    header: dict = field(default_factory=dict)
    timestamp: datetime = field(default_factory=utc_now)
    ppi: float = 500.0

    retry: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if self.data is None and self.image is None:
            raise ValueError("a contact frame needs PNG bytes or an image array")
        if self.image is not None:
            img = np.asarray(self.image)
            if img.dtype != np.uint8 or img.ndim != 2:
                raise ValueError(f"a contact frame image must be (H, W) uint8, got "
                                 f"{img.dtype} {img.shape}")

    def png(self) -> bytes:
        """The frame as PNG bytes (encoded from the array when the sensor sent raw pixels)."""
        if self.data is not None:
            return self.data
        from core.io.image_io import encode_image
        return encode_image(self.image, "png", ppi=self.ppi)

    def array(self) -> np.ndarray:
        """The frame as a (H, W) uint8 array (decoded from the PNG when needed)."""
        if self.image is not None:
            return self.image
        import io

        from PIL import Image
        with Image.open(io.BytesIO(self.data)) as im:
            return np.asarray(im.convert("L"), dtype=np.uint8)


@dataclass(frozen=True)
class SequenceResult:
    """A rolling sequence of contact frames, in order, with the device's metadata."""

    frames: tuple[ContactFrame, ...]
    device: DeviceIdentity
    timestamp: datetime = field(default_factory=utc_now)
    meta: dict = field(default_factory=dict)

    retry: ClassVar[bool] = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "frames", tuple(self.frames))

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class PhotoResult:
    """One phone photo: the image bytes as uploaded, their content type and original name."""

    data: bytes
    content_type: str
    filename: str
    device: DeviceIdentity
    timestamp: datetime = field(default_factory=utc_now)
    meta: dict = field(default_factory=dict)

    retry: ClassVar[bool] = False


@dataclass(frozen=True)
class TriggerEvent:
    """A press of the foot pedal (or another trigger): which button, and when."""

    button: str
    device: DeviceIdentity
    timestamp: datetime = field(default_factory=utc_now)
    meta: dict = field(default_factory=dict)

    retry: ClassVar[bool] = False


# ------------------------------------------------------------------------------ Device

def check_timeout(timeout: float | None, default: float) -> float:
    """``timeout`` as positive finite seconds (``default`` for None); ValueError otherwise."""
    if timeout is None:
        return default
    try:
        value = float(timeout)
    except (TypeError, ValueError):
        raise ValueError(f"timeout must be a number of seconds, got {timeout!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"timeout must be a positive finite number of seconds, got {timeout!r}")
    return value


class Device(ABC):
    """Base of every device: life cycle, state events, error translation, timeouts, retries.

    Subclasses set ``kind`` (the :class:`DeviceIdentity` kind, e.g. ``"scanner-3d"``) and
    override ``_open``, ``_close`` and ``_describe``; the per-kind bases below add the capture
    call. A backend raises :mod:`drivers.errors` types or lets library errors through: the base
    translates ``OSError`` (and whatever the backend's :meth:`_translate` knows) into
    unavailable / permission / timeout / disconnected errors.

    Parameters
    ----------
    url : str
        The URL the device was opened from (kept in its identity).
    timeout : float
        Default timeout in seconds of calls given ``timeout=None``.
    retries : int
        How many times a call that failed with a :class:`ProtocolError` is repeated (within the
        same deadline) before the error is raised. Timeouts are not repeated: the time is spent.
    """

    kind: ClassVar[str] = "device"

    def __init__(self, url: str = "", *, timeout: float = DEFAULT_TIMEOUT_S, retries: int = 0):
        self.url = url
        self.default_timeout = check_timeout(timeout, DEFAULT_TIMEOUT_S)
        if int(retries) < 0:
            raise ValueError(f"retries must be >= 0, got {retries!r}")
        self.retries = int(retries)
        self._state = DeviceState.CLOSED
        self._state_lock = threading.RLock()
        self._call_lock = threading.RLock()
        self._subscribers: list[Callable[[DeviceEvent], None]] = []
        self._identity: DeviceIdentity | None = None
        self._closing = False
        #: When set, open() refuses a device reporting another serial number (the supervisor
        #: sets it so that a reconnection finds the same device, not just the same port).
        self.expected_serial: str | None = None

    # -- state and events --------------------------------------------------------------

    @property
    def state(self) -> DeviceState:
        return self._state

    def subscribe(self, callback: Callable[[DeviceEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every state change; returns a function that unsubscribes.

        Callbacks run on the thread that caused the change and must return quickly (post a
        message to the UI, set an event); an exception in one is logged and ignored.
        """
        with self._state_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._state_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _set_state(self, new: DeviceState, reason: str = "") -> None:
        with self._state_lock:
            old = self._state
            if old == new:
                return
            self._state = new
            subscribers = list(self._subscribers)
        event = DeviceEvent(self, old, new, reason)
        for callback in subscribers:
            try:
                callback(event)
            except Exception:  # a broken listener must not break the device
                log.exception("device event listener %r failed on %s", callback, event.name)

    def mark_lost(self, reason: str) -> None:
        """Record that the device went away (used by backends and the supervisor)."""
        if self._state not in (DeviceState.CLOSED,) and not self._closing:
            self._set_state(DeviceState.LOST, reason)

    # -- life cycle --------------------------------------------------------------------

    def open(self) -> "Device":
        """Open the device (idempotent when already ready). Returns the device itself."""
        with self._call_lock:
            if self._closing:
                raise DeviceStateError(f"{self.url or self.kind}: open() while closing")
            if self._state in (DeviceState.READY, DeviceState.BUSY):
                return self
            was_lost = self._state == DeviceState.LOST
            if not was_lost:
                self._set_state(DeviceState.OPENING, "opening")
            try:
                self._open()
                identity = self._describe()
                if self.expected_serial is not None and identity.serial != self.expected_serial:
                    raise DeviceUnavailableError(
                        f"{self.url or self.kind}: found a {identity.model} with serial "
                        f"{identity.serial}, expected serial {self.expected_serial}; plug the "
                        "original device back in (or reconfigure the station)")
                self._identity = identity
            except BaseException as exc:
                err = self._translate_any(exc, opening=True)
                try:
                    self._close()
                except Exception:
                    log.debug("cleanup after a failed open of %s failed", self.url, exc_info=True)
                if not was_lost:
                    self._set_state(DeviceState.ERROR, str(err))
                if err is exc:
                    raise
                raise err from exc
            self._set_state(DeviceState.READY, "restored" if was_lost else "opened")
            return self

    def close(self) -> None:
        """Close the device and release every resource (idempotent; safe from any state).

        May be called from another thread while a call is waiting: the transport is closed at
        once (so the wait ends), then ``close`` waits for that call to return; the call raises
        :class:`DeviceStateError` ("closed while waiting").
        """
        with self._state_lock:
            if self._state == DeviceState.CLOSED or self._closing:
                return
            self._closing = True
        try:
            try:
                self._close()
            except Exception:
                log.warning("closing %s failed", self.url or self.kind, exc_info=True)
            with self._call_lock:
                try:
                    self._close()  # idempotent: also releases what a racing call reopened
                except Exception:
                    log.debug("second close of %s failed", self.url, exc_info=True)
                self._set_state(DeviceState.CLOSED, "closed")
        finally:
            self._closing = False

    def reopen(self) -> None:
        """Close the transport and open it again, keeping the LOST state until it works.

        The supervisor calls this; on success the device is READY and a ``restored`` event is
        published. Raises the drivers error of the failed open.
        """
        with self._call_lock:
            try:
                self._close()
            except Exception:
                log.debug("closing lost %s failed", self.url, exc_info=True)
            if self._state != DeviceState.LOST:
                self._set_state(DeviceState.LOST, "reopening")
            self.open()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def describe(self) -> DeviceIdentity:
        """Who the device is (model, serial, firmware, URL); needs the device open once."""
        if self._identity is None:
            if self._state in (DeviceState.CLOSED, DeviceState.ERROR, DeviceState.OPENING):
                raise DeviceStateError(f"{self.url or self.kind}: describe() needs the device "
                                       "open; call open() first")
            self._identity = self._describe()
        return self._identity

    @classmethod
    def detect(cls) -> list[DeviceInfo]:
        """Devices of this backend present on the machine (default: none can be detected)."""
        return []

    def ping(self, timeout: float | None = None) -> None:
        """Check that the device still answers (the supervisor's health check).

        Raises :class:`DeviceDisconnectedError` (and moves to LOST) when it went away.
        """
        self._call("ping", self._ping, timeout, busy=False)

    def _ping(self, timeout: float) -> None:
        """Backends with a cheap status request override this (default: nothing to check)."""

    # -- the one place calls go through ------------------------------------------------

    def _call(self, what: str, fn: Callable[[float], T], timeout: float | None, *,
              busy: bool = True) -> T:
        """Run ``fn(timeout)`` in the BUSY state with retries and error translation.

        ``fn`` receives the remaining time in seconds and must return within it (or raise
        :class:`DeviceTimeoutError`). A :class:`ProtocolError` is retried ``self.retries`` times
        while time remains; a :class:`DeviceDisconnectedError` moves the device to LOST.
        ``busy=False`` (health checks) runs without the BUSY/READY events.
        """
        budget = check_timeout(timeout, self.default_timeout)
        with self._call_lock:
            state = self._state
            name = self.url or self.kind
            if state == DeviceState.LOST:
                raise DeviceDisconnectedError(f"{name}: the device is disconnected; reconnect it "
                                              "(the supervisor retries on its own)")
            if state != DeviceState.READY:
                raise DeviceStateError(f"{name}: {what} needs an open device (state is "
                                       f"{state.value}); call open() first")
            deadline = time.monotonic() + budget
            if busy:
                self._set_state(DeviceState.BUSY, what)
            attempt = 0
            end_state = DeviceState.READY
            try:
                while True:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        raise DeviceTimeoutError(f"{name}: {what} did not finish within "
                                                 f"{budget:g} s; check the device and try again")
                    try:
                        return fn(remaining)
                    except BaseException as exc:
                        if self._closing:
                            raise DeviceStateError(f"{name}: {what} was interrupted because "
                                                   "the device was closed") from exc
                        err = self._translate_any(exc, opening=False)
                        if isinstance(err, ProtocolError) and attempt < self.retries and \
                                deadline - time.monotonic() > 0:
                            attempt += 1
                            log.info("%s: %s failed (%s); retry %d of %d", name, what, err,
                                     attempt, self.retries)
                            continue
                        if isinstance(err, DeviceDisconnectedError):
                            end_state = DeviceState.LOST
                            self._on_lost(err)
                        if err is exc:
                            raise
                        raise err from exc
            finally:
                if self._closing:
                    pass
                elif end_state == DeviceState.LOST:
                    self._set_state(DeviceState.LOST, "disconnected")
                elif self._state == DeviceState.BUSY:
                    self._set_state(DeviceState.READY, "idle")

    def _translate_any(self, exc: BaseException, *, opening: bool) -> BaseException:
        """The drivers error for ``exc`` (itself if it already is one, or not translatable)."""
        if isinstance(exc, DriverError):
            return exc
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            return exc
        translated = self._translate(exc, opening=opening)
        if translated is not None:
            return translated
        if isinstance(exc, OSError):
            return translate_os_error(exc, self.url or self.kind, opening=opening)
        return exc

    def _translate(self, exc: BaseException, *, opening: bool) -> DriverError | None:
        """Backends map their library's errors here (return None for "not mine")."""
        return None

    def _on_lost(self, err: DriverError) -> None:
        """Hook: release the dead transport when the device is lost (default: nothing)."""

    # -- what backends implement -------------------------------------------------------

    @abstractmethod
    def _open(self) -> None:
        """Open the transport and check that the device answers."""

    @abstractmethod
    def _close(self) -> None:
        """Release every resource (idempotent; also called after a failed open)."""

    @abstractmethod
    def _describe(self) -> DeviceIdentity:
        """Identity of the open device."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.url!r} {self._state.value}>"


# ------------------------------------------------------------------------------ kinds

class Scanner3D(Device):
    """A structured-light 3D scanner: one call, one partial scan as PLY bytes."""

    kind: ClassVar[str] = "scanner-3d"

    def capture(self, timeout: float | None = None) -> ScanResult | RetryResult:
        """Trigger one scan and return it (or a :class:`RetryResult` for the operator)."""
        return self._call("capture", self._capture, timeout)

    @abstractmethod
    def _capture(self, timeout: float) -> ScanResult | RetryResult:
        """Make one scan within ``timeout`` seconds."""


class ContactSensor(Device):
    """An FTIR contact sensor: single frames, or a rolling sequence of ``n_frames``."""

    kind: ClassVar[str] = "contact-sensor"

    def capture_sequence(self, n_frames: int,
                         timeout: float | None = None) -> SequenceResult | RetryResult:
        """Record a rolling sequence of ``n_frames`` frames (or a :class:`RetryResult`)."""
        if int(n_frames) != n_frames or n_frames < 1:
            raise ValueError(f"n_frames must be a positive integer, got {n_frames!r}")
        return self._call("capture_sequence",
                          lambda remaining: self._capture_sequence(int(n_frames), remaining),
                          timeout)

    def read_frame(self, timeout: float | None = None) -> ContactFrame | RetryResult:
        """Read one frame (live view)."""
        return self._call("read_frame", self._read_frame, timeout)

    @abstractmethod
    def _capture_sequence(self, n_frames: int, timeout: float) -> SequenceResult | RetryResult:
        """Record ``n_frames`` frames within ``timeout`` seconds."""

    @abstractmethod
    def _read_frame(self, timeout: float) -> ContactFrame | RetryResult:
        """Read one frame within ``timeout`` seconds."""


class PhoneCamera(Device):
    """A phone that uploads photos: wait for the next one."""

    kind: ClassVar[str] = "phone-camera"

    def wait_photo(self, timeout: float | None = None) -> PhotoResult | RetryResult:
        """Wait for the next photo (image bytes as uploaded, content type, file name)."""
        return self._call("wait_photo", self._wait_photo, timeout)

    @abstractmethod
    def _wait_photo(self, timeout: float) -> PhotoResult | RetryResult:
        """Wait at most ``timeout`` seconds for a photo."""


class TriggerInput(Device):
    """A trigger (foot pedal): wait for the next press."""

    kind: ClassVar[str] = "trigger"

    def wait_press(self, timeout: float | None = None) -> TriggerEvent:
        """Wait for the next press."""
        return self._call("wait_press", self._wait_press, timeout)

    @abstractmethod
    def _wait_press(self, timeout: float) -> TriggerEvent:
        """Wait at most ``timeout`` seconds for a press."""


DEVICE_KINDS: dict[str, type[Device]] = {
    Scanner3D.kind: Scanner3D, ContactSensor.kind: ContactSensor,
    PhoneCamera.kind: PhoneCamera, TriggerInput.kind: TriggerInput,
}


def result_is_retry(result: Any) -> bool:
    """True for a :class:`RetryResult` (a result every kind may return instead of data)."""
    return isinstance(result, RetryResult)
