"""The recording tap: wraps a live device and writes every capture into a recorded session.

Like pyserial's ``spy://`` it sits around the real driver (no second code path): the wrapped
device's own call runs, and its result is written and hashed by ``core.session.SessionWriter``
before the tap returns it, so a capture the station sees is a capture on disk.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Iterator, Sequence

from core.capture import DeviceIdentity
from core.errors import SessionError
from core.finger import FingerPosition
from core.session import SAMPLED_FRAME_COUNT, SessionCapture, SessionWriter, sample_indices
from drivers.base import (ContactFrame, ContactSensor, Device, DeviceEvent, DeviceState,
                          PhoneCamera, PhotoResult, RetryResult, Scanner3D, ScanResult,
                          SequenceResult, TriggerEvent, TriggerInput, check_timeout)
from drivers.errors import DeviceStateError

log = logging.getLogger(__name__)


class RecordingError(DeviceStateError):
    """The tap could not record a capture (no target step set, or the session refused it)."""


@dataclasses.dataclass(frozen=True)
class Target:
    """Where the next capture goes: finger position, protocol step, and what it retakes."""

    position: int
    step: str
    retake_of: str | None = None


class Recorder:
    """A session writer and the current target; :meth:`wrap` makes recording devices.

    The station (or a test) says where captures go with :meth:`target` (a context manager) or
    :meth:`set_target`; a capture made with no target raises :class:`RecordingError` before the
    device is asked, so nothing is captured that cannot be recorded.
    """

    def __init__(self, writer: SessionWriter, *, assess: Callable | None = None):
        self.writer = writer
        #: ``assess(target, result)`` -> quality figures (name -> number) of a scan or photo, or
        #: one mapping per frame of a sequence: computed before the capture is written and stored
        #: with it beside the device's own figures. None: the device's figures only.
        self.assess = assess
        self._target: Target | None = None
        self._lock = threading.Lock()
        self.recorded: list[SessionCapture] = []

    def set_target(self, position: int | None, step: str | None = None, *,
                   retake_of: str | None = None) -> None:
        with self._lock:
            self._target = None if position is None else Target(int(position), str(step),
                                                                 retake_of)

    @contextlib.contextmanager
    def target(self, position: int, step: str, *, retake_of: str | None = None) -> Iterator[None]:
        self.set_target(position, step, retake_of=retake_of)
        try:
            yield
        finally:
            self.set_target(None)

    def current(self, what: str) -> Target:
        with self._lock:
            target = self._target
        if target is None:
            raise RecordingError(f"recording tap: {what} without a target; call "
                                 "recorder.set_target(position, step) first")
        return target

    def wrap(self, device: Device) -> Device:
        """A device of the same kind that records what ``device`` captures."""
        for base, cls in ((Scanner3D, RecordingScanner3D), (ContactSensor, RecordingContactSensor),
                          (PhoneCamera, RecordingPhoneCamera), (TriggerInput, RecordingTrigger)):
            if isinstance(device, base):
                return cls(device, self)
        raise RecordingError(f"recording tap: cannot wrap {type(device).__name__}")

    def figures(self, target: Target, result) -> list[dict] | dict:
        """Quality figures of a result from :attr:`assess` (empty without it, or when the
        assessment fails: a capture is never lost to its quality check)."""
        empty = [{} for _ in result.frames] if isinstance(result, SequenceResult) else {}
        if self.assess is None:
            return empty
        try:
            figures = self.assess(target, result)
        except Exception:
            log.warning("recording tap: the quality of %s %s could not be assessed; recorded "
                        "without figures", target.position, target.step, exc_info=True)
            return empty
        if isinstance(result, SequenceResult):
            figures = list(figures)
            if len(figures) != len(result.frames):
                raise RecordingError(f"recording tap: assess gave {len(figures)} figure sets "
                                     f"for {len(result.frames)} frames")
            return [dict(f) for f in figures]
        return dict(figures)

    def _add(self, target: Target, data: bytes, **kwargs) -> SessionCapture:
        try:
            cap = self.writer.add_capture(target.position, target.step, data,
                                          retake_of=target.retake_of, **kwargs)
        except SessionError as exc:
            raise RecordingError(f"recording tap: the capture could not be recorded: {exc}") \
                from exc
        self.recorded.append(cap)
        return cap


def _with_capture(result, caps: list[SessionCapture]):
    ids = [c.id for c in caps]
    return dataclasses.replace(result, meta={**result.meta,
                                             "capture_id": ids[0] if len(ids) == 1 else ids})


class _Tap:
    """Delegation of a device's life cycle, state and events to the wrapped device."""

    def __init__(self, inner: Device, recorder: Recorder):
        Device.__init__(self, inner.url, timeout=inner.default_timeout, retries=0)
        self.inner = inner
        self.recorder = recorder

    @property
    def state(self) -> DeviceState:
        return self.inner.state

    def subscribe(self, callback: Callable[[DeviceEvent], None]) -> Callable[[], None]:
        return self.inner.subscribe(callback)

    def open(self):
        self.inner.open()
        return self

    def close(self) -> None:
        self.inner.close()

    def reopen(self) -> None:
        self.inner.reopen()

    def ping(self, timeout: float | None = None) -> None:
        self.inner.ping(timeout)

    def describe(self) -> DeviceIdentity:
        return self.inner.describe()

    @property
    def expected_serial(self):
        return self.inner.expected_serial

    @expected_serial.setter
    def expected_serial(self, value):
        if hasattr(self, "inner"):
            self.inner.expected_serial = value

    def _open(self) -> None:
        raise DeviceStateError("a recording tap opens its wrapped device")  # pragma: no cover

    def _close(self) -> None:  # pragma: no cover
        pass

    def _describe(self) -> DeviceIdentity:  # pragma: no cover
        return self.inner.describe()

    def __repr__(self) -> str:
        return f"<recording {self.inner!r}>"


class RecordingScanner3D(_Tap, Scanner3D):
    def capture(self, timeout: float | None = None) -> ScanResult | RetryResult:
        check_timeout(timeout, 1.0)
        target = self.recorder.current("capture")
        result = self.inner.capture(timeout)
        if isinstance(result, RetryResult):
            return result
        quality = {**result.quality, **self.recorder.figures(target, result)}
        cap = self.recorder._add(target, result.data, device=result.device,
                                 timestamp=result.timestamp, quality=quality,
                                 meta=result.meta)
        return _with_capture(result, [cap])

    def _capture(self, timeout: float):  # pragma: no cover - capture() is overridden
        raise NotImplementedError


def encode_frames(frames: Sequence[ContactFrame], workers: int | None = None) -> list[bytes]:
    """PNG bytes of every frame, in order, encoded on ``workers`` threads (default: every core).

    The PNG encoder releases the GIL, so a roll of 80 frames is encoded about as many times
    faster as there are cores (one core: about 45 frames/s for 640 x 640, below a 50 fps sensor).
    Frames that arrived as PNG are passed through.
    """
    workers = max(1, min(len(frames), workers or os.cpu_count() or 1))
    if workers == 1:
        return [f.png() for f in frames]
    with ThreadPoolExecutor(workers, thread_name_prefix="png-encode") as pool:
        return list(pool.map(ContactFrame.png, frames))


class RecordingContactSensor(_Tap, ContactSensor):
    """Records a rolling sequence in one batch; a new roll of a step that already has frames in
    use (a retake, or a roll cut short by a crash) replaces them frame by frame.

    For such a retake the target's ``retake_of`` names any frame of the roll in use; each new frame
    then replaces the frame in use with its index, so the new roll must cover every recorded
    index (ask for at least as many frames). The frames are written in an order that never marks
    more than eight frames sampled at once, inside one ``writer.batch()`` (a crash leaves the
    earlier roll as it was), and the step is marked done when the new roll has its eight
    sampled frames.
    """

    def capture_sequence(self, n_frames: int,
                         timeout: float | None = None) -> SequenceResult | RetryResult:
        check_timeout(timeout, 1.0)
        target = self.recorder.current("capture_sequence")
        writer = self.recorder.writer
        in_use = _frames_in_use(writer, target.position, target.step)
        ids = {c.id for c in in_use.values()}
        if in_use and target.retake_of not in ids:
            raise RecordingError(
                f"recording tap: finger {target.position} {target.step} already has "
                f"{len(in_use)} frames recorded; set the target's retake_of to one of them "
                f"(e.g. {min(in_use.items())[1].id!r}) to roll again")
        if not in_use and target.retake_of is not None:
            raise RecordingError(f"recording tap: retake_of {target.retake_of!r} is not a frame "
                                 f"in use of finger {target.position} {target.step}")
        result = self.inner.capture_sequence(n_frames, timeout)
        if isinstance(result, RetryResult):
            return result
        n = len(result.frames)
        uncovered = sorted(set(in_use) - {f.index for f in result.frames})
        if uncovered:
            raise RecordingError(
                f"recording tap: the new roll has {n} frames but frames {uncovered[:5]} of the "
                f"recorded roll would stay in use; roll again with at least {len(in_use)} frames "
                "(nothing was recorded)")
        sampled = set(sample_indices(n)) if n >= SAMPLED_FRAME_COUNT else set()
        figures = self.recorder.figures(target, result)
        encoded = encode_frames(result.frames)
        plan = []
        for i, (frame, data) in enumerate(zip(result.frames, encoded)):
            old = in_use.get(frame.index)
            delta = int(i in sampled) - int(bool(old is not None and old.sampled))
            plan.append((delta, i, frame, data, old))
        caps: list = [None] * n
        position = FingerPosition(target.position)
        with writer.batch():
            if in_use:
                try:
                    writer.mark_step(position, target.step, "pending")
                except SessionError as exc:
                    raise RecordingError(f"recording tap: cannot start the new roll: {exc}") \
                        from exc
            if in_use:  # a retake: frames that lower the sampled count first (never above 8)
                plan.sort(key=lambda p: (p[0], p[1]))
            for _delta, i, frame, data, old in plan:
                caps[i] = self.recorder._add(
                    dataclasses.replace(target, retake_of=old.id if old is not None else None),
                    data, device=result.device, timestamp=frame.timestamp, meta=frame.header,
                    quality=figures[i], frame_index=frame.index, sampled=i in sampled)
            if sampled:
                try:
                    writer.mark_step(position, target.step, "done")
                except SessionError as exc:
                    raise RecordingError(f"recording tap: sequence recorded but the step could "
                                         f"not be marked done: {exc}") from exc
        return _with_capture(result, caps)

    def read_frame(self, timeout: float | None = None) -> ContactFrame | RetryResult:
        """Live view: passed through, not recorded."""
        return self.inner.read_frame(timeout)

    def _capture_sequence(self, n_frames, timeout):  # pragma: no cover
        raise NotImplementedError

    def _read_frame(self, timeout):  # pragma: no cover
        raise NotImplementedError


class RecordingPhoneCamera(_Tap, PhoneCamera):
    def wait_photo(self, timeout: float | None = None) -> PhotoResult | RetryResult:
        check_timeout(timeout, 1.0)
        target = self.recorder.current("wait_photo")
        result = self.inner.wait_photo(timeout)
        if isinstance(result, RetryResult):
            return result
        cap = self.recorder._add(target, result.data, device=result.device,
                                 timestamp=result.timestamp,
                                 quality=self.recorder.figures(target, result),
                                 meta={**result.meta, "filename": result.filename,
                                       "content_type": result.content_type})
        return _with_capture(result, [cap])

    def _wait_photo(self, timeout):  # pragma: no cover
        raise NotImplementedError


class RecordingTrigger(_Tap, TriggerInput):
    """Presses are not captures: passed through, not recorded."""

    def wait_press(self, timeout: float | None = None) -> TriggerEvent:
        return self.inner.wait_press(timeout)

    def _wait_press(self, timeout):  # pragma: no cover
        raise NotImplementedError


def _frames_in_use(writer: SessionWriter, position: int, step: str) -> dict[int, SessionCapture]:
    """The frames in use of a finger's step, by frame index (empty if none is recorded)."""
    for finger in writer.manifest.fingers:
        if int(finger.position) == int(position):
            for record in finger.steps:
                if record.name == step:
                    return {c.frame_index: c for c in record.current
                            if c.frame_index is not None}
    return {}


def record(device: Device, writer: SessionWriter, *,
           assess: Callable | None = None) -> tuple[Device, Recorder]:
    """Wrap ``device`` in a tap writing to ``writer``; returns (recording device, recorder)."""
    recorder = Recorder(writer, assess=assess)
    return recorder.wrap(device), recorder
