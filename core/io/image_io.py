"""Finger image file I/O: read PNG, TIFF, BMP and JPEG with their resolution; write them back.

Resolution rules, 16-bit scaling and errors are described in ``docs/formats/images.md``.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import re
import struct
import warnings
import zlib
from pathlib import Path
from typing import Iterable

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from core.atomic import atomic_write_bytes
from core.errors import ImageError, ImageFormatError
from core.image import MM_PER_INCH, FingerImage, ImageModality
from core.io.sniff import HEAD_BYTES, extension_problem, sniff

#: Writer format name -> (Pillow format, file extensions).
IMAGE_FORMATS: dict[str, tuple[str, tuple[str, ...]]] = {
    "png": ("PNG", (".png",)),
    "tiff": ("TIFF", (".tif", ".tiff")),
    "bmp": ("BMP", (".bmp",)),
    "jpeg": ("JPEG", (".jpg", ".jpeg")),
}
_EXT_TO_FORMAT = {ext: name for name, (_, exts) in IMAGE_FORMATS.items() for ext in exts}
_ALIASES = {"tif": "tiff", "jpg": "jpeg"}

#: Resolution step of each format's stored value, in pixels per inch: PNG and BMP store whole
#: pixels per metre (1 ppm = 0.0254 ppi), JPEG (JFIF) whole dots per inch, TIFF a rational.
_PPM_STEP = MM_PER_INCH / 1000.0
_RATIONAL_STEP = 1e-6
_GREY_16_MODES = {"I;16", "I;16L", "I;16B", "I;16N", "I"}
#: Largest image read, in pixels (width x height, per page); checked from the file's header
#: before its pixels are read, so a huge (or sparse) file costs no memory.
MAX_PIXELS = 64_000_000
#: Largest image file read into memory: 8 bytes per pixel at MAX_PIXELS (16-bit RGBA, raw).
MAX_FILE_BYTES = 8 * MAX_PIXELS


# --------------------------------------------------------------------------- reading


def read_image(path: str | Path, *, ppi: float | None = None, default_ppi: float | None = None,
               modality: ImageModality = ImageModality.OTHER) -> FingerImage:
    """Read a grey finger image and its resolution.

    Parameters
    ----------
    path : PNG, TIFF, BMP or JPEG file (any other format Pillow reads is accepted too).
    ppi : resolution in pixels per inch that overrides whatever the file says.
    default_ppi : resolution used when the file stores none (e.g. FVC TIFFs).
    modality : the image's :class:`core.image.ImageModality`.

    Returns
    -------
    FingerImage
        pixels (H, W) uint8: colour is converted to grey (ITU-R 601-2 luma, Pillow's ``L``),
        16-bit grey is scaled to 8 bits as ``round(v / 257)`` (0 -> 0, 65535 -> 255), alpha is
        dropped; EXIF orientation is applied; the first frame of a multi-frame file.

    Raises
    ------
    ImageFormatError
        The file is empty, not an image, truncated or corrupt, has unequal x/y resolution (and no
        ``ppi`` was given), or has no resolution and neither ``ppi`` nor ``default_ppi`` was given.
    ImageError
        ``ppi`` or ``default_ppi`` is not a positive number.
    """
    path = Path(path)
    im = _open(path)
    resolution = _choose_ppi(path, im, ppi, default_ppi)
    if resolution is None:
        raise ImageFormatError(
            f"{path}: the file stores no resolution; pass --ppi with the sensor's "
            "pixels per inch, e.g. --ppi 500")
    return FingerImage(_grey_pixels(path, im), ppi=resolution, modality=modality)


def read_image_array(path: str | Path) -> tuple[np.ndarray, float | None]:
    """Read an image as an array, keeping colour (for contactless photos).

    Parameters
    ----------
    path : image file.

    Returns
    -------
    pixels : (H, W) uint8 for a grey file, (H, W, 3) uint8 RGB for a colour one (palette,
        CMYK and YCbCr converted to RGB, alpha dropped, 16-bit grey scaled as in
        :func:`read_image`, EXIF orientation applied).
    ppi : the file's resolution in pixels per inch, or None when it stores none.

    Raises
    ------
    ImageFormatError
        Empty, non-image, truncated or corrupt file, or unequal x/y resolution.
    """
    path = Path(path)
    im = _open(path)
    resolution = _choose_ppi(path, im, None, None)
    if im.mode in ("1", "L", "LA", "La") or im.mode in _GREY_16_MODES or im.mode == "F":
        return _grey_pixels(path, im), resolution
    rgb = im.convert("RGB")
    return np.array(rgb, dtype=np.uint8), resolution


def read_image_pages(data: bytes, pages: Iterable[int] | None = None, *,
                     name: str = "the image") -> list[tuple[np.ndarray, float | None]]:
    """Grey pixels and stored resolution of an image held in memory, or of pages of a multi-page
    TIFF (a rolling contact sequence stored as one file).

    Parameters
    ----------
    data : the file's bytes.
    pages : 0-based page numbers, or None for the first (only) frame, EXIF orientation applied.
    name : how messages name the image (a path, a stored file's description).

    Returns
    -------
    list of (pixels (H, W) uint8, ppi or None)
        One entry per page asked for; grey and 16-bit conversions as in :func:`read_image`.

    Raises
    ------
    ImageFormatError
        As :func:`read_image_array`, or a page the file does not have.
    """
    if not pages:
        im = _decode(data, name)
        return [(_grey_pixels(name, im), _choose_ppi(name, im, None, None))]
    out = []
    im = _decode(data, name, load=False)
    for page in pages:
        try:
            im.seek(page)
            _check_size(im, name)
            im.load()
        except EOFError:
            raise ImageFormatError(f"{name}: has no page {page} (pages are numbered from 0)") from None
        except ImageFormatError:
            raise
        except (OSError, SyntaxError, ValueError, IndexError, TypeError, ZeroDivisionError,
                MemoryError) as exc:
            raise ImageFormatError(f"{name}: page {page} is truncated or corrupt ({exc})") from None
        im.fp_tiff_tags = _tiff_tags(im)  # type: ignore[attr-defined]
        out.append((_grey_pixels(name, im), _choose_ppi(name, im, None, None)))
    return out


def image_header(path: str | Path) -> tuple[int, int]:
    """(width, height) in pixels of an image file, read from its header (the pixels are not).

    Raises
    ------
    ImageFormatError
        As :func:`read_image`, for what the header alone shows (empty, not an image, content
        that does not match the extension, more than :data:`MAX_PIXELS` pixels).
    """
    path = Path(path)
    with _checked_file(path) as fh:
        im = _decode(fh, str(path), load=False)
        return im.width, im.height


@contextlib.contextmanager
def _checked_file(path: Path):
    """The open file after the checks that need no decoding: size, extension vs content."""
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise ImageFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise ImageFormatError(f"{path}: the file is empty (0 bytes), not an image")
        head = fh.read(HEAD_BYTES)
        problem = extension_problem(path.suffix, head)
        if problem:
            if sniff(head) is None:
                raise ImageFormatError(f"{path}: not an image file: it {problem}")
            raise ImageFormatError(f"{path}: the file {problem}; give it the extension of its "
                                   "format, or convert it")
        fh.seek(0)
        yield fh


def _open(path: Path) -> Image.Image:
    """Open, fully decode (so truncation is found now) and upright an image file; its size is
    checked from the header before the pixels are read."""
    with _checked_file(path) as fh:
        _decode(fh, str(path), load=False)  # the header: dimensions against the limit
        size = os.fstat(fh.fileno()).st_size
        if size > MAX_FILE_BYTES:
            raise ImageFormatError(f"{path}: the file is {size} bytes, more than any image of at "
                                   f"most {MAX_PIXELS} pixels needs; it is not a finger image")
        fh.seek(0)
        try:
            data = fh.read()
        except OSError as exc:
            raise ImageFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    return _decode(data, str(path))


def _check_size(im: Image.Image, name: str) -> None:
    if im.width <= 0 or im.height <= 0:
        raise ImageFormatError(f"{name}: the image has no pixels ({im.width}x{im.height})")
    if im.width * im.height > MAX_PIXELS:
        raise ImageFormatError(
            f"{name}: the image is {im.width} x {im.height} pixels, more than the limit of "
            f"{MAX_PIXELS} pixels; it is not a finger image (or resample it first)")


def _decode(source, name: str, *, load: bool = True) -> Image.Image:
    """Open ``source`` (bytes or a binary file) with Pillow, check its size from the header and,
    with ``load``, decode it fully and apply the EXIF orientation."""
    data = source if isinstance(source, (bytes, bytearray)) else None
    if data is not None:
        if not data:
            raise ImageFormatError(f"{name}: the file is empty (0 bytes), not an image")
        if data.startswith(_PNG_SIGNATURE) and load:
            _check_png_chunks(name, data)
        source = io.BytesIO(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # MAX_PIXELS decides
            im = Image.open(source)
            _check_size(im, name)
            if not load:
                return im
            im.load()
            fmt, info, tags = im.format, dict(im.info), _tiff_tags(im)
            im = ImageOps.exif_transpose(im) or im
    except ImageFormatError:
        raise
    except UnidentifiedImageError:
        raise ImageFormatError(
            f"{name}: not an image file (not PNG, TIFF, BMP, JPEG or another format Pillow "
            "reads)") from None
    except Image.DecompressionBombError as exc:  # Pillow's own, far larger, limit
        found = re.search(r"\((\d+) pixels\)", str(exc))
        count = f"{found.group(1)} pixels" if found else "more pixels"
        raise ImageFormatError(f"{name}: the image has {count}, more than the limit of "
                               f"{MAX_PIXELS}; it is not a finger image (or resample it "
                               "first)") from None
    except (OSError, SyntaxError, ValueError, EOFError, IndexError, TypeError,
            ZeroDivisionError, MemoryError) as exc:
        raise ImageFormatError(
            f"{name}: the image file is truncated or corrupt ({exc}); capture or copy it again") from None
    _check_size(im, name)
    im.format, im.info = fmt, info  # exif_transpose returns a copy without them
    im.fp_tiff_tags = tags  # type: ignore[attr-defined]
    return im


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _check_png_chunks(path: str | Path, data: bytes) -> None:
    """Verify every PNG chunk's length and CRC up to IEND (Pillow accepts a PNG cut inside
    its last chunks). The loop runs over chunks (a handful), not pixels."""
    pos = len(_PNG_SIGNATURE)
    while True:
        if pos + 12 > len(data):
            raise ImageFormatError(
                f"{path}: the PNG file is truncated or corrupt (it ends before its IEND chunk); "
                "capture or copy it again")
        length, kind = struct.unpack_from(">I4s", data, pos)
        end = pos + 12 + length
        if end > len(data):
            raise ImageFormatError(
                f"{path}: the PNG file is truncated or corrupt (chunk {kind!r} at offset {pos} "
                f"needs {length} bytes); capture or copy it again")
        (crc,) = struct.unpack_from(">I", data, end - 4)
        if zlib.crc32(data[pos + 4: end - 4]) != crc:
            raise ImageFormatError(
                f"{path}: the PNG file is truncated or corrupt (bad CRC in chunk {kind!r} at "
                f"offset {pos}); capture or copy it again")
        if kind == b"IEND":
            return
        pos = end


def _tiff_tags(im: Image.Image) -> dict:
    if im.format != "TIFF":
        return {}
    return {k: im.tag_v2.get(k) for k in (282, 283, 296) if k in im.tag_v2}


def _grey_pixels(path: str | Path, im: Image.Image) -> np.ndarray:
    """(H, W) uint8 grey pixels of ``im`` (see :func:`read_image` for the conversions)."""
    mode = im.mode
    if mode == "L":
        return np.array(im, dtype=np.uint8)
    if mode in _GREY_16_MODES:
        v = np.array(im).astype(np.int64)
        if v.size and (v.min() < 0 or v.max() > 65535):
            raise ImageFormatError(
                f"{path}: {mode} grey values span [{v.min()}, {v.max()}], outside 16 bits; "
                "save the image as 8- or 16-bit grey")
        return ((v + 128) // 257).astype(np.uint8)
    if mode == "F":
        raise ImageFormatError(
            f"{path}: floating-point images are not supported; save it as 8- or 16-bit grey")
    if mode in ("1", "LA", "La"):
        return np.array(im.convert("L"), dtype=np.uint8)
    return np.array(im.convert("RGB").convert("L"), dtype=np.uint8)


def _snap(raw: float, step: float) -> float:
    """The value with the fewest decimals (0 to 6) within half a storage ``step`` of ``raw``."""
    for digits in range(7):
        candidate = round(raw, digits)
        if abs(candidate - raw) <= step / 2 + 1e-9:
            return float(candidate)
    return float(raw)


def _file_resolution(im: Image.Image) -> tuple[float, float] | None:
    """(x, y) pixels per inch stored in the file, or None when it stores none."""
    fmt, info = im.format, im.info
    res: tuple[float, float] | None = None
    step = _RATIONAL_STEP
    if fmt == "TIFF":
        tags = getattr(im, "fp_tiff_tags", {})
        x, y = tags.get(282), tags.get(283)
        unit = tags.get(296, 2)
        if (x is not None or y is not None) and unit in (2, 3):
            x = y if x is None else x
            y = x if y is None else y
            scale = 2.54 if unit == 3 else 1.0
            res = (float(x) * scale, float(y) * scale)
    elif fmt == "JPEG":
        unit, density = info.get("jfif_unit"), info.get("jfif_density")
        if unit in (1, 2) and density:
            scale = 2.54 if unit == 2 else 1.0
            step = scale
            res = (density[0] * scale, density[1] * scale)
    elif "dpi" in info:  # PNG pHYs (metre unit), BMP pixels per metre, other formats
        step = _PPM_STEP if fmt in ("PNG", "BMP") else _RATIONAL_STEP
        res = (float(info["dpi"][0]), float(info["dpi"][1]))
    if res is None:
        return None
    if not all(math.isfinite(r) and r > 0 for r in res):
        return None
    return _snap(res[0], step), _snap(res[1], step)


def _choose_ppi(path: str | Path, im: Image.Image, ppi, default_ppi) -> float | None:
    if ppi is not None:
        return _valid_ppi(ppi, "ppi")
    stored = _file_resolution(im)
    if stored is not None:
        x, y = stored
        if x != y:
            raise ImageFormatError(
                f"{path}: horizontal and vertical resolution differ ({x:g} vs {y:g} ppi); "
                "resample it to square pixels, or pass --ppi if the file's values are wrong")
        return x
    if default_ppi is not None:
        return _valid_ppi(default_ppi, "default_ppi")
    return None


def _valid_ppi(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ImageError(f"{what} must be a number of pixels per inch, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ImageError(f"{what} must be a positive number of pixels per inch, got {value!r}")
    return v


# --------------------------------------------------------------------------- writing


def write_image(path: str | Path, image_or_array, *, ppi: float | None = None,
                quality: int = 95) -> None:
    """Write an image atomically, in the format its extension names, with its resolution.

    Parameters
    ----------
    path : destination ending in .png, .tif, .tiff, .bmp, .jpg or .jpeg (case-insensitive).
    image_or_array : a :class:`FingerImage` (its ``ppi`` is used unless ``ppi`` is given and
        equal), or an (H, W) or (H, W, 3) RGB uint8 array.
    ppi : resolution to store, pixels per inch; None with an array stores no resolution.
    quality : JPEG quality 1-95 (ignored by the lossless formats).

    Raises
    ------
    ImageFormatError
        Unknown extension, or a resolution the format cannot store (JPEG: whole ppi only).
    ImageError
        Not a uint8 (H, W) / (H, W, 3) image, or a ``ppi`` that contradicts the FingerImage's.
    """
    path = Path(path)
    fmt = _EXT_TO_FORMAT.get(path.suffix.lower())
    if fmt is None:
        raise ImageFormatError(
            f"{path}: unknown image extension {path.suffix or '(none)'!r}; use one of "
            f"{', '.join(sorted(_EXT_TO_FORMAT))}")
    atomic_write_bytes(path, encode_image(image_or_array, fmt, ppi=ppi, quality=quality))


def encode_image(array, fmt: str, *, ppi: float | None, quality: int = 95) -> bytes:
    """The bytes :func:`write_image` writes (deterministic: same pixels and options, same bytes).

    Parameters
    ----------
    array : (H, W) or (H, W, 3) RGB uint8 array, or a :class:`FingerImage`.
    fmt : ``"png"``, ``"tiff"``/``"tif"``, ``"bmp"`` or ``"jpeg"``/``"jpg"`` (a leading dot
        and any case are accepted).
    ppi : resolution to store in pixels per inch, or None to store none.
    quality : JPEG quality 1-95.

    Returns
    -------
    bytes
        PNG: deflate, pHYs in pixels per metre; TIFF: uncompressed, X/YResolution in inches;
        BMP: pixels per metre; JPEG: baseline, 4:4:4, JFIF density in dots per inch.
    """
    key = str(fmt).lower().lstrip(".")
    key = _ALIASES.get(key, key)
    if key not in IMAGE_FORMATS:
        raise ImageFormatError(f"unknown image format {fmt!r}; use png, tiff, bmp or jpeg")
    pixels, ppi = _pixels_and_ppi(array, ppi)
    pil_format = IMAGE_FORMATS[key][0]
    im = Image.fromarray(pixels)
    options: dict = {}
    if key == "jpeg":
        if not (isinstance(quality, (int, np.integer)) and 1 <= int(quality) <= 95):
            raise ImageError(f"JPEG quality must be an integer from 1 to 95, got {quality!r}")
        options.update(quality=int(quality), subsampling=0, optimize=False, progressive=False)
        if ppi is not None:
            if abs(ppi - round(ppi)) > 1e-6 or not 1 <= round(ppi) <= 65535:
                raise ImageFormatError(
                    f"JPEG (JFIF) stores whole pixels per inch from 1 to 65535, not {ppi:g}; "
                    "round it or write PNG or TIFF")
            options["dpi"] = (int(round(ppi)), int(round(ppi)))
    elif key == "png":
        options.update(compress_level=6, optimize=False)
        if ppi is not None:
            options["dpi"] = (ppi, ppi)
    elif key == "bmp":
        options["dpi"] = (ppi, ppi) if ppi is not None else (0, 0)
    elif key == "tiff":
        options["compression"] = "raw"
        if ppi is not None:
            options["dpi"] = (ppi, ppi)
    buf = io.BytesIO()
    try:
        im.save(buf, format=pil_format, **options)
    except (OSError, ValueError) as exc:
        raise ImageFormatError(f"cannot encode the image as {key}: {exc}") from exc
    return buf.getvalue()


def _pixels_and_ppi(array, ppi):
    if isinstance(array, FingerImage):
        if ppi is not None and float(ppi) != array.ppi:
            raise ImageError(
                f"ppi={ppi} contradicts the FingerImage's own {array.ppi:g} ppi; pass ppi=None "
                "or change image.ppi")
        return array.pixels, array.ppi
    pixels = np.asarray(array)
    if pixels.dtype != np.uint8:
        raise ImageError(f"images are written from uint8 pixels, got {pixels.dtype}; convert first")
    if not (pixels.ndim == 2 or (pixels.ndim == 3 and pixels.shape[2] == 3)):
        raise ImageError(f"images are written from (H, W) grey or (H, W, 3) RGB, got {pixels.shape}")
    if pixels.size == 0:
        raise ImageError("the image has no pixels")
    return np.ascontiguousarray(pixels), (None if ppi is None else _valid_ppi(ppi, "ppi"))
