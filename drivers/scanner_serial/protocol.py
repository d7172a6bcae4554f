"""Wire protocol of the serial structured-light scanner: CRC-checked frames and their messages.

Pure functions over bytes (no I/O); the specification is docs/protocols/scanner-serial.md. Every
parser raises only :class:`ProtocolError` (or a subclass) on bad bytes.
"""
from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

from drivers.errors import ProtocolError

MAGIC = b"\xa5\x5a"
#: magic(2) type(1) seq(1) length(u32 LE) header-CRC32(u32 LE)
HEADER = struct.Struct("<2sBBII")
HEADER_SIZE = HEADER.size            # 12
TRAILER_SIZE = 4                     # payload CRC32 (u32 LE)
#: Largest payload a frame may carry (a chunk of up to 1 MiB - 8 plus its 8-byte chunk header).
MAX_PAYLOAD = 1 << 20
CHUNK_HEADER = struct.Struct("<II")  # scan id, chunk index
#: 64 KiB: 0.7 s on a 921600-baud line, so a corrupted chunk costs little to resend, and few
#: enough round trips (92 for a 6 MB scan) that latency does not matter.
DEFAULT_CHUNK_SIZE = 64 * 1024
MAX_CHUNK_SIZE = MAX_PAYLOAD - CHUNK_HEADER.size
PROTOCOL_VERSION = 1


class MsgType(IntEnum):
    """Frame types. A response has the request's type with the top bit set; NAK is 0xFF."""

    IDENTIFY = 0x01
    CONFIGURE = 0x02
    TRIGGER = 0x03
    STATUS = 0x04
    GET_CHUNK = 0x05
    RELEASE = 0x06
    IDENTITY = 0x81
    CONFIGURED = 0x82
    TRIGGERED = 0x83
    STATE = 0x84
    CHUNK = 0x85
    RELEASED = 0x86
    NAK = 0xFF


REQUESTS = frozenset({MsgType.IDENTIFY, MsgType.CONFIGURE, MsgType.TRIGGER, MsgType.STATUS,
                      MsgType.GET_CHUNK, MsgType.RELEASE})


def response_type(request: MsgType) -> MsgType:
    return MsgType(int(request) | 0x80)


class FrameError(ProtocolError):
    """A frame that cannot be decoded (bad header, length beyond the limit, unknown type)."""


class FrameCRCError(FrameError):
    """A frame whose header is sound but whose payload fails its CRC; ``type`` and ``seq`` are
    those of the header (the receiver may ask for a resend of that request)."""

    def __init__(self, message: str, *, type: int, seq: int):  # noqa: A002
        super().__init__(message)
        self.type = type
        self.seq = seq


class NakError(ProtocolError):
    """The device refused a request (NAK); ``code`` says why."""

    def __init__(self, code: str, message: str):
        super().__init__(f"scanner refused the request ({code}): {message}")
        self.code = code


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its type, sequence number (0..255) and payload bytes."""

    type: MsgType
    seq: int
    payload: bytes = b""


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC (the zlib/Ethernet CRC)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def encode_frame(type: MsgType | int, seq: int, payload: bytes = b"") -> bytes:  # noqa: A002
    """The bytes of one frame."""
    if not 0 <= seq <= 255:
        raise ValueError(f"seq must be 0..255, got {seq}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds MAX_PAYLOAD ({MAX_PAYLOAD})")
    head = struct.pack("<2sBBI", MAGIC, int(type), seq, len(payload))
    return b"".join((head, struct.pack("<I", crc32(head)), payload,
                     struct.pack("<I", crc32(payload))))


def _check_header(buf: bytes | bytearray | memoryview) -> tuple[MsgType, int, int]:
    magic, typ, seq, length, hcrc = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise FrameError(f"bad frame start {bytes(magic).hex()} (expected {MAGIC.hex()})")
    if crc32(bytes(buf[:8])) != hcrc:
        raise FrameError("frame header fails its CRC (corrupted bytes on the line)")
    if length > MAX_PAYLOAD:
        raise FrameError(f"frame announces {length} payload bytes, more than the limit "
                         f"{MAX_PAYLOAD}")
    try:
        mtype = MsgType(typ)
    except ValueError:
        raise FrameError(f"unknown frame type 0x{typ:02x}") from None
    return mtype, seq, length


def decode_frame(data: bytes) -> Frame:
    """Decode exactly one frame (no bytes before or after it); raises :class:`ProtocolError`."""
    data = bytes(data)
    if len(data) < HEADER_SIZE + TRAILER_SIZE:
        raise FrameError(f"truncated frame: {len(data)} bytes, a frame has at least "
                         f"{HEADER_SIZE + TRAILER_SIZE}")
    mtype, seq, length = _check_header(data)
    total = HEADER_SIZE + length + TRAILER_SIZE
    if len(data) != total:
        raise FrameError(f"frame length mismatch: header says {total} bytes, got {len(data)}"
                         + (" (truncated)" if len(data) < total else " (trailing bytes)"))
    payload = data[HEADER_SIZE:HEADER_SIZE + length]
    (pcrc,) = struct.unpack_from("<I", data, HEADER_SIZE + length)
    if crc32(payload) != pcrc:
        raise FrameCRCError(f"payload of frame seq {seq} ({mtype.name}) fails its CRC",
                            type=int(mtype), seq=seq)
    return Frame(mtype, seq, payload)


class FrameDecoder:
    """Stream decoder: feed bytes as they arrive, take frames out; resynchronises on garbage.

    :meth:`next` returns the next complete frame, ``None`` when more bytes are needed, or raises
    :class:`ProtocolError` for a bad frame *after* dropping the offending bytes, so that calling
    it again continues with what follows. Bytes before a frame start are skipped (and counted
    in ``skipped``).
    """

    def __init__(self, max_buffer: int = 4 * MAX_PAYLOAD):
        self._buf = bytearray()
        self.skipped = 0
        self.max_buffer = max_buffer

    def reset(self) -> None:
        """Drop everything buffered (after a timeout, before resending a request)."""
        self.skipped += len(self._buf)
        self._buf.clear()

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> None:
        self._buf += data
        if len(self._buf) > self.max_buffer:
            # cannot happen with a sane peer: a frame is at most MAX_PAYLOAD + 16 bytes
            start = self._buf.find(MAGIC, len(self._buf) - self.max_buffer)
            drop = start if start > 0 else len(self._buf) - self.max_buffer
            self.skipped += drop
            del self._buf[:drop]

    def needed(self) -> int:
        """How many more bytes would complete the frame being received (at least 1)."""
        buf = self._buf
        if len(buf) < HEADER_SIZE:
            return HEADER_SIZE - len(buf)
        try:
            _t, _s, length = _check_header(buf)
        except ProtocolError:
            return 1
        return max(1, HEADER_SIZE + length + TRAILER_SIZE - len(buf))

    def next(self) -> Frame | None:
        buf = self._buf
        while True:
            start = buf.find(MAGIC)
            if start < 0:
                keep = 1 if buf[-1:] == MAGIC[:1] else 0
                self.skipped += len(buf) - keep
                del buf[:len(buf) - keep]
                return None
            if start:
                self.skipped += start
                del buf[:start]
            if len(buf) < HEADER_SIZE:
                return None
            try:
                mtype, seq, length = _check_header(buf)
            except ProtocolError:
                # not a frame start after all (or a corrupted header): skip this magic
                self.skipped += 1
                del buf[:1]
                raise
            total = HEADER_SIZE + length + TRAILER_SIZE
            if len(buf) < total:
                return None
            frame_bytes = bytes(buf[:total])
            del buf[:total]
            return decode_frame(frame_bytes)


# ------------------------------------------------------------------------------ messages

def encode_json(obj: dict) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode("utf-8")


def decode_json(payload: bytes, what: str) -> dict:
    """A JSON object payload; raises :class:`ProtocolError` for anything else."""
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError(f"{what}: payload is not UTF-8 JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what}: payload must be a JSON object, got {type(obj).__name__}")
    return obj


def _field(obj: dict, name: str, kind: type | tuple, what: str) -> Any:
    if name not in obj:
        raise ProtocolError(f"{what}: field {name!r} missing")
    value = obj[name]
    if isinstance(value, bool) and kind is not bool and bool not in (
            kind if isinstance(kind, tuple) else (kind,)):
        raise ProtocolError(f"{what}: field {name!r} must be {kind}, got a boolean")
    if not isinstance(value, kind):
        raise ProtocolError(f"{what}: field {name!r} has type {type(value).__name__}")
    return value


@dataclass(frozen=True)
class Identity:
    """IDENTITY: model, serial number, firmware, protocol version, capabilities."""

    model: str
    serial: str
    firmware: str
    protocol: int = PROTOCOL_VERSION
    max_chunk: int = MAX_CHUNK_SIZE

    def encode(self) -> bytes:
        return encode_json({"model": self.model, "serial": self.serial,
                            "firmware": self.firmware, "protocol": self.protocol,
                            "max_chunk": self.max_chunk})

    @classmethod
    def decode(cls, payload: bytes) -> "Identity":
        obj = decode_json(payload, "IDENTITY")
        ident = cls(_field(obj, "model", str, "IDENTITY"), _field(obj, "serial", str, "IDENTITY"),
                    _field(obj, "firmware", str, "IDENTITY"),
                    _field(obj, "protocol", int, "IDENTITY"),
                    _field(obj, "max_chunk", int, "IDENTITY"))
        if not 1 <= ident.max_chunk <= MAX_CHUNK_SIZE:
            raise ProtocolError(f"IDENTITY: max_chunk {ident.max_chunk} out of range")
        return ident


@dataclass(frozen=True)
class Config:
    """CONFIGURE / CONFIGURED: exposure (ms), scan mode, chunk size (bytes)."""

    exposure_ms: float = 8.0
    mode: str = "fine"
    chunk_size: int = DEFAULT_CHUNK_SIZE

    MODES = ("fast", "fine")

    def encode(self) -> bytes:
        return encode_json({"exposure_ms": self.exposure_ms, "mode": self.mode,
                            "chunk_size": self.chunk_size})

    @classmethod
    def decode(cls, payload: bytes, what: str = "CONFIGURE") -> "Config":
        obj = decode_json(payload, what)
        try:
            exposure = float(_field(obj, "exposure_ms", (int, float), what))
        except OverflowError:
            raise ProtocolError(f"{what}: exposure_ms out of range") from None
        cfg = cls(exposure,
                  _field(obj, "mode", str, what), _field(obj, "chunk_size", int, what))
        cfg.check(what)
        return cfg

    def check(self, what: str = "configuration") -> None:
        if not (0.1 <= self.exposure_ms <= 1000.0):
            raise ProtocolError(f"{what}: exposure_ms {self.exposure_ms} out of 0.1..1000")
        if self.mode not in self.MODES:
            raise ProtocolError(f"{what}: mode {self.mode!r} is not one of {self.MODES}")
        if not 256 <= self.chunk_size <= MAX_CHUNK_SIZE:
            raise ProtocolError(f"{what}: chunk_size {self.chunk_size} out of "
                                f"256..{MAX_CHUNK_SIZE}")


SCAN_STATES = ("idle", "scanning", "ready", "retry", "error")


@dataclass(frozen=True)
class Status:
    """STATE: the scanner's state and, when a scan is ready, its size, chunking and sha256."""

    state: str
    scan_id: int = 0
    size: int = 0
    chunk_size: int = 0
    chunks: int = 0
    sha256: str = ""
    points: int = 0
    reason: str = ""
    message: str = ""
    meta: dict = field(default_factory=dict)

    def encode(self) -> bytes:
        return encode_json({"state": self.state, "scan_id": self.scan_id, "size": self.size,
                            "chunk_size": self.chunk_size, "chunks": self.chunks,
                            "sha256": self.sha256, "points": self.points, "reason": self.reason,
                            "message": self.message, "meta": self.meta})

    @classmethod
    def decode(cls, payload: bytes) -> "Status":
        w = "STATE"
        obj = decode_json(payload, w)
        st = cls(_field(obj, "state", str, w), _field(obj, "scan_id", int, w),
                 _field(obj, "size", int, w), _field(obj, "chunk_size", int, w),
                 _field(obj, "chunks", int, w), _field(obj, "sha256", str, w),
                 _field(obj, "points", int, w), _field(obj, "reason", str, w),
                 _field(obj, "message", str, w), _field(obj, "meta", dict, w))
        if st.state not in SCAN_STATES:
            raise ProtocolError(f"STATE: unknown state {st.state!r}")
        if st.state == "ready":
            if not (0 < st.size and 0 < st.chunk_size <= MAX_CHUNK_SIZE):
                raise ProtocolError(f"STATE: ready scan with size {st.size} and chunk size "
                                    f"{st.chunk_size}")
            if st.chunks != -(-st.size // st.chunk_size):
                raise ProtocolError(f"STATE: {st.chunks} chunks do not cover {st.size} bytes "
                                    f"in chunks of {st.chunk_size}")
            if len(st.sha256) != 64 or any(c not in "0123456789abcdef" for c in st.sha256):
                raise ProtocolError("STATE: sha256 must be 64 lowercase hex digits")
        return st


def encode_chunk_request(scan_id: int, index: int) -> bytes:
    return CHUNK_HEADER.pack(scan_id, index)


def decode_chunk_request(payload: bytes) -> tuple[int, int]:
    if len(payload) != CHUNK_HEADER.size:
        raise ProtocolError(f"GET_CHUNK: payload must be {CHUNK_HEADER.size} bytes, got "
                            f"{len(payload)}")
    return CHUNK_HEADER.unpack(payload)


def encode_chunk(scan_id: int, index: int, data: bytes) -> bytes:
    return CHUNK_HEADER.pack(scan_id, index) + data


def decode_chunk(payload: bytes) -> tuple[int, int, bytes]:
    if len(payload) < CHUNK_HEADER.size:
        raise ProtocolError(f"CHUNK: payload of {len(payload)} bytes is shorter than its "
                            f"{CHUNK_HEADER.size}-byte header")
    scan_id, index = CHUNK_HEADER.unpack_from(payload)
    return scan_id, index, bytes(payload[CHUNK_HEADER.size:])


def encode_scan_ref(scan_id: int) -> bytes:
    return encode_json({"scan_id": scan_id})


def decode_scan_ref(payload: bytes, what: str) -> int:
    obj = decode_json(payload, what)
    value = _field(obj, "scan_id", int, what)
    if not 0 <= value < 2 ** 32:
        raise ProtocolError(f"{what}: scan_id {value} out of range")
    return value


def encode_nak(code: str, message: str) -> bytes:
    return encode_json({"code": code, "message": message})


def decode_nak(payload: bytes) -> NakError:
    obj = decode_json(payload, "NAK")
    return NakError(str(_field(obj, "code", str, "NAK")), str(_field(obj, "message", str, "NAK")))
