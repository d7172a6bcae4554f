"""Tiny in-process devices for the station's protocol and controller tests: payloads that the
session writer accepts (PLY, JPEG, PNG signatures), distinct per capture, no transport."""
from __future__ import annotations

import itertools
import threading
from datetime import datetime, timedelta, timezone

from core.capture import DeviceIdentity
from core.session import SessionWriter
from drivers.base import (ContactFrame, ContactSensor, PhoneCamera, PhotoResult, RetryReason,
                          RetryResult, Scanner3D, ScanResult, SequenceResult)

T0 = datetime(2026, 3, 1, 9, 0, 0, tzinfo=timezone.utc)
_counter = itertools.count(1)
_lock = threading.Lock()


def tick() -> datetime:
    with _lock:
        return T0 + timedelta(seconds=next(_counter))


def ply(tag: int) -> bytes:
    return (b"ply\nformat ascii 1.0\ncomment %d\nelement vertex 1\nproperty float x\n"
            b"property float y\nproperty float z\nend_header\n0 0 0\n" % tag)


def jpeg(tag: int) -> bytes:
    return b"\xff\xd8\xff\xe0" + b"fake jpeg %d" % tag


def png(tag: int) -> bytes:
    return b"\x89PNG\r\n\x1a\n" + b"fake png %d" % tag


def writer(folder, **kwargs) -> SessionWriter:
    defaults = dict(session_id="s-1", station_id="test", software_version="test",
                    operator="op", subject_pseudonym="P-1")
    if kwargs.get("resume"):
        defaults = {}
    defaults.update(kwargs)
    return SessionWriter(folder, clock=tick, **defaults)


class FakeScanner(Scanner3D):
    def __init__(self, retries_first: int = 0):
        super().__init__("fake://scanner")
        self.retry_next = retries_first

    def _open(self):
        pass

    def _close(self):
        pass

    def _describe(self):
        return DeviceIdentity("scanner", "FAKE", "S1", "1", self.url)

    def _capture(self, timeout):
        if self.retry_next:
            self.retry_next -= 1
            return RetryResult(RetryReason.OFF_CENTRE, "move the finger to the middle")
        n = next(_counter)
        return ScanResult(ply(n), self._describe(), timestamp=tick(), quality={"points": 1.0})


class FakePhone(PhoneCamera):
    def __init__(self):
        super().__init__("fake://phone")

    def _open(self):
        pass

    def _close(self):
        pass

    def _describe(self):
        return DeviceIdentity("phone", "FAKE", "P1", "1", self.url)

    def _wait_photo(self, timeout):
        n = next(_counter)
        return PhotoResult(jpeg(n), "image/jpeg", f"{n}.jpg", self._describe(), timestamp=tick())


class FakeContact(ContactSensor):
    def __init__(self):
        super().__init__("fake://contact")

    def _open(self):
        pass

    def _close(self):
        pass

    def _describe(self):
        return DeviceIdentity("ftir", "FAKE", "F1", "1", self.url)

    def _capture_sequence(self, n_frames, timeout):
        base = next(_counter) * 1000
        frames = tuple(ContactFrame(i, data=png(base + i), timestamp=tick())
                       for i in range(n_frames))
        return SequenceResult(frames, self._describe(), timestamp=tick())

    def _read_frame(self, timeout):
        return ContactFrame(0, data=png(next(_counter)))
