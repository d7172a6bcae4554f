"""The Capture type: one raw capture (modality, device, payload file, sha256, quality).

Captures are what drivers produce, what sessions list and what the database stores.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path

from core.errors import InputError


class CaptureModality(str, Enum):
    SCAN_3D = "scan-3d"                 # structured-light partial scan (PLY)
    PHOTO = "photo"                     # contactless phone photo (JPEG/PNG)
    CONTACT_FRAME = "contact-frame"     # one FTIR frame of a rolling sequence (PNG)


@dataclass(frozen=True)
class DeviceIdentity:
    """Who made a capture: device kind, model, serial number, firmware, and the adapter URL."""

    kind: str
    model: str = "unknown"
    serial: str = "unknown"
    firmware: str = "unknown"
    url: str = ""

    def to_dict(self) -> dict:
        return {"kind": self.kind, "model": self.model, "serial": self.serial,
                "firmware": self.firmware, "url": self.url}

    @classmethod
    def from_dict(cls, data: dict) -> "DeviceIdentity":
        try:
            return cls(str(data["kind"]), str(data.get("model", "unknown")),
                       str(data.get("serial", "unknown")), str(data.get("firmware", "unknown")),
                       str(data.get("url", "")))
        except (KeyError, TypeError) as exc:
            raise InputError(f"device identity needs at least a 'kind': {data!r}") from exc


@dataclass(frozen=True)
class Capture:
    """One raw capture and its provenance.

    ``path`` is relative to the session folder (or the blob store); ``sha256`` is of the file's
    bytes; ``timestamp`` is timezone-aware UTC; ``quality`` maps figure names to numbers.
    """

    modality: CaptureModality
    step: str
    path: str
    sha256: str
    device: DeviceIdentity
    timestamp: datetime
    quality: dict[str, float] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "modality", CaptureModality(self.modality))
        if len(self.sha256) != 64 or any(c not in "0123456789abcdef" for c in self.sha256):
            raise InputError(f"sha256 must be 64 lowercase hex digits, got {self.sha256!r}")
        if self.timestamp.tzinfo is None:
            raise InputError("capture timestamps must be timezone-aware (UTC)")


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes, read in chunks (memory bounded)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def utc_now() -> datetime:
    return datetime.now(timezone.utc)
