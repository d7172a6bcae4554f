"""Finger images and templates as the ``minutiae`` and ``match`` commands read them.

Images are checked before they are decoded (header size, content vs extension) and refused when
too small to hold a fingerprint; every error names the file it is about.
"""
from __future__ import annotations

from pathlib import Path

from core.errors import ImageError
from core.image import FingerImage, ImageModality, too_small_for_a_fingerprint

#: Template file-name extensions (anything else is read as an image unless it starts with "FMR").
TEMPLATE_SUFFIXES = {".iso", ".ansi", ".ist", ".fmr", ".min"}


def read_finger_image(path: Path, ppi: float | None, modality: ImageModality) -> FingerImage:
    """The image at ``path`` (its resolution, else ``ppi``, else 500), refused when too small.

    Raises
    ------
    ImageError
        Unreadable, not what its extension says, too large (from its header), or smaller than
        :data:`core.image.MIN_FINGERPRINT_INCH` on a side.
    """
    from core.io.image_io import read_image

    image = read_image(path, ppi=ppi, default_ppi=500.0, modality=modality)
    h, w = image.shape
    problem = too_small_for_a_fingerprint(w, h, image.ppi)
    if problem:
        raise ImageError(f"{path}: {problem}")
    return image


def is_template(path: Path) -> bool:
    """True when ``path`` holds a finger-minutiae record (by suffix, else by its magic)."""
    if path.suffix.lower() in TEMPLATE_SUFFIXES:
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"FMR\x00"
    except OSError:
        return False
