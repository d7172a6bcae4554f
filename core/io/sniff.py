"""Magic-number sniffing: the file format a payload's first bytes name, and whether it agrees
with a file name's extension. One table for the session writer, the image reader and the phone.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FileKind:
    """A file format known by its first bytes.

    Attributes
    ----------
    name : short lower-case name ("png", "jpeg", "tiff", "bmp", "ply", "isobmff").
    label : how messages name it ("PNG", "JPEG", ...).
    extensions : file-name extensions (lower case, with the dot) that mean this format.
    signatures : (offset, bytes) pairs; the payload is of this kind when any one matches.
    """

    name: str
    label: str
    extensions: tuple[str, ...]
    signatures: tuple[tuple[int, bytes], ...]

    def matches(self, data: bytes) -> bool:
        return any(bytes(data[off:off + len(sig)]) == sig for off, sig in self.signatures)


PNG = FileKind("png", "PNG", (".png",), ((0, b"\x89PNG\r\n\x1a\n"),))
JPEG = FileKind("jpeg", "JPEG", (".jpg", ".jpeg", ".jpe", ".jfif"), ((0, b"\xff\xd8\xff"),))
TIFF = FileKind("tiff", "TIFF", (".tif", ".tiff"), ((0, b"II*\x00"), (0, b"MM\x00*")))
BMP = FileKind("bmp", "BMP", (".bmp",), ((0, b"BM"),))
PLY = FileKind("ply", "PLY", (".ply",), ((0, b"ply\n"), (0, b"ply\r\n")))
#: ISO base media files (HEIC/HEIF photos; also MP4): an ``ftyp`` box first. The phone endpoint
#: checks the brand and the box structure (drivers/phone/upload.py).
ISOBMFF = FileKind("isobmff", "HEIC", (".heic", ".heif", ".hif"), ((4, b"ftyp"),))
KINDS: tuple[FileKind, ...] = (PNG, JPEG, TIFF, BMP, PLY, ISOBMFF)
#: Bytes to read from a file to sniff it.
HEAD_BYTES = 16

_BY_EXTENSION = {ext: kind for kind in KINDS for ext in kind.extensions}


def sniff(data: bytes) -> FileKind | None:
    """The kind the first bytes of ``data`` name, or None when they name none of :data:`KINDS`."""
    return next((kind for kind in KINDS if kind.matches(data)), None)


def kind_of_extension(ext: str) -> FileKind | None:
    """The kind a file-name extension (``".png"``, any case, dot optional) means, or None."""
    ext = ext.lower()
    return _BY_EXTENSION.get(ext if ext.startswith(".") else "." + ext)


def extension_problem(ext: str, data: bytes) -> str | None:
    """Why ``data`` is not what the extension ``ext`` says, or None when it is (or when the
    extension names no format of :data:`KINDS`, so that nothing can be said).

    The reason is a phrase without a subject ("does not look like a PNG file (...)", "holds JPEG
    content, not PNG as ..."): callers put the file's name or "the payload" before it.
    """
    expected = kind_of_extension(ext) if ext else None
    if expected is None or expected.matches(data):
        return None
    found = sniff(data)
    if found is not None:
        return (f"holds {found.label} content, not {expected.label} as its extension "
                f"{ext.lower()!r} says")
    return f"does not look like a {expected.label} file (it starts with {bytes(data[:8])!r})"
