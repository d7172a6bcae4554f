"""The FTIR contact sensor's USB protocol: vendor requests, the frame header, a stream reassembler.

Pure functions and one stateful parser; no I/O. The wire format is documented in docs/protocols/ftir-usb.md.
"""
from __future__ import annotations

# Frame on the bulk-in endpoint: a 36-byte little-endian header, then ``payload_size`` bytes
# of pixels (row-major, one byte per pixel for PIXEL_GREY8). Two CRC32s (zlib polynomial):
# ``payload_crc`` over the payload, ``header_crc`` over header bytes 0..31. The header CRC lets
# the reassembler reject a false magic inside garbage at once, without waiting for a payload of a
# size read from garbage.
import struct
import zlib
from dataclasses import dataclass, field

from drivers.errors import ProtocolError

__all__ = [
    "MAGIC", "VERSION", "PIXEL_GREY8", "HEADER", "HEADER_SIZE", "MAX_SIDE",
    "REQ_IDENTIFY", "REQ_SET_EXPOSURE", "REQ_GET_EXPOSURE", "REQ_START", "REQ_STOP",
    "REQ_GET_STATUS", "IDENTIFY_STRUCT", "Identity", "encode_identity", "decode_identity",
    "encode_exposure", "decode_exposure", "EXPOSURE_MIN_US", "EXPOSURE_MAX_US",
    "FrameHeader", "Frame", "encode_frame", "decode_header", "decode_frame",
    "Garbage", "CorruptFrame", "DroppedFrames", "SequenceRestart", "Reassembler",
    "ProtocolError",
]

MAGIC = b"FTIR"
VERSION = 1
PIXEL_GREY8 = 1
#: magic, version, pixel format, width, height, reserved, sequence, payload size, timestamp (us),
#: payload CRC32, header CRC32.
HEADER = struct.Struct("<4sBBHHHIIQII")
HEADER_SIZE = HEADER.size  # 36
_CRC_SPAN = HEADER_SIZE - 4
MAX_SIDE = 4096

# Vendor control requests (bmRequestType 0xC0 = vendor, device, IN; 0x40 = vendor, device, OUT).
REQ_IDENTIFY = 0x01       # IN, 32 bytes: IDENTIFY_STRUCT
REQ_SET_EXPOSURE = 0x02   # OUT, 4 bytes: exposure in microseconds, u32 LE
REQ_GET_EXPOSURE = 0x03   # IN, 4 bytes
REQ_START = 0x04          # OUT, no data: start streaming (wValue: 0 = continuous)
REQ_STOP = 0x05           # OUT, no data: stop streaming, flush the endpoint
REQ_GET_STATUS = 0x06     # IN, 4 bytes: bit0 streaming, then u16 next sequence low half

EXPOSURE_MIN_US = 50
EXPOSURE_MAX_US = 100_000

#: protocol version, firmware major, minor, patch, width, height, ppi, frame period (us),
#: model name (16 bytes, NUL padded). 32 bytes.
IDENTIFY_STRUCT = struct.Struct("<BBBBHHHxxI16s")


@dataclass(frozen=True)
class Identity:
    """What the IDENTIFY request answers: protocol and firmware versions, geometry, model."""

    protocol: int
    firmware: str
    width: int
    height: int
    ppi: int
    frame_period_us: int
    model: str


def encode_identity(ident: Identity) -> bytes:
    major, minor, patch = (int(p) for p in ident.firmware.split("."))
    return IDENTIFY_STRUCT.pack(ident.protocol, major, minor, patch, ident.width, ident.height,
                                ident.ppi, ident.frame_period_us, ident.model.encode("ascii")[:16])


def decode_identity(data: bytes) -> Identity:
    """Parse the IDENTIFY answer; a short or inconsistent answer raises :class:`ProtocolError`."""
    data = bytes(data)
    if len(data) != IDENTIFY_STRUCT.size:
        raise ProtocolError(f"IDENTIFY answered {len(data)} bytes, expected {IDENTIFY_STRUCT.size}; "
                            "the device is not an FTIR sensor of this protocol, or its firmware is "
                            "too old")
    proto, major, minor, patch, w, h, ppi, period, model = IDENTIFY_STRUCT.unpack(data)
    if proto != VERSION:
        raise ProtocolError(f"the sensor speaks protocol version {proto}, this driver speaks "
                            f"{VERSION}; update the station software or the sensor firmware")
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE) or ppi == 0:
        raise ProtocolError(f"IDENTIFY gave an impossible geometry {w}x{h} at {ppi} ppi")
    return Identity(proto, f"{major}.{minor}.{patch}", w, h, ppi, period,
                    model.rstrip(b"\0").decode("ascii", "replace"))


def encode_exposure(us: int) -> bytes:
    if not EXPOSURE_MIN_US <= int(us) <= EXPOSURE_MAX_US:
        raise ValueError(f"exposure {us} us is out of range "
                         f"[{EXPOSURE_MIN_US}, {EXPOSURE_MAX_US}] us")
    return struct.pack("<I", int(us))


def decode_exposure(data: bytes) -> int:
    data = bytes(data)
    if len(data) != 4:
        raise ProtocolError(f"exposure answer has {len(data)} bytes, expected 4")
    return struct.unpack("<I", data)[0]


@dataclass(frozen=True)
class FrameHeader:
    """A decoded frame header (``timestamp_us`` is the sensor's clock, microseconds)."""

    sequence: int
    width: int
    height: int
    payload_size: int
    timestamp_us: int
    payload_crc: int
    version: int = VERSION
    pixel_format: int = PIXEL_GREY8


@dataclass(frozen=True, eq=False)
class Frame:
    """A complete frame whose header and payload CRCs both matched."""

    header: FrameHeader
    payload: bytes = field(repr=False)

    @property
    def sequence(self) -> int:
        return self.header.sequence

    def pixels(self):
        """The payload as a (height, width) uint8 numpy array (a read-only view)."""
        import numpy as np
        return np.frombuffer(self.payload, np.uint8).reshape(self.header.height, self.header.width)


def encode_frame(sequence: int, width: int, height: int, payload: bytes, timestamp_us: int, *,
                 crc: int | None = None) -> bytes:
    """Header + payload bytes of one frame; ``crc`` overrides the payload CRC (fault scripts)."""
    payload = bytes(payload)
    pcrc = zlib.crc32(payload) if crc is None else crc & 0xFFFFFFFF
    head = HEADER.pack(MAGIC, VERSION, PIXEL_GREY8, width, height, 0, sequence & 0xFFFFFFFF,
                       len(payload), timestamp_us & 0xFFFFFFFFFFFFFFFF, pcrc, 0)[:_CRC_SPAN]
    return head + struct.pack("<I", zlib.crc32(head)) + payload


def decode_header(data: bytes, *, max_payload: int = MAX_SIDE * MAX_SIDE) -> FrameHeader:
    """Decode and check the first :data:`HEADER_SIZE` bytes of ``data``.

    Raises
    ------
    ProtocolError
        Too short, wrong magic, header CRC mismatch, unknown version or pixel format, impossible
        geometry, or a payload size that does not match the geometry.
    """
    data = bytes(data[:HEADER_SIZE])
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"frame header truncated: {len(data)} of {HEADER_SIZE} bytes")
    magic, ver, fmt, w, h, _res, seq, size, ts, pcrc, hcrc = HEADER.unpack(data)
    if magic != MAGIC:
        raise ProtocolError(f"frame header has magic {magic!r}, expected {MAGIC!r}")
    if zlib.crc32(data[:_CRC_SPAN]) != hcrc:
        raise ProtocolError("frame header CRC mismatch (corrupted header)")
    if ver != VERSION:
        raise ProtocolError(f"frame header version {ver}, this driver reads version {VERSION}")
    if fmt != PIXEL_GREY8:
        raise ProtocolError(f"unknown pixel format {fmt} (only 8-bit grey, format 1, is known)")
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
        raise ProtocolError(f"impossible frame geometry {w}x{h}")
    if size != w * h or size > max_payload:
        raise ProtocolError(f"payload size {size} does not fit a {w}x{h} 8-bit frame "
                            f"(limit {max_payload})")
    return FrameHeader(seq, w, h, size, ts, pcrc, ver, fmt)


def decode_frame(data: bytes, *, max_payload: int = MAX_SIDE * MAX_SIDE) -> Frame:
    """Decode exactly one complete frame (header and payload, nothing after it)."""
    data = bytes(data)
    header = decode_header(data, max_payload=max_payload)
    payload = data[HEADER_SIZE:]
    if len(payload) != header.payload_size:
        raise ProtocolError(f"frame {header.sequence}: payload has {len(payload)} bytes, the "
                            f"header announces {header.payload_size}")
    if zlib.crc32(payload) != header.payload_crc:
        raise ProtocolError(f"frame {header.sequence}: payload CRC mismatch (corrupted pixels)")
    return Frame(header, payload)


# Events the reassembler reports besides frames.
@dataclass(frozen=True)
class Garbage:
    """``size`` bytes skipped while looking for a frame's magic."""

    size: int


@dataclass(frozen=True)
class CorruptFrame:
    """A header that looked valid but whose frame could not be used (``reason`` says why)."""

    sequence: int
    reason: str


@dataclass(frozen=True)
class DroppedFrames:
    """A gap in the sequence numbers: ``count`` frames after ``after`` never arrived intact."""

    after: int
    count: int


@dataclass(frozen=True)
class SequenceRestart:
    """The sequence went backwards (the sensor was reset): ``previous`` then ``sequence``."""

    previous: int
    sequence: int


Event = Frame | Garbage | CorruptFrame | DroppedFrames | SequenceRestart


@dataclass
class ReassemblerStats:
    frames: int = 0
    garbage_bytes: int = 0
    corrupt: int = 0
    dropped: int = 0
    restarts: int = 0


@dataclass
class Reassembler:
    """Turns bulk-in chunks (any split) into frames, resynchronising on the magic after garbage.

    ``feed(chunk)`` returns the events completed by that chunk, in stream order. A frame is only
    returned when both CRCs match. A header whose payload CRC fails is reported as a
    :class:`CorruptFrame` and the search restarts one byte after its magic, so a truncated
    transfer costs only the truncated frame: the next frame, which began inside what the
    truncated header announced as its payload, is found. Sequence gaps (frames never seen, or
    seen corrupt) are reported as :class:`DroppedFrames` before the frame that reveals them.

    Memory is bounded by one frame plus one chunk: without a magic, only the last 3 bytes are kept.
    """

    max_payload: int = MAX_SIDE * MAX_SIDE
    expected_size: tuple[int, int] | None = None  # (width, height) the sensor announced
    last_sequence: int | None = None
    stats: ReassemblerStats = field(default_factory=ReassemblerStats)

    def __post_init__(self) -> None:
        self._buf = bytearray()
        self._scanned = 0

    def reset(self) -> None:
        """Forget buffered bytes and the sequence (after a stop, a reset or a replug)."""
        self._buf.clear()
        self._scanned = 0
        self.last_sequence = None

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, chunk) -> list[Event]:
        self._buf += chunk
        events: list[Event] = []
        buf = self._buf
        pos = 0
        skipped = 0
        while True:
            at = buf.find(MAGIC, pos)
            if at < 0:
                keep = max(pos, len(buf) - (len(MAGIC) - 1))
                skipped += keep - pos
                pos = keep
                break
            skipped += at - pos
            pos = at
            if len(buf) - pos < HEADER_SIZE:
                break
            try:
                header = decode_header(buf[pos:pos + HEADER_SIZE], max_payload=self.max_payload)
            except ProtocolError:
                pos += 1
                skipped += 1
                continue
            end = pos + HEADER_SIZE + header.payload_size
            if len(buf) < end:
                nxt = self._header_inside(pos + HEADER_SIZE, len(buf))
                if nxt is None:
                    break
                # another valid header inside the announced payload: this transfer was truncated
                events.append(CorruptFrame(header.sequence, "truncated transfer"))
                self.stats.corrupt += 1
                pos = nxt
                continue
            if skipped:
                events.append(Garbage(skipped))
                self.stats.garbage_bytes += skipped
                skipped = 0
            payload = bytes(buf[pos + HEADER_SIZE:end])
            if zlib.crc32(payload) != header.payload_crc:
                events.append(CorruptFrame(header.sequence, "payload CRC mismatch"))
                self.stats.corrupt += 1
                pos += 1
                continue
            if self.expected_size is not None and (header.width, header.height) != self.expected_size:
                events.append(CorruptFrame(header.sequence,
                                           f"frame is {header.width}x{header.height}, the sensor "
                                           f"announced {self.expected_size[0]}x{self.expected_size[1]}"))
                self.stats.corrupt += 1
                pos = end
                continue
            self._sequence(header.sequence, events)
            events.append(Frame(header, payload))
            self.stats.frames += 1
            pos = end
        if skipped:
            events.append(Garbage(skipped))
            self.stats.garbage_bytes += skipped
        del buf[:pos]
        self._scanned = max(0, self._scanned - pos)
        return events

    def _header_inside(self, start: int, stop: int) -> int | None:
        """Offset of a valid header in ``buf[start:stop]`` (each byte is examined once)."""
        buf = self._buf
        at = max(start, self._scanned)
        while True:
            at = buf.find(MAGIC, at, stop)
            if at < 0 or stop - at < HEADER_SIZE:
                self._scanned = max(start, stop - HEADER_SIZE + 1) if at < 0 else at
                return None
            try:
                decode_header(buf[at:at + HEADER_SIZE], max_payload=self.max_payload)
            except ProtocolError:
                at += 1
                continue
            self._scanned = 0
            return at

    def _sequence(self, seq: int, events: list) -> None:
        last = self.last_sequence
        self.last_sequence = seq
        if last is None:
            return
        gap = (seq - last - 1) & 0xFFFFFFFF
        if gap == 0:
            return
        if gap >= 1 << 31:  # went backwards (or repeated): the sensor restarted its count
            events.append(SequenceRestart(last, seq))
            self.stats.restarts += 1
        else:
            events.append(DroppedFrames(last, gap))
            self.stats.dropped += gap
