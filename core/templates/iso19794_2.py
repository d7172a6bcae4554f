"""ISO/IEC 19794-2:2005 finger-minutiae records, and the view codec ANSI/INCITS 378-2004 shares.

Layout, conversions and the tolerant/strict rules are described in docs/formats/templates.md.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Callable

from core.minutia import TWO_PI, Minutia, MinutiaType
from core.templates.errors import TemplateFormatError, TemplateValueError, TruncatedTemplateError
from core.templates.model import ExtendedDataBlock, Template, TemplateFormat, View

MAGIC = b"FMR\x00"
VERSION = b" 20\x00"
HEADER_SIZE = 24
MINUTIA_SIZE = 6
#: One ISO angle unit in degrees (1 byte, 256 steps per turn).
ISO_ANGLE_UNIT_DEG = 360.0 / 256.0

#: Two-bit minutia type codes of both layouts (the values of :class:`MinutiaType`).
_TYPE_FROM_CODE = {0: MinutiaType.OTHER, 1: MinutiaType.ENDING, 2: MinutiaType.BIFURCATION}


def round_half_up(value: float) -> int:
    """Round half up (not to even), so that encoding is a plain nearest-step quantisation."""
    return int(math.floor(value + 0.5))


def iso_angle_to_radians(code: int) -> float:
    """Direction in radians (core.minutia convention) of an ISO angle byte (360/256 deg units)."""
    return (int(code) % 256) * TWO_PI / 256.0


def radians_to_iso_angle(direction: float) -> int:
    """ISO angle byte (0-255, units of 360/256 degrees) nearest to a direction in radians."""
    return round_half_up(float(direction) % TWO_PI * 256.0 / TWO_PI) % 256


@dataclass
class Decoded:
    """A record decoded without judgement: the strict/tolerant decision is made afterwards.

    Attributes
    ----------
    template : Template
        The decoded record (its ``warnings`` still empty).
    declared : int
        Length the header declares, in bytes.
    end : int
        Offset where the content (last view's extended data) ends.
    issues : list of str
        Problems a strict read rejects and a tolerant read records as warnings.
    """

    template: Template
    declared: int
    end: int
    issues: list[str] = field(default_factory=list)


class Cursor:
    """Reads big-endian fields from a buffer; running past the end raises TruncatedTemplateError."""

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    def take(self, n: int, what: str) -> bytes:
        end = self.pos + n
        if end > len(self.data):
            raise TruncatedTemplateError(end, len(self.data), what)
        chunk = self.data[self.pos:end]
        self.pos = end
        return chunk

    def u8(self, what: str) -> int:
        return self.take(1, what)[0]

    def u16(self, what: str) -> int:
        return int.from_bytes(self.take(2, what), "big")

    def u32(self, what: str) -> int:
        return int.from_bytes(self.take(4, what), "big")


def check_magic(data: bytes, min_header: int) -> None:
    """Check the ``FMR\\0`` magic and the `` 20\\0`` version shared by both layouts.

    Raises
    ------
    TruncatedTemplateError
        If the data is a prefix of a valid header, too short to read.
    TemplateFormatError
        If the magic or version is wrong.
    """
    head = bytes(data[:8])
    if head[:4] != MAGIC[:len(head[:4])]:
        raise TemplateFormatError(
            f"not a finger-minutiae record: it starts with {head[:4]!r}, not b'FMR\\x00' "
            "(ISO/IEC 19794-2 and ANSI/INCITS 378 records begin with 'FMR')")
    if len(head) >= 8 and head[4:8] != VERSION:
        raise TemplateFormatError(
            f"finger-minutiae record version {head[4:8]!r} is not supported; only version 2.0 "
            "(b' 20\\x00': ISO/IEC 19794-2:2005 and ANSI/INCITS 378-2004) can be read")
    if len(data) < min_header:
        raise TruncatedTemplateError(min_header, len(data), "the record header")


def decode_views(cur: Cursor, n_views: int,
                 angle_from_code: Callable[[int], tuple[float, str | None]],
                 width: int, height: int, issues: list[str]) -> list[View]:
    """Decode ``n_views`` finger views at the cursor (the part both layouts share).

    Parameters
    ----------
    cur : Cursor
        Positioned on the first view.
    n_views : int
        Number of views the header declares.
    angle_from_code : callable
        Maps the stored angle byte to (radians, issue or None).
    width, height : int
        Image size from the header, to check the coordinates against.
    issues : list of str
        Appended with problems a strict read rejects.

    Returns
    -------
    list of View
    """
    views = []
    for i in range(1, n_views + 1):
        finger_position = cur.u8(f"the finger position of view {i}")
        packed = cur.u8(f"the view number of view {i}")
        finger_quality = cur.u8(f"the finger quality of view {i}")
        count = cur.u8(f"the minutiae count of view {i}")
        raw = cur.take(MINUTIA_SIZE * count, f"the {count} minutiae of view {i}")
        if finger_position > 10:
            issues.append(f"view {i}: finger position code {finger_position} is not 0-10")
        if finger_quality > 100:
            issues.append(f"view {i}: finger quality {finger_quality} is above 100")
        minutiae = []
        reserved_types = reserved_bits = bad_quality = outside = 0
        angle_issue = None
        max_x = max_y = 0
        for k in range(count):
            b = raw[MINUTIA_SIZE * k:MINUTIA_SIZE * (k + 1)]
            type_code = b[0] >> 6
            x = ((b[0] & 0x3F) << 8) | b[1]
            reserved_bits += (b[2] >> 6) != 0
            y = ((b[2] & 0x3F) << 8) | b[3]
            direction, problem = angle_from_code(b[4])
            angle_issue = angle_issue or problem
            quality = b[5]
            if type_code not in _TYPE_FROM_CODE:
                reserved_types += 1
            bad_quality += quality > 100
            if x >= width or y >= height:
                outside += 1
            max_x, max_y = max(max_x, x), max(max_y, y)
            minutiae.append(Minutia(float(x), float(y), direction,
                                    _TYPE_FROM_CODE.get(type_code, MinutiaType.OTHER), quality))
        if reserved_types:
            issues.append(f"view {i}: {reserved_types} minutiae have the reserved type code 11 "
                          "(read as 'other')")
        if reserved_bits:
            issues.append(f"view {i}: {reserved_bits} minutiae have non-zero reserved bits "
                          "above the y coordinate (ignored)")
        if bad_quality:
            issues.append(f"view {i}: {bad_quality} minutiae have a quality above 100 "
                          "(read as 100)")
        if angle_issue:
            issues.append(f"view {i}: {angle_issue}")
        if outside:
            issues.append(f"view {i}: {outside} of {count} minutiae lie outside the "
                          f"{width}x{height} image the header declares (largest x {max_x}, "
                          f"largest y {max_y})")
        ext_len = cur.u16(f"the extended-data length of view {i}")
        ext = cur.take(ext_len, f"the {ext_len} bytes of extended data of view {i}")
        blocks, trailer = _decode_extended(ext, i, issues)
        views.append(View(finger_position, packed >> 4, packed & 0x0F, finger_quality, minutiae,
                          blocks, trailer))
    return views


def _decode_extended(ext: bytes, view: int,
                     issues: list[str]) -> tuple[list[ExtendedDataBlock], bytes]:
    """Split an extended-data area into blocks (type 2 bytes, length 2 bytes incl. header, data)."""
    blocks = []
    pos = 0
    while pos < len(ext):
        if len(ext) - pos < 4:
            issues.append(f"view {view}: the extended data ends with {len(ext) - pos} bytes "
                          "that do not form a block (kept raw)")
            return blocks, bytes(ext[pos:])
        type_code, length = struct.unpack_from(">HH", ext, pos)
        if length < 4 or pos + length > len(ext):
            issues.append(f"view {view}: extended-data block type 0x{type_code:04x} declares "
                          f"{length} bytes, but {len(ext) - pos} remain in the area (kept raw)")
            return blocks, bytes(ext[pos:])
        blocks.append(ExtendedDataBlock(type_code, bytes(ext[pos + 4:pos + length])))
        pos += length
    return blocks, b""


def check_lengths(declared: int, end: int, data: bytes, issues: list[str]) -> None:
    """Record disagreements between declared length, content end and data size as issues."""
    if end > declared:
        issues.append(f"the header declares {declared} bytes but the record content ends at "
                      f"byte {end} ({end - declared} beyond the declared length)")
    elif end < declared:
        issues.append(f"the header declares {declared} bytes but the record content ends at "
                      f"byte {end} ({declared - end} unused bytes inside the declared length)")
    tail = data[max(end, declared):]
    if tail:
        kind = "all zero" if not any(tail) else "not all zero"
        issues.append(f"{len(tail)} bytes follow the record ({kind}; ignored)")


def finish(decoded: Decoded, tolerant: bool) -> Template:
    """Turn a :class:`Decoded` into the Template a strict or tolerant read returns.

    Raises
    ------
    TemplateFormatError
        In strict mode, if the record has any issue.
    """
    template = decoded.template
    if decoded.issues and not tolerant:
        more = f" (and {len(decoded.issues) - 1} more)" if len(decoded.issues) > 1 else ""
        raise TemplateFormatError(
            f"{template.format.value} record rejected in strict mode: {decoded.issues[0]}{more}; "
            "a tolerant read (the default, without strict checking) accepts it with warnings")
    template.warnings = list(decoded.issues)
    return template


def decode_iso(data: bytes) -> Decoded:
    """Decode an ISO/IEC 19794-2:2005 record without deciding on strictness.

    Raises
    ------
    TruncatedTemplateError, TemplateFormatError
    """
    data = bytes(data)
    check_magic(data, 12)
    cur = Cursor(data, 8)
    declared = cur.u32("the record length")
    if declared < HEADER_SIZE:
        raise TemplateFormatError(
            f"the ISO/IEC 19794-2 header declares a record of {declared} bytes, shorter than its "
            f"own {HEADER_SIZE}-byte header")
    if declared > len(data):
        raise TruncatedTemplateError(declared, len(data), "the record declared in its header")
    equipment = cur.u16("the capture equipment")
    width, height = cur.u16("the image width"), cur.u16("the image height")
    x_res, y_res = cur.u16("the x resolution"), cur.u16("the y resolution")
    n_views = cur.u8("the number of views")
    reserved = cur.u8("the reserved byte")
    issues = []
    if reserved:
        issues.append(f"the reserved header byte is 0x{reserved:02x}, not 0")
    views = decode_views(cur, n_views, lambda code: (iso_angle_to_radians(code), None),
                         width, height, issues)
    check_lengths(declared, cur.pos, data, issues)
    template = Template(TemplateFormat.ISO_19794_2_2005, width, height, x_res, y_res, views,
                        VERSION[:3].decode("ascii"), equipment >> 12, equipment & 0x0FFF)
    return Decoded(template, declared, cur.pos, issues)


def read_iso(data: bytes, *, tolerant: bool = True) -> Template:
    """Read bytes as an ISO/IEC 19794-2:2005 record (no format detection).

    Parameters
    ----------
    data : bytes
        The record.
    tolerant : bool
        Accept length disagreements, trailing bytes and reserved values, with warnings.

    Returns
    -------
    Template
    """
    return finish(decode_iso(data), tolerant)


def check_range(value: int, low: int, high: int, what: str) -> int:
    """``value`` as int if ``low <= value <= high``, else TemplateValueError naming ``what``."""
    value = int(value)
    if not low <= value <= high:
        raise TemplateValueError(f"{what} is {value}; the format stores {low}-{high}")
    return value


def encode_header_fields(template: Template) -> bytes:
    """Capture equipment, image size, resolution, number of views and reserved byte (12 bytes)."""
    compliance = check_range(template.equipment_compliance, 0, 15, "equipment compliance")
    equipment = check_range(template.equipment_id, 0, 0x0FFF, "capture equipment id")
    return struct.pack(
        ">HHHHHBB", (compliance << 12) | equipment,
        check_range(template.width, 0, 0xFFFF, "image width"),
        check_range(template.height, 0, 0xFFFF, "image height"),
        check_range(template.x_resolution, 0, 0xFFFF, "x resolution (pixels/cm)"),
        check_range(template.y_resolution, 0, 0xFFFF, "y resolution (pixels/cm)"),
        check_range(len(template.views), 0, 255, "number of views"), 0)


def encode_views(views: list[View], angle_to_code: Callable[[float], int]) -> bytes:
    """Encode finger views (the part both layouts share).

    Coordinates are rounded to the nearest pixel; directions to the nearest angle step.

    Raises
    ------
    TemplateValueError
        If a field does not fit the format.
    """
    out = bytearray()
    for i, view in enumerate(views, 1):
        out += bytes([
            check_range(view.finger_position, 0, 255, f"view {i}: finger position"),
            (check_range(view.view_number, 0, 15, f"view {i}: view number") << 4)
            | check_range(view.impression_type, 0, 15, f"view {i}: impression type"),
            check_range(view.finger_quality, 0, 255, f"view {i}: finger quality"),
            check_range(len(view.minutiae), 0, 255, f"view {i}: number of minutiae"),
        ])
        for k, m in enumerate(view.minutiae, 1):
            if not (math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.direction)):
                raise TemplateValueError(f"view {i}, minutia {k}: coordinates or direction are not "
                                         f"finite ({m.x}, {m.y}, {m.direction})")
            x = check_range(round_half_up(m.x), 0, 0x3FFF, f"view {i}, minutia {k}: x")
            y = check_range(round_half_up(m.y), 0, 0x3FFF, f"view {i}, minutia {k}: y")
            out += bytes([(int(m.type) << 6) | (x >> 8), x & 0xFF, y >> 8, y & 0xFF,
                          angle_to_code(m.direction), int(m.quality)])
        ext = bytearray()
        for block in view.extended_blocks:
            check_range(block.type_code, 0, 0xFFFF, f"view {i}: extended-data type code")
            length = check_range(len(block.data) + 4, 4, 0xFFFF,
                                  f"view {i}: extended-data block length")
            ext += struct.pack(">HH", block.type_code, length) + block.data
        ext += view.extended_trailer
        out += struct.pack(">H", check_range(len(ext), 0, 0xFFFF,
                                              f"view {i}: extended-data length")) + ext
    return bytes(out)


def write_iso(template: Template) -> bytes:
    """Encode a template as an ISO/IEC 19794-2:2005 record.

    A template read from ANSI/INCITS 378 is converted: its directions are re-quantised to
    360/256 degree steps and its CBEFF product identifier is dropped.

    Parameters
    ----------
    template : Template

    Returns
    -------
    bytes
        The record; its length field equals its size.

    Raises
    ------
    TemplateValueError
        If a field does not fit the format (e.g. more than 255 minutiae in a view).
    """
    body = encode_header_fields(template) + encode_views(template.views, radians_to_iso_angle)
    total = 12 + len(body)
    check_range(total, HEADER_SIZE, 0xFFFFFFFF, "record length")
    return MAGIC + VERSION + struct.pack(">I", total) + body
