"""Phone uploads: tokens, bounded body reading, streaming multipart/form-data, image checks.

Pure functions and small classes over bytes, no socket and no server: drivers/phone/server.py uses them.
"""
from __future__ import annotations

# Design notes (see docs/protocols/phone-upload.md):
# - Every error here is an UploadError carrying the HTTP status the server answers with, so the
#   server's handler has a single ``except UploadError`` and the status/message pair is tested here.
# - The body limit is decided from Content-Length before any byte is read (413), and enforced again
#   while reading, so chunked or lying bodies cannot make the server hold more than ``max_bytes``.
# - The multipart parser is a push parser (``feed``/``close``): memory is bounded by the size limit,
#   and the result does not depend on how the body was split into reads (a property test).
# - Content checks use the bytes only: magic numbers, then a full decode with Pillow for JPEG/PNG, or
#   the ISO-BMFF box structure (``ftyp`` brand heic/heix/mif1 and a ``meta`` box) for HEIC, which is
#   validated without a decoder. The client's file name and Content-Type are claims that must agree
#   with the content (else 415); they are never used to build a path.

import hashlib
import hmac
import io
import secrets
import socket
import warnings
from dataclasses import dataclass, field
from typing import BinaryIO, Iterable

from core.io.image_io import MAX_PIXELS
from drivers.errors import ProtocolError

#: Default size limit of one upload request body, in bytes (a 12 MP phone JPEG is 3-8 MB).
DEFAULT_MAX_BYTES = 25 * 1024 * 1024
#: Default limit on decoded pixels (width x height) of an accepted image (decompression bombs):
#: the image reader's (core.io.image_io.MAX_PIXELS).
DEFAULT_MAX_PIXELS = MAX_PIXELS
#: Name of the form field that carries the photo.
PHOTO_FIELD = "photo"

MAX_PART_HEADER_BYTES = 8 * 1024
MAX_PARTS = 16
MAX_TEXT_FIELD_BYTES = 4 * 1024


# --------------------------------------------------------------------------- errors


class UploadError(ProtocolError):
    """An upload the station refuses; ``status`` is the HTTP status answered, ``reason`` a short code."""

    status = 400
    reason = "bad-request"


class MalformedUploadError(UploadError):
    """The request or its multipart/form-data body is malformed or incomplete (400)."""

    status = 400
    reason = "malformed"


class LengthRequiredError(UploadError):
    """A POST without Content-Length and without chunked transfer coding (411)."""

    status = 411
    reason = "length-required"


class UploadTooLargeError(UploadError):
    """The body is larger than the configured limit (413)."""

    status = 413
    reason = "too-large"


class UnsupportedMediaError(UploadError):
    """The upload is not a real JPEG, PNG or HEIC image, or its name/type lie about it (415)."""

    status = 415
    reason = "unsupported-media"


class UploadTimeoutError(UploadError):
    """The client stopped sending the body before it was complete (408)."""

    status = 408
    reason = "timeout"


class UploadDisconnectedError(UploadError):
    """The client closed or reset the connection before the body was complete (400, rarely seen)."""

    status = 400
    reason = "disconnected"


# --------------------------------------------------------------------------- tokens


def new_token() -> str:
    """A fresh per-session token: 32 random URL-safe characters (192 bits)."""
    return secrets.token_urlsafe(24)


def check_token_format(token: str) -> str:
    """Return ``token`` if it is usable in a URL (8-128 chars of ``A-Za-z0-9-_``), else raise."""
    ok = (isinstance(token, str) and 8 <= len(token) <= 128
          and all(c.isascii() and (c.isalnum() or c in "-_") for c in token))
    if not ok:
        raise UploadError("the token must be 8 to 128 characters of letters, digits, '-' or '_'; "
                          "leave it out to have the station generate one")
    return token


def token_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison of the request's token with the session's (hmac.compare_digest)."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


# --------------------------------------------------------------------------- request headers


def declared_length(content_length: str | None, transfer_encoding: str | None,
                    max_bytes: int) -> int | None:
    """The body length the headers declare, checked against ``max_bytes`` before reading.

    Returns the length, or ``None`` for a chunked body (whose limit is enforced while reading).

    Raises
    ------
    UploadTooLargeError
        Content-Length exceeds ``max_bytes``.
    LengthRequiredError
        Neither Content-Length nor ``Transfer-Encoding: chunked``.
    MalformedUploadError
        An unparsable or negative Content-Length, both headers at once, or another transfer coding.
    """
    if transfer_encoding is not None:
        codings = [c.strip().lower() for c in transfer_encoding.split(",") if c.strip()]
        if codings != ["chunked"]:
            raise MalformedUploadError(
                f"unsupported Transfer-Encoding {transfer_encoding[:40]!r}; send Content-Length "
                "or 'chunked'")
        if content_length is not None:
            raise MalformedUploadError("the request has both Content-Length and Transfer-Encoding; "
                                       "send only one")
        return None
    if content_length is None:
        raise LengthRequiredError("the upload needs a Content-Length header (or chunked encoding)")
    text = content_length.strip()
    if not text.isdigit() or len(text) > 19:
        raise MalformedUploadError(f"Content-Length {content_length[:40]!r} is not a byte count")
    n = int(text)
    if n > max_bytes:
        raise UploadTooLargeError(f"the upload is {n} bytes; the limit is {max_bytes} bytes "
                                  "(take the photo at a lower resolution)")
    return n


def multipart_boundary(content_type: str | None) -> bytes:
    """The boundary of a ``multipart/form-data`` Content-Type header, as bytes.

    Raises
    ------
    UnsupportedMediaError
        The body is not multipart/form-data.
    MalformedUploadError
        No boundary, or one RFC 2046 forbids (empty, longer than 70, characters outside bchars).
    """
    if not content_type:
        raise UnsupportedMediaError("the upload must be multipart/form-data (no Content-Type sent)")
    mtype, params = _split_params(content_type)
    if mtype != "multipart/form-data":
        raise UnsupportedMediaError(f"the upload must be multipart/form-data, not {mtype[:60]!r}")
    boundary = params.get("boundary")
    if not boundary:
        raise MalformedUploadError("the multipart/form-data Content-Type has no boundary")
    if len(boundary) > 70 or boundary.endswith(" ") or any(c not in _BCHARS for c in boundary):
        raise MalformedUploadError(f"invalid multipart boundary {boundary[:80]!r}")
    return boundary.encode("ascii")


_BCHARS = frozenset("0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ'()+_,-./:=? ")


def _split_params(value: str) -> tuple[str, dict[str, str]]:
    """``'form-data; name="a"; filename="b.jpg"'`` -> ``('form-data', {'name': 'a', ...})``.

    Quoted strings may hold ``;`` and backslash escapes; parameter names are lower-cased; the first
    occurrence of a name wins.
    """
    main, _, rest = value.partition(";")
    params: dict[str, str] = {}
    i, n = 0, len(rest)
    while i < n:
        while i < n and rest[i] in " \t;":
            i += 1
        j = i
        while j < n and rest[j] not in "=;":
            j += 1
        name = rest[i:j].strip().lower()
        if j >= n or rest[j] == ";":
            i = j + 1
            continue
        j += 1
        while j < n and rest[j] in " \t":
            j += 1
        if j < n and rest[j] == '"':
            j += 1
            out = []
            while j < n and rest[j] != '"':
                if rest[j] == "\\" and j + 1 < n:
                    j += 1
                out.append(rest[j])
                j += 1
            val = "".join(out)
            j += 1
            while j < n and rest[j] != ";":
                j += 1
        else:
            k = j
            while j < n and rest[j] != ";":
                j += 1
            val = rest[k:j].strip()
        if name and name not in params:
            params[name] = val
        i = j + 1
    return main.strip().lower(), params


# --------------------------------------------------------------------------- body reading


def iter_body(stream: BinaryIO, length: int | None, max_bytes: int,
              chunk_size: int = 64 * 1024) -> Iterable[bytes]:
    """Yield the request body read from ``stream`` in chunks, never more than ``max_bytes``.

    ``length`` is the Content-Length (from :func:`declared_length`) or ``None`` for chunked
    transfer coding, which is decoded here. Socket timeouts and resets become upload errors.

    Raises
    ------
    UploadTooLargeError
        A chunked body grows past ``max_bytes`` (reading stops there).
    UploadTimeoutError
        A read timed out (the socket's timeout).
    MalformedUploadError
        The body ends before Content-Length bytes, or the chunked coding is broken.
    UploadDisconnectedError
        The connection was reset.
    """
    try:
        if length is not None:
            left = length
            while left > 0:
                block = stream.read1(min(chunk_size, left)) if hasattr(stream, "read1") \
                    else stream.read(min(chunk_size, left))
                if not block:
                    raise MalformedUploadError(
                        f"the body ended after {length - left} of the {length} bytes its "
                        "Content-Length announced")
                left -= len(block)
                yield block
            return
        total = 0
        while True:
            line = stream.readline(1026)
            if not line:
                raise MalformedUploadError("the chunked body ended before its last chunk")
            if not line.endswith(b"\n"):
                raise MalformedUploadError("a chunk-size line is too long")
            size_text = line.split(b";", 1)[0].strip()
            try:
                size = int(size_text, 16)
            except ValueError:
                raise MalformedUploadError(f"bad chunk size {size_text[:20]!r}") from None
            if size < 0 or len(size_text) > 16 or not all(c in b"0123456789abcdefABCDEF" for c in size_text):
                raise MalformedUploadError(f"bad chunk size {size_text[:20]!r}")
            if size == 0:
                for _ in range(64):  # trailer fields, then the empty line
                    trailer = stream.readline(1026)
                    if trailer in (b"\r\n", b"\n", b""):
                        return
                raise MalformedUploadError("too many trailer lines after the last chunk")
            if total + size > max_bytes:
                raise UploadTooLargeError(f"the chunked upload exceeds the limit of {max_bytes} bytes "
                                          "(take the photo at a lower resolution)")
            left = size
            while left > 0:
                block = stream.read(min(chunk_size, left))
                if not block:
                    raise MalformedUploadError("the chunked body ended inside a chunk")
                left -= len(block)
                total += len(block)
                yield block
            if stream.readline(3) not in (b"\r\n", b"\n"):
                raise MalformedUploadError("a chunk is not followed by CRLF")
    except (socket.timeout, TimeoutError):
        raise UploadTimeoutError("the phone stopped sending the photo (read timeout); "
                                 "check the Wi-Fi and send it again") from None
    except (ConnectionResetError, ConnectionAbortedError, BrokenPipeError):
        raise UploadDisconnectedError("the phone dropped the connection during the upload; "
                                      "send the photo again") from None


# --------------------------------------------------------------------------- multipart parsing


@dataclass
class FormPart:
    """One part of a multipart/form-data body."""

    name: str
    filename: str | None
    content_type: str | None
    data: bytearray = field(default_factory=bytearray)


@dataclass(frozen=True)
class FormUpload:
    """A parsed upload: the photo part's bytes and the client's claims about them.

    ``filename`` and ``content_type`` are what the client said; they are checked against the content
    and logged, and never used as a path. ``fields`` holds the small text fields (UTF-8).
    """

    data: bytes
    filename: str | None
    content_type: str | None
    fields: dict[str, str]


class MultipartParser:
    """Streaming multipart/form-data parser with a hard size limit.

    ``feed(chunk)`` any number of times, then ``close()`` for the :class:`FormUpload`. Raises only
    :class:`UploadError` subclasses, whatever the input.

    Parameters
    ----------
    boundary : the boundary (from :func:`multipart_boundary`).
    max_bytes : limit on the whole body; exceeding it raises :class:`UploadTooLargeError`.
    file_field : name of the field that must carry the file.
    """

    _PREAMBLE, _HEADERS, _BODY, _AFTER, _END = range(5)

    def __init__(self, boundary: bytes, max_bytes: int = DEFAULT_MAX_BYTES,
                 file_field: str = PHOTO_FIELD) -> None:
        if not boundary:
            raise MalformedUploadError("empty multipart boundary")
        self._dash = b"--" + boundary
        self._delim = b"\r\n--" + boundary
        self._max = int(max_bytes)
        self._file_field = file_field
        self._buf = bytearray()
        self._state = self._PREAMBLE
        self._at_start = True
        self._seen = 0
        self._part: FormPart | None = None
        self._parts: list[FormPart] = []

    def feed(self, chunk: bytes) -> None:
        """Consume the next piece of the body."""
        self._seen += len(chunk)
        if self._seen > self._max:
            raise UploadTooLargeError(f"the upload exceeds the limit of {self._max} bytes "
                                      "(take the photo at a lower resolution)")
        if self._state == self._END:
            return  # epilogue: ignored
        self._buf += chunk
        self._run()

    def close(self) -> FormUpload:
        """End of body: return the upload, or raise if the body was incomplete or has no photo."""
        if self._state != self._END:
            raise MalformedUploadError("the multipart body is incomplete (no closing boundary); "
                                       "the upload was cut short, send it again")
        photos = [p for p in self._parts if p.name == self._file_field]
        if not photos:
            raise MalformedUploadError(f"the form has no field named {self._file_field!r}")
        if len(photos) > 1:
            raise MalformedUploadError(f"the form has {len(photos)} fields named "
                                       f"{self._file_field!r}; send one photo per upload")
        photo = photos[0]
        fields = {}
        for p in self._parts:
            if p is photo or p.filename is not None:
                continue
            fields.setdefault(p.name, bytes(p.data).decode("utf-8", "replace"))
        return FormUpload(bytes(photo.data), photo.filename, photo.content_type, fields)

    # -- state machine

    def _run(self) -> None:
        buf = self._buf
        while True:
            if self._state == self._PREAMBLE:
                # The first boundary may open the body or follow a preamble after CRLF.
                if self._at_start:
                    if len(buf) < len(self._dash) and self._dash.startswith(bytes(buf)):
                        return
                    self._at_start = False
                    if buf.startswith(self._dash):
                        del buf[:len(self._dash)]
                        self._state = self._AFTER
                        continue
                k = buf.find(self._delim)
                if k < 0:
                    keep = len(self._delim) - 1
                    if len(buf) > keep:
                        del buf[:len(buf) - keep]
                    return
                del buf[:k + len(self._delim)]
                self._state = self._AFTER
            elif self._state == self._AFTER:
                # After a boundary: "--" closes the body; otherwise optional LWSP and CRLF.
                if len(buf) < 2:
                    return
                if buf[:2] == b"--":
                    del buf[:]
                    self._state = self._END
                    return
                k = buf.find(b"\r\n")
                if k < 0:
                    if len(buf) > 64:
                        raise MalformedUploadError("garbage after a multipart boundary")
                    return
                if buf[:k].strip(b" \t"):
                    raise MalformedUploadError("garbage after a multipart boundary")
                del buf[:k + 2]
                self._state = self._HEADERS
            elif self._state == self._HEADERS:
                if buf.startswith(b"\r\n"):
                    k, raw = 0, b""
                else:
                    k = buf.find(b"\r\n\r\n")
                    if k < 0:
                        if len(buf) > MAX_PART_HEADER_BYTES:
                            raise MalformedUploadError("a multipart part's headers are too long")
                        return
                    if k > MAX_PART_HEADER_BYTES:
                        raise MalformedUploadError("a multipart part's headers are too long")
                    raw = bytes(buf[:k])
                    k += 2
                del buf[:k + 2]
                if len(self._parts) >= MAX_PARTS:
                    raise MalformedUploadError(f"the form has more than {MAX_PARTS} parts")
                self._part = self._parse_part_headers(raw)
                self._parts.append(self._part)
                self._state = self._BODY
            elif self._state == self._BODY:
                part = self._part
                k = buf.find(self._delim)
                if k < 0:
                    safe = len(buf) - (len(self._delim) - 1)
                    if safe > 0:
                        self._append(part, buf[:safe])
                        del buf[:safe]
                    return
                self._append(part, buf[:k])
                del buf[:k + len(self._delim)]
                self._state = self._AFTER
            else:
                return

    def _append(self, part: FormPart, data) -> None:
        if part.filename is None and len(part.data) + len(data) > MAX_TEXT_FIELD_BYTES:
            raise MalformedUploadError(f"the text field {part.name[:40]!r} is longer than "
                                       f"{MAX_TEXT_FIELD_BYTES} bytes")
        part.data += data

    @staticmethod
    def _parse_part_headers(raw: bytes) -> FormPart:
        headers: dict[str, str] = {}
        for line in raw.split(b"\r\n"):
            if not line:
                continue
            if line[:1] in b" \t":
                raise MalformedUploadError("folded multipart header lines are not supported")
            name, sep, value = line.partition(b":")
            if not sep or not name.strip() or name != name.strip():
                raise MalformedUploadError(f"malformed multipart header line {line[:60]!r}")
            key = name.decode("latin-1").lower()
            headers.setdefault(key, value.decode("utf-8", "replace").strip())
        disposition = headers.get("content-disposition")
        if disposition is None:
            raise MalformedUploadError("a multipart part has no Content-Disposition header")
        kind, params = _split_params(disposition)
        if kind != "form-data" or "name" not in params:
            raise MalformedUploadError("a multipart part is not 'form-data' with a name")
        ctype = headers.get("content-type")
        return FormPart(params["name"], params.get("filename"),
                        _split_params(ctype)[0] if ctype else None)


def parse_form(chunks: Iterable[bytes], boundary: bytes, max_bytes: int = DEFAULT_MAX_BYTES,
               file_field: str = PHOTO_FIELD) -> FormUpload:
    """Parse a whole multipart/form-data body given as chunks (see :class:`MultipartParser`)."""
    parser = MultipartParser(boundary, max_bytes, file_field)
    for chunk in chunks:
        parser.feed(chunk)
    return parser.close()


# --------------------------------------------------------------------------- content checks


@dataclass(frozen=True)
class ImageKind:
    name: str               # "jpeg", "png", "heic"
    extension: str          # stored file's extension, chosen by the server
    content_type: str
    extensions: frozenset   # file-name extensions that agree with the content
    types: frozenset        # declared content types that agree with the content


JPEG = ImageKind("jpeg", "jpg", "image/jpeg", frozenset({"jpg", "jpeg", "jpe", "jfif"}),
                 frozenset({"image/jpeg", "image/jpg", "image/pjpeg"}))
PNG = ImageKind("png", "png", "image/png", frozenset({"png"}), frozenset({"image/png"}))
HEIC = ImageKind("heic", "heic", "image/heic", frozenset({"heic", "heif", "hif"}),
                 frozenset({"image/heic", "image/heif", "image/heic-sequence", "image/heif-sequence"}))
IMAGE_KINDS = (JPEG, PNG, HEIC)

#: Declared types that make no claim (some browsers send these for camera files).
NEUTRAL_TYPES = frozenset({"application/octet-stream", ""})
HEIC_BRANDS = frozenset({b"heic", b"heix", b"mif1"})


@dataclass(frozen=True)
class ImageInfo:
    """What the content check found: the kind, pixel size (None for HEIC, not decoded), byte size."""

    kind: ImageKind
    width: int | None
    height: int | None
    size: int
    decoded: bool


def sniff_kind(data: bytes) -> ImageKind | None:
    """The image kind named by the magic bytes (:func:`core.io.sniff.sniff`, the project's one
    table), or None when they name no kind the endpoint takes."""
    from core.io import sniff
    found = sniff.sniff(data)
    if found is sniff.ISOBMFF and len(data) < 12:
        return None
    return {sniff.JPEG: JPEG, sniff.PNG: PNG, sniff.ISOBMFF: HEIC}.get(found)


def _describe(data: bytes) -> str:
    head = data[:16]
    if not data:
        return "an empty file"
    if head.lstrip()[:1] in (b"<", b"{", b"["):
        return "text (HTML, XML or JSON)"
    if head[:2] == b"MZ" or head[:4] == b"\x7fELF":
        return "a program"
    if head[:4] == b"%PDF":
        return "a PDF document"
    from core.io import sniff
    other = sniff.sniff(data)
    if other is not None and other is not sniff.PLY:
        return f"a {other.label} image, a format the station does not take from a phone"
    if head[:4] in (b"GIF8",) or head[:4] == b"RIFF":
        return "an image format the station does not take (GIF or WebP)"
    return f"unknown content starting with {head[:8].hex(' ')}"


def validate_image(data: bytes, filename: str | None = None, content_type: str | None = None, *,
                   max_pixels: int = DEFAULT_MAX_PIXELS) -> ImageInfo:
    """Check that ``data`` is a real JPEG, PNG or HEIC image and that the client's claims agree.

    JPEG and PNG are decoded with Pillow (every JPEG scan is entropy-decoded, at 1/8 scale; truncated
    or corrupt files fail); HEIC, which Pillow cannot decode here, is checked structurally: an
    ``ftyp`` box with a heic/heix/mif1 brand, then a well-formed chain of top-level boxes that
    includes ``meta``.

    Raises
    ------
    UnsupportedMediaError
        Not one of those formats; corrupt or truncated; more than ``max_pixels`` pixels; or a file
        name extension / declared Content-Type that names something else.
    """
    kind = sniff_kind(data)
    if kind is None:
        raise UnsupportedMediaError(f"the upload is {_describe(data)}, not a JPEG, PNG or HEIC photo")
    _check_claims(kind, filename, content_type)
    if kind is HEIC:
        _check_heif(data)
        return ImageInfo(kind, None, None, len(data), decoded=False)
    width, height = _decode(kind, data, max_pixels)
    return ImageInfo(kind, width, height, len(data), decoded=True)


def _check_claims(kind: ImageKind, filename: str | None, content_type: str | None) -> None:
    ctype = (content_type or "").strip().lower()
    if ctype not in NEUTRAL_TYPES and ctype not in kind.types:
        raise UnsupportedMediaError(f"the upload says it is {ctype[:60]!r} but its content is "
                                    f"{kind.name.upper()}; refused as misleading")
    if filename:
        base = filename.replace("\\", "/").rsplit("/", 1)[-1]
        if "." in base.strip("."):
            ext = base.rsplit(".", 1)[-1].strip().lower()
            if ext not in kind.extensions:
                raise UnsupportedMediaError(f"the file is named '.{ext[:20]}' but its content is "
                                            f"{kind.name.upper()}; refused as misleading")


def _decode(kind: ImageKind, data: bytes, max_pixels: int) -> tuple[int, int]:
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=[kind.name.upper()]) as im:
                width, height = im.size
                if width <= 0 or height <= 0 or width * height > max_pixels:
                    raise UnsupportedMediaError(
                        f"the {kind.name.upper()} is {width} x {height} pixels; the limit is "
                        f"{max_pixels} pixels")
                if kind is JPEG:  # decode every scan, IDCT at 1/8 scale: same check, 1/64 memory
                    im.draft(im.mode, (max(1, width // 8), max(1, height // 8)))
                im.load()
    except UploadError:
        raise
    except Image.DecompressionBombError:
        raise UnsupportedMediaError(f"the {kind.name.upper()} has more pixels than the limit of "
                                    f"{max_pixels}; send a normal phone photo") from None
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError, struct.error, ...
        raise UnsupportedMediaError(f"the {kind.name.upper()} file is corrupt or truncated and "
                                    f"cannot be decoded ({type(exc).__name__}: {str(exc)[:80]})") from None
    return width, height


def _check_heif(data: bytes) -> None:
    def bad(why: str):
        return UnsupportedMediaError(f"the HEIC file is not a valid ISO-BMFF image: {why}")

    n = len(data)
    pos, boxes = 0, []
    while pos < n:
        if n - pos < 8:
            raise bad("truncated box header")
        size = int.from_bytes(data[pos:pos + 4], "big")
        btype = data[pos + 4:pos + 8]
        header = 8
        if size == 1:
            if n - pos < 16:
                raise bad("truncated large box header")
            size = int.from_bytes(data[pos + 8:pos + 16], "big")
            header = 16
        elif size == 0:
            size = n - pos
        if not all(0x20 <= c < 0x7f for c in btype):
            raise bad(f"box type {btype!r} is not printable")
        if size < header or pos + size > n:
            raise bad(f"box {btype.decode('latin-1')!r} runs past the end of the file (truncated?)")
        if not boxes:
            if btype != b"ftyp" or size < 16 or (size - 16) % 4:
                raise bad("the first box is not a well-formed 'ftyp'")
            body = data[pos + 8:pos + size]
            brands = {body[0:4]} | {body[i:i + 4] for i in range(8, len(body), 4)}
            if not brands & HEIC_BRANDS:
                raise bad(f"brand {body[0:4]!r} is not heic, heix or mif1")
        boxes.append(btype)
        pos += size
        if len(boxes) > 4096:
            raise bad("too many top-level boxes")
    if b"meta" not in boxes:
        raise bad("no 'meta' box")


def stored_name(data: bytes, kind: ImageKind) -> tuple[str, str]:
    """``(sha256 hex, file name)`` for an accepted image: the name is ``<sha256>.<ext>``, server-made."""
    digest = hashlib.sha256(data).hexdigest()
    return digest, f"{digest}.{kind.extension}"


def safe_label(text: str | None, limit: int = 80) -> str:
    """A client-provided string made safe for a log line: repr, truncated."""
    if text is None:
        return "-"
    return repr(text[:limit]) + ("..." if len(text) > limit else "")
