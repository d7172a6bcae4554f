"""ANSI/INCITS 378-2004 finger-minutiae records: reader and writer.

The views are laid out as in ISO/IEC 19794-2:2005 except for the angle unit (2 degrees, 0-179).
"""
from __future__ import annotations

import math
import struct

from core.minutia import TWO_PI
from core.templates.errors import TemplateFormatError, TruncatedTemplateError
from core.templates.iso19794_2 import (MAGIC, VERSION, Cursor, Decoded, check_lengths, check_magic,
                                       check_range, decode_views, encode_header_fields,
                                       encode_views, finish, round_half_up)
from core.templates.model import Template, TemplateFormat

#: Header size with the 2-byte record length (records up to 65535 bytes).
SHORT_HEADER_SIZE = 26
#: Header size with the 0x0000 escape and a 4-byte record length (larger records).
LONG_HEADER_SIZE = 30
#: One ANSI angle unit in degrees.
ANSI_ANGLE_UNIT_DEG = 2.0


def ansi_angle_to_radians(code: int) -> float:
    """Direction in radians (core.minutia convention) of an ANSI angle byte (units of 2 deg)."""
    return (int(code) * TWO_PI / 180.0) % TWO_PI


def radians_to_ansi_angle(direction: float) -> int:
    """ANSI angle byte (0-179, units of 2 degrees) nearest to a direction in radians."""
    return round_half_up(math.degrees(float(direction) % TWO_PI) / 2.0) % 180


def _angle_from_code(code: int) -> tuple[float, str | None]:
    problem = None
    if code > 179:
        problem = f"angle code {code} is above 179 (2-degree units; read modulo 360 degrees)"
    return ansi_angle_to_radians(code), problem


def decode_ansi(data: bytes) -> Decoded:
    """Decode an ANSI/INCITS 378-2004 record without deciding on strictness.

    Raises
    ------
    TruncatedTemplateError, TemplateFormatError
    """
    data = bytes(data)
    check_magic(data, 10)
    cur = Cursor(data, 8)
    declared = cur.u16("the record length")
    header_size = SHORT_HEADER_SIZE
    if declared == 0:
        declared = cur.u32("the 4-byte record length")
        header_size = LONG_HEADER_SIZE
    if declared < header_size:
        raise TemplateFormatError(
            f"the ANSI/INCITS 378 header declares a record of {declared} bytes, shorter than its "
            f"own {header_size}-byte header")
    if declared > len(data):
        raise TruncatedTemplateError(declared, len(data), "the record declared in its header")
    product_owner = cur.u16("the CBEFF product owner")
    product_type = cur.u16("the CBEFF product type")
    equipment = cur.u16("the capture equipment")
    width, height = cur.u16("the image width"), cur.u16("the image height")
    x_res, y_res = cur.u16("the x resolution"), cur.u16("the y resolution")
    n_views = cur.u8("the number of views")
    reserved = cur.u8("the reserved byte")
    issues = []
    if reserved:
        issues.append(f"the reserved header byte is 0x{reserved:02x}, not 0")
    if header_size == LONG_HEADER_SIZE and declared <= 0xFFFF:
        issues.append(f"the 4-byte length form is used for a record of {declared} bytes "
                      "(the 2-byte form is required up to 65535)")
    views = decode_views(cur, n_views, _angle_from_code, width, height, issues)
    check_lengths(declared, cur.pos, data, issues)
    template = Template(TemplateFormat.ANSI_378_2004, width, height, x_res, y_res, views,
                        VERSION[:3].decode("ascii"), equipment >> 12, equipment & 0x0FFF,
                        product_owner, product_type)
    return Decoded(template, declared, cur.pos, issues)


def read_ansi(data: bytes, *, tolerant: bool = True) -> Template:
    """Read bytes as an ANSI/INCITS 378-2004 record (no format detection).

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
    return finish(decode_ansi(data), tolerant)


def write_ansi(template: Template) -> bytes:
    """Encode a template as an ANSI/INCITS 378-2004 record.

    The 2-byte record length is used up to 65535 bytes, else 0x0000 and a 4-byte length. A
    template read from ISO/IEC 19794-2 is converted: its directions are re-quantised to 2-degree
    steps and its CBEFF product identifier is written as stored (0 unless set).

    Parameters
    ----------
    template : Template

    Returns
    -------
    bytes

    Raises
    ------
    TemplateValueError
        If a field does not fit the format.
    """
    product = struct.pack(">HH",
                          check_range(template.product_owner, 0, 0xFFFF, "CBEFF product owner"),
                          check_range(template.product_type, 0, 0xFFFF, "CBEFF product type"))
    body = (product
            + encode_header_fields(template) + encode_views(template.views, radians_to_ansi_angle))
    total = 10 + len(body)
    if total <= 0xFFFF:
        return MAGIC + VERSION + struct.pack(">H", total) + body
    total += 4
    check_range(total, LONG_HEADER_SIZE, 0xFFFFFFFF, "record length")
    return MAGIC + VERSION + struct.pack(">HI", 0, total) + body
