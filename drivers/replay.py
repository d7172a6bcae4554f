"""Replay backends: a recorded session played back as a scanner, a contact sensor or a phone.

``replay://SESSION_DIR?device=scanner|contact|phone&speed=max|real|<factor>&loop=false&position=N``
gives the recorded bytes (same sha256), device identities, timestamps, quality and metadata;
pacing is a separate layer (:class:`Pacer`) with an injectable clock.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Callable

from core.capture import CaptureModality, DeviceIdentity
from core.errors import SessionError
from core.session import Session, SessionCapture, read_session
from drivers.base import (ContactFrame, ContactSensor, Device, PhoneCamera, PhotoResult,
                          RetryResult, Scanner3D, ScanResult, SequenceResult)
from drivers.errors import (DeviceStateError, DeviceTimeoutError, DeviceUnavailableError,
                            DeviceURLError, ProtocolError)
from drivers.url import DeviceURL, Option


class ReplayExhaustedError(DeviceTimeoutError):
    """Every recorded capture of this kind has been replayed (``loop=true`` starts again)."""


# ------------------------------------------------------------------------------ pacing

def parse_speed(text: str) -> float | None:
    """``max`` -> None (no waiting), ``real`` -> 1.0, a positive number -> that factor."""
    if text == "max":
        return None
    if text == "real":
        return 1.0
    value = float(text)
    if not value > 0 or value != value or value == float("inf"):
        raise ValueError("speed must be max, real or a positive factor (2 = twice as fast)")
    return value


class Pacer:
    """Releases recorded items at their recorded pace (python-can's ``MessageSync``).

    The first item is released at once and fixes the origin; item ``k`` is released when
    ``(t_k - t_0) / speed`` seconds have passed on ``clock`` since then. ``speed=None`` releases
    everything at once. ``clock`` returns seconds (monotonic); ``sleep(seconds)`` waits and
    returns True if the wait was cancelled; both are injectable for tests.
    """

    def __init__(self, speed: float | None, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], bool] | None = None):
        self.speed = speed
        self.clock = clock
        self._cancel = threading.Event()
        self.sleep = sleep or self._cancel.wait
        self._origin: tuple[float, datetime] | None = None

    def reset(self) -> None:
        self._origin = None

    def cancel(self) -> None:
        """End a wait in progress (and refuse to wait until :meth:`resume`)."""
        self._cancel.set()

    def resume(self) -> None:
        self._cancel.clear()

    def delay_for(self, recorded: datetime) -> float:
        """Seconds to wait before releasing an item recorded at ``recorded`` (0 if due)."""
        if self.speed is None or self._origin is None:
            return 0.0
        start, t0 = self._origin
        due = start + (recorded - t0).total_seconds() / self.speed
        return max(0.0, due - self.clock())

    def wait(self, recorded: datetime, timeout: float) -> None:
        """Wait until the item is due; :class:`DeviceTimeoutError` if that is beyond ``timeout``."""
        if self._origin is None:
            self._origin = (self.clock(), recorded)
            return
        delay = self.delay_for(recorded)
        if delay > timeout:
            if self.sleep(timeout):
                raise DeviceStateError("replay: closed while waiting")
            raise DeviceTimeoutError(f"replay: the next recorded capture comes in {delay:.1f} s, "
                                     f"beyond the {timeout:g} s timeout")
        if delay > 0 and self.sleep(delay):
            raise DeviceStateError("replay: closed while waiting")


# ------------------------------------------------------------------------------ backends

REPLAY_OPTIONS = (
    Option("device", str, None, choices=("scanner", "contact", "phone"),
           help="which recorded device to play"),
    Option("speed", str, "max", parse=lambda s: (parse_speed(s), s)[1],
           help="max, real or a factor"),
    Option("loop", bool, False, help="start again after the last capture"),
    Option("position", int, None, minimum=1, maximum=10, help="replay one finger only"),
    Option("verify", bool, True, help="re-hash every file when opening"),
    Option("timeout", float, 10.0, minimum=0.001),
)


@dataclass(frozen=True)
class _Item:
    capture: SessionCapture
    path: Path


class _ReplayDevice(Device):
    """Shared part: read the session on open, hand out its captures of one modality in order."""

    modality: CaptureModality

    def __init__(self, folder: str | Path, *, url: str = "", speed: float | None = None,
                 loop: bool = False, position: int | None = None, verify: bool = True,
                 timeout: float = 10.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], bool] | None = None):
        super().__init__(url or f"replay://{folder}", timeout=timeout)
        self.folder = Path(folder)
        self.loop = loop
        self.position = position
        self.verify = verify
        self.pacer = Pacer(speed, clock=clock, sleep=sleep)
        self._session: Session | None = None
        self._items: list = []
        self._next = 0

    def _open(self) -> None:
        try:
            self._session = read_session(self.folder, verify=self.verify)
        except SessionError as exc:
            raise DeviceUnavailableError(f"replay: {exc}") from exc
        caps = [c for c in self._session.captures(position=self.position,
                                                  modality=self.modality,
                                                  include_retaken=True)]
        caps.sort(key=lambda c: c.timestamp)   # stable: manifest order among equal times
        self._items = self._group([_Item(c, self._session.path_of(c)) for c in caps])
        if not self._items:
            where = f" for finger {self.position}" if self.position else ""
            raise DeviceUnavailableError(f"replay: session {self.folder} holds no "
                                         f"{self.modality.value} captures{where}")
        self._next = 0
        self.pacer.reset()
        self.pacer.resume()

    def _group(self, items: list[_Item]) -> list:
        return items

    def _close(self) -> None:
        self.pacer.cancel()
        self._session = None

    def _describe(self) -> DeviceIdentity:
        first = self._items[0]
        first = first[0] if isinstance(first, list) else first
        d = first.capture.device
        return DeviceIdentity(d.kind, d.model, d.serial, d.firmware, self.url)

    @property
    def remaining(self) -> int:
        return len(self._items) - self._next

    def _take(self, timeout: float):
        if self._next >= len(self._items):
            if not self.loop:
                raise ReplayExhaustedError(f"replay: all {len(self._items)} recorded "
                                           f"{self.modality.value} captures of {self.folder} "
                                           "were replayed (add loop=true to start again)")
            self._next = 0
            self.pacer.reset()
        item = self._items[self._next]
        first = item[0] if isinstance(item, list) else item
        self.pacer.wait(first.capture.timestamp, timeout)
        self._next += 1
        return item

    def _read(self, item: _Item) -> bytes:
        try:
            return item.path.read_bytes()
        except OSError as exc:
            raise DeviceUnavailableError(f"replay: cannot read {item.path}: {exc}") from exc


class ReplayScanner(_ReplayDevice, Scanner3D):
    modality = CaptureModality.SCAN_3D

    def _capture(self, timeout: float) -> ScanResult | RetryResult:
        item = self._take(timeout)
        c = item.capture
        return ScanResult(self._read(item), c.device, timestamp=c.timestamp, meta=dict(c.meta),
                          quality=dict(c.quality))


class ReplayContactSensor(_ReplayDevice, ContactSensor):
    """Sequences are the recorded rolls (one per finger and step), frames in index order."""

    modality = CaptureModality.CONTACT_FRAME

    def _group(self, items: list[_Item]) -> list:
        groups: dict[tuple, list[_Item]] = {}
        for it in items:
            if it.capture.frame_index is None:
                raise ProtocolError(f"replay: {it.path} is a multi-page sequence file; replay "
                                    "of multi-page sequences is not supported")
            groups.setdefault((it.capture.position, it.capture.step), []).append(it)
        out = []
        for group in groups.values():
            # the frames in use, one per index (a retaken frame replaces the earlier one)
            by_index: dict[int, _Item] = {}
            for it in group:
                by_index[it.capture.frame_index] = it
            out.append([by_index[i] for i in sorted(by_index)])
        self._frame_cursor = (0, 0)
        return out

    def _frame(self, item: _Item) -> ContactFrame:
        c = item.capture
        return ContactFrame(c.frame_index, data=self._read(item), header=dict(c.meta),
                            timestamp=c.timestamp)

    def _capture_sequence(self, n_frames: int, timeout: float) -> SequenceResult:
        group = self._take(timeout)
        frames = tuple(self._frame(it) for it in group[:n_frames])
        first = group[0].capture
        return SequenceResult(frames, first.device, timestamp=first.timestamp,
                              meta={"recorded_frames": len(group), "position": int(first.position)})

    def _read_frame(self, timeout: float) -> ContactFrame:
        seq, idx = self._frame_cursor
        if seq >= len(self._items):
            if not self.loop:
                raise ReplayExhaustedError(f"replay: every recorded contact frame of "
                                           f"{self.folder} was replayed")
            seq, idx = 0, 0
        item = self._items[seq][idx]
        self.pacer.wait(item.capture.timestamp, timeout)
        idx += 1
        if idx >= len(self._items[seq]):
            seq, idx = seq + 1, 0
        self._frame_cursor = (seq, idx)
        return self._frame(item)


_CONTENT_TYPES = {".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".png": "image/png"}


class ReplayPhoneCamera(_ReplayDevice, PhoneCamera):
    modality = CaptureModality.PHOTO

    def _wait_photo(self, timeout: float) -> PhotoResult:
        item = self._take(timeout)
        c = item.capture
        meta = dict(c.meta)
        filename = str(meta.pop("filename", item.path.name))
        content_type = str(meta.pop("content_type", _CONTENT_TYPES.get(
            item.path.suffix.lower(), "application/octet-stream")))
        return PhotoResult(self._read(item), content_type, filename, c.device,
                           timestamp=c.timestamp, meta=meta)


_CLASSES = {"scanner": ReplayScanner, "contact": ReplayContactSensor, "phone": ReplayPhoneCamera}


def from_url(url: DeviceURL, **kwargs) -> Device:
    opts = url.options(REPLAY_OPTIONS)
    if opts["device"] is None:
        raise DeviceURLError(f"{url.raw}: say which device to replay: add "
                             "device=scanner, device=contact or device=phone")
    if not url.location:
        raise DeviceURLError(f"{url.raw}: no session folder; write replay:///path/to/session "
                             "or replay://relative/path")
    cls = _CLASSES[opts["device"]]
    return cls(url.location, url=url.raw, speed=parse_speed(opts["speed"]), loop=opts["loop"],
               position=opts["position"], verify=opts["verify"], timeout=opts["timeout"],
               **kwargs)
