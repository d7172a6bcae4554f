"""Format-neutral finger-minutiae record: a Template with its header fields and finger views.

ISO/IEC 19794-2:2005 and ANSI/INCITS 378-2004 records both read into, and write from, this model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from core.finger import FingerPosition
from core.minutia import Minutia

CM_PER_INCH = 2.54

#: Names of the impression-type codes (4 bits) both standards define.
IMPRESSION_TYPES = {
    0: "live-scan plain",
    1: "live-scan rolled",
    2: "non-live-scan plain",
    3: "non-live-scan rolled",
    8: "swipe",
}

#: Names of the extended-data type codes ISO/IEC 19794-2:2005 defines (0x0100-0xFFFF: vendor).
EXTENDED_DATA_TYPES = {
    0x0000: "reserved",
    0x0001: "ridge count data",
    0x0002: "core and delta data",
    0x0003: "zonal quality data",
}


class TemplateFormat(str, Enum):
    """The record layouts this package reads and writes."""

    ISO_19794_2_2005 = "ISO/IEC 19794-2:2005"
    ANSI_378_2004 = "ANSI/INCITS 378-2004"


def ppi_to_ppcm(ppi: float) -> int:
    """Resolution in pixels per centimetre, rounded to the integer both formats store.

    Parameters
    ----------
    ppi : float
        Resolution in pixels per inch (e.g. 500).

    Returns
    -------
    int
        Pixels per centimetre (500 ppi -> 197).
    """
    return int(math.floor(float(ppi) / CM_PER_INCH + 0.5))


def ppcm_to_ppi(ppcm: float) -> float:
    """Resolution in pixels per inch from pixels per centimetre (197 -> 500.38)."""
    return float(ppcm) * CM_PER_INCH


def impression_type_name(code: int) -> str:
    """Human-readable name of an impression-type code (``"reserved code N"`` if unknown)."""
    return IMPRESSION_TYPES.get(int(code), f"reserved code {int(code)}")


@dataclass(frozen=True)
class ExtendedDataBlock:
    """One extended-data block of a view, kept as raw bytes.

    Attributes
    ----------
    type_code : int
        The 2-byte type code (1 ridge counts, 2 cores and deltas, 3 zonal quality, 0x0100 and up
        vendor-defined).
    data : bytes
        The block's data, without its 4-byte type/length header.
    """

    type_code: int
    data: bytes = b""

    @property
    def kind(self) -> str:
        """Name of the block type (``"vendor-defined"`` for 0x0100 and above)."""
        if self.type_code >= 0x0100:
            return "vendor-defined"
        return EXTENDED_DATA_TYPES.get(self.type_code, "reserved")


@dataclass
class View:
    """One finger view of a record.

    Attributes
    ----------
    finger_position : int
        ISO/IEC 19794-2 finger position code (0 unknown, 1 right thumb ... 10 left little).
    view_number : int
        View number (4 bits, 0-15) for several views of the same finger.
    impression_type : int
        Impression type code (4 bits; see :data:`IMPRESSION_TYPES`).
    finger_quality : int
        Finger quality 0-100 as stored.
    minutiae : list of Minutia
        Minutiae in pixels of the image the header describes; direction in the convention of
        :mod:`core.minutia` (radians counter-clockwise from +x as displayed).
    extended_blocks : list of ExtendedDataBlock
        Extended-data blocks, raw, in file order.
    extended_trailer : bytes
        Bytes of the extended-data area that did not form a whole block (only in records a
        tolerant read accepted); written back verbatim after the blocks.
    """

    finger_position: int = 0
    view_number: int = 0
    impression_type: int = 0
    finger_quality: int = 0
    minutiae: list[Minutia] = field(default_factory=list)
    extended_blocks: list[ExtendedDataBlock] = field(default_factory=list)
    extended_trailer: bytes = b""

    @property
    def finger(self) -> FingerPosition | None:
        """The finger position as :class:`core.finger.FingerPosition`, None if not a known code."""
        try:
            return FingerPosition(self.finger_position)
        except ValueError:
            return None

    @property
    def finger_label(self) -> str:
        """Readable finger name, e.g. ``"right index"`` (``"finger code 13"`` if unknown)."""
        finger = self.finger
        return finger.label if finger is not None else f"finger code {self.finger_position}"

    @property
    def impression_name(self) -> str:
        """Readable impression type, e.g. ``"live-scan plain"``."""
        return impression_type_name(self.impression_type)


@dataclass
class Template:
    """A finger-minutiae record, independent of the layout it was read from or is written to.

    Attributes
    ----------
    format : TemplateFormat
        Layout the record was read from (or is meant for).
    width, height : int
        Image size in pixels, as in the header.
    x_resolution, y_resolution : int
        Resolution in pixels per centimetre, as stored (see :attr:`x_ppi`, :attr:`y_ppi`).
    views : list of View
        Finger views in file order.
    version : str
        The 3-character version field without its NUL (``" 20"`` for both layouts).
    equipment_compliance : int
        4-bit capture-equipment compliance (certification) flags.
    equipment_id : int
        12-bit capture-equipment (device type) identifier.
    product_owner, product_type : int
        The CBEFF product identifier (2 + 2 bytes); ANSI/INCITS 378 only, 0 for ISO records.
    warnings : list of str
        Problems a tolerant read accepted (not part of equality).
    """

    format: TemplateFormat = TemplateFormat.ISO_19794_2_2005
    width: int = 0
    height: int = 0
    x_resolution: int = 197
    y_resolution: int = 197
    views: list[View] = field(default_factory=list)
    version: str = " 20"
    equipment_compliance: int = 0
    equipment_id: int = 0
    product_owner: int = 0
    product_type: int = 0
    warnings: list[str] = field(default_factory=list, compare=False)

    @property
    def x_ppi(self) -> float:
        """Horizontal resolution in pixels per inch."""
        return ppcm_to_ppi(self.x_resolution)

    @property
    def y_ppi(self) -> float:
        """Vertical resolution in pixels per inch."""
        return ppcm_to_ppi(self.y_resolution)

    @property
    def minutiae_count(self) -> int:
        """Total number of minutiae over all views."""
        return sum(len(v.minutiae) for v in self.views)
