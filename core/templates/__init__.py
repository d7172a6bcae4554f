"""Finger-minutiae records: ISO/IEC 19794-2:2005 and ANSI/INCITS 378-2004, read and written.

``read_template`` detects the layout; ``write_iso``/``write_ansi`` encode a format-neutral Template.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from core.atomic import atomic_write_bytes
from core.minutia import Minutia
from core.templates.ansi378 import (ANSI_ANGLE_UNIT_DEG, SHORT_HEADER_SIZE,
                                    ansi_angle_to_radians, decode_ansi, radians_to_ansi_angle,
                                    read_ansi, write_ansi)
from core.templates.errors import (EmptyTemplateError, TemplateError, TemplateFormatError,
                                   TemplateValueError, TruncatedTemplateError)
from core.templates.iso19794_2 import (HEADER_SIZE as ISO_HEADER_SIZE, ISO_ANGLE_UNIT_DEG, Decoded,
                                       check_magic, decode_iso, finish, iso_angle_to_radians,
                                       radians_to_iso_angle, read_iso, round_half_up, write_iso)
from core.templates.model import (ExtendedDataBlock, Template, TemplateFormat, View,
                                  impression_type_name, ppcm_to_ppi, ppi_to_ppcm)

__all__ = [
    "ANSI_ANGLE_UNIT_DEG", "ISO_ANGLE_UNIT_DEG", "EmptyTemplateError", "ExtendedDataBlock",
    "Template", "TemplateError",
    "TemplateFormat", "TemplateFormatError", "TemplateValueError", "TruncatedTemplateError",
    "View", "ansi_angle_to_radians", "detect_format", "fit_view", "impression_type_name",
    "iso_angle_to_radians", "ppcm_to_ppi", "ppi_to_ppcm", "radians_to_ansi_angle",
    "radians_to_iso_angle", "read_ansi", "read_iso", "read_template", "save_template",
    "template_from_minutiae", "write_ansi", "write_iso", "write_template",
]

_DECODERS = {
    TemplateFormat.ISO_19794_2_2005: (decode_iso, ISO_HEADER_SIZE),
    TemplateFormat.ANSI_378_2004: (decode_ansi, SHORT_HEADER_SIZE),
}


def _load(source) -> bytes:
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source)
    if isinstance(source, (str, os.PathLike)):
        try:
            return Path(source).read_bytes()
        except OSError as exc:
            raise TemplateError(f"cannot read template file {str(source)!r}: "
                                f"{exc.strerror or exc}") from exc
    raise TemplateError(f"a template is read from bytes or a file path, not "
                        f"{type(source).__name__}")


def _decode_best(data: bytes) -> Decoded:
    """Decode under both layouts and keep the one the bytes fit (see docs/formats/templates.md)."""
    check_magic(data, 8)
    attempts = []
    for order, (fmt, (decode, header_size)) in enumerate(_DECODERS.items()):
        try:
            decoded = decode(data)
        except TemplateError as exc:
            declared = exc.expected if isinstance(exc, TruncatedTemplateError) else 0
            plausible = declared >= header_size
            distance = abs(declared - len(data)) if plausible else 1 << 40
            attempts.append(((2, distance, order), exc))
            continue
        rank = 0 if decoded.end == decoded.declared else 1
        attempts.append(((rank, abs(decoded.declared - len(data)), order), decoded))
    attempts.sort(key=lambda a: a[0])
    best = attempts[0][1]
    if isinstance(best, Exception):
        raise best
    return best


def detect_format(source) -> TemplateFormat:
    """Which layout a record is in (ISO/IEC 19794-2:2005 or ANSI/INCITS 378-2004).

    Raises
    ------
    TemplateError
        If the record fits neither layout.
    """
    return _decode_best(_load(source)).template.format


def read_template(source, *, tolerant: bool = True,
                  format: TemplateFormat | None = None) -> Template:
    """Read a finger-minutiae record, detecting whether it is ISO 19794-2 or ANSI 378.

    Parameters
    ----------
    source : bytes or path
        The record, or the path of a file holding it.
    tolerant : bool
        If True (default), accept a declared length that disagrees with the content, bytes
        after the record (e.g. zero padding), reserved codes and coordinates outside the image,
        and list each in ``Template.warnings``. If False, any of these raises.
    format : TemplateFormat, optional
        Skip detection and read in this layout.

    Returns
    -------
    Template

    Raises
    ------
    TruncatedTemplateError
        The data is shorter than the record needs (its ``expected`` and ``found`` byte counts).
    TemplateFormatError
        Not a version 2.0 finger-minutiae record, or (strict mode) an inconsistent one.
    TemplateError
        The file cannot be read.
    """
    data = _load(source)
    try:
        if not data:
            raise EmptyTemplateError(min(ISO_HEADER_SIZE, SHORT_HEADER_SIZE))
        if format is not None:
            decoded = _DECODERS[TemplateFormat(format)][0](data)
        else:
            decoded = _decode_best(data)
        return finish(decoded, tolerant)
    except TemplateError as exc:
        if isinstance(source, (str, os.PathLike)):  # name the file (``match A B``: which one)
            exc.args = (f"{os.fspath(source)}: {exc.args[0] if exc.args else exc}", *exc.args[1:])
        raise


def write_template(template: Template, format: TemplateFormat | None = None) -> bytes:
    """Encode a template in ``format`` (default: ``template.format``)."""
    fmt = TemplateFormat(format or template.format)
    return write_iso(template) if fmt == TemplateFormat.ISO_19794_2_2005 else write_ansi(template)


def save_template(template: Template, path, format: TemplateFormat | None = None) -> bytes:
    """Encode a template and write it to ``path`` atomically; returns the bytes written."""
    data = write_template(template, format)
    atomic_write_bytes(path, data)
    return data


#: Minutiae one view holds at most (the count is one byte).
MAX_VIEW_MINUTIAE = 255


def fit_view(minutiae: Iterable[Minutia], width: int, height: int) -> list[Minutia]:
    """The minutiae one view of a ``width`` x ``height`` image can hold, for
    :func:`template_from_minutiae`: those on the image (less than one pixel outside counts, it
    is placed on the border), and of more than 255 the 255 of highest quality, in their order
    (ties keep the earlier)."""
    kept = [m for m in minutiae if -1.0 < m.x < width and -1.0 < m.y < height]
    if len(kept) <= MAX_VIEW_MINUTIAE:
        return kept
    best = sorted(range(len(kept)), key=lambda i: (-kept[i].quality, i))[:MAX_VIEW_MINUTIAE]
    return [kept[i] for i in sorted(best)]


def template_from_minutiae(minutiae: Iterable[Minutia], *, width: int, height: int,
                           ppi: float = 500.0, finger_position: int = 0, view_number: int = 0,
                           impression_type: int = 0, finger_quality: int = 0,
                           format: TemplateFormat = TemplateFormat.ISO_19794_2_2005,
                           equipment_id: int = 0, equipment_compliance: int = 0,
                           product_owner: int = 0, product_type: int = 0) -> Template:
    """A one-view template from minutiae found on an image.

    Parameters
    ----------
    minutiae : iterable of Minutia
        Pixel coordinates on the ``width`` x ``height`` image (origin top-left, y down),
        direction per :mod:`core.minutia`. Coordinates are rounded to whole pixels (a minutia
        less than one pixel outside the image is moved onto its border) and directions to the
        angle step of ``format``, so the template equals what reading its record gives back.
    width, height : int
        Image size in pixels.
    ppi : float
        Image resolution in pixels per inch (stored as pixels per cm: 500 -> 197).
    finger_position : int
        ISO finger position code (0 unknown, 1-10).
    view_number, impression_type, finger_quality : int
        View fields (impression 0 = live-scan plain; finger quality 0-100, 0 if not assessed).
    format : TemplateFormat
        Layout the template is meant for (used by :func:`write_template`).
    equipment_id, equipment_compliance, product_owner, product_type : int
        Capture-equipment and (ANSI) CBEFF product identifiers.

    Returns
    -------
    Template

    Raises
    ------
    TemplateValueError
        If the image size or resolution is not positive, a field is out of range or a
        minutia lies outside the image.
    """
    width, height = int(width), int(height)
    if not (0 < width <= 0xFFFF and 0 < height <= 0xFFFF):
        raise TemplateValueError(f"image size {width}x{height} must be 1-65535 pixels each way")
    if not ppi or not 0 < float(ppi) <= 0xFFFF * 2.54:
        raise TemplateValueError(f"resolution {ppi} ppi must be positive")
    if not 0 <= int(finger_quality) <= 100:
        raise TemplateValueError(f"finger quality {finger_quality} must be 0-100")
    if TemplateFormat(format) == TemplateFormat.ISO_19794_2_2005:
        def quantise(d): return iso_angle_to_radians(radians_to_iso_angle(d))
    else:
        def quantise(d): return ansi_angle_to_radians(radians_to_ansi_angle(d))
    placed = []
    for k, m in enumerate(minutiae, 1):
        x, y = float(m.x), float(m.y)
        if not (-1.0 < x < width and -1.0 < y < height):
            raise TemplateValueError(
                f"minutia {k} at ({x:.1f}, {y:.1f}) lies outside the {width}x{height} image")
        x = min(max(round_half_up(x), 0), width - 1)
        y = min(max(round_half_up(y), 0), height - 1)
        placed.append(Minutia(float(x), float(y), quantise(m.direction), m.type, m.quality))
    if len(placed) > MAX_VIEW_MINUTIAE:
        raise TemplateValueError(f"{len(placed)} minutiae: a view holds at most "
                                 f"{MAX_VIEW_MINUTIAE}; keep the {MAX_VIEW_MINUTIAE} of highest "
                                 "quality (fit_view)")
    ppcm = ppi_to_ppcm(ppi)
    view = View(int(finger_position), int(view_number), int(impression_type), int(finger_quality),
                placed)
    template = Template(TemplateFormat(format), width, height, ppcm, ppcm, [view],
                        equipment_compliance=int(equipment_compliance),
                        equipment_id=int(equipment_id), product_owner=int(product_owner),
                        product_type=int(product_type))
    write_template(template)  # validates every field now rather than at export time
    return template
