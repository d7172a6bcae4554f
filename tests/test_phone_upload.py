"""Tests of drivers/phone/upload.py without a socket: tokens, lengths, the multipart parser, image checks.

Property tests (hypothesis) for the parser and the content checks; FPSTATION_FUZZ=1 runs 10,000+ inputs each.
"""
from __future__ import annotations

import io
import os
import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from drivers.errors import DriverError, ProtocolError
from drivers.phone.emulator import build_form, phantom_photos
from drivers.phone.upload import (HEIC, JPEG, PNG, LengthRequiredError, MalformedUploadError,
                                  MultipartParser, UnsupportedMediaError, UploadError,
                                  UploadTooLargeError, check_token_format, declared_length,
                                  iter_body, multipart_boundary, new_token, parse_form, sniff_kind,
                                  stored_name, token_matches, validate_image)

FUZZ = os.environ.get("FPSTATION_FUZZ") == "1"
NORMAL = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
HEAVY = settings(max_examples=10_000, deadline=None, suppress_health_check=list(HealthCheck))
fuzz_only = pytest.mark.skipif(not FUZZ, reason="set FPSTATION_FUZZ=1 for the 10,000-input fuzz runs")


@pytest.fixture(scope="module")
def phone_jpeg() -> bytes:
    return phantom_photos(seed=11, count=1)[0]


def _png(w: int = 32, h: int = 24) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (200, 120, 90)).save(buf, "PNG")
    return buf.getvalue()


def _jpeg(w: int = 32, h: int = 24) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (200, 120, 90)).save(buf, "JPEG")
    return buf.getvalue()


def _box(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", 8 + len(body)) + kind + body


def _heic(major: bytes = b"heic", compatible=(b"mif1", b"heic"), with_meta: bool = True) -> bytes:
    ftyp = _box(b"ftyp", major + b"\x00\x00\x00\x00" + b"".join(compatible))
    meta = _box(b"meta", b"\x00\x00\x00\x00" + _box(b"hdlr", b"\x00" * 8 + b"pict" + b"\x00" * 13))
    return ftyp + (meta if with_meta else b"") + _box(b"mdat", b"\x00\x01\x02\x03" * 8)


# --------------------------------------------------------------------------- errors and tokens


def test_upload_errors_are_protocol_errors_with_statuses():
    assert issubclass(UploadError, ProtocolError) and issubclass(UploadError, DriverError)
    assert (UploadTooLargeError.status, UnsupportedMediaError.status, MalformedUploadError.status,
            LengthRequiredError.status) == (413, 415, 400, 411)


def test_tokens():
    t = new_token()
    assert len(t) == 32 and check_token_format(t) == t and t != new_token()
    assert token_matches(t, t)
    assert not token_matches(None, t)
    assert not token_matches("", t)
    assert not token_matches(t[:-1], t)
    assert not token_matches(t + "x", t)
    assert not token_matches("\udcff" + t[1:], t)      # undecodable query bytes: no crash
    for bad in ("short", "x" * 129, "has space x", "ümlautsss", "a/b/c/d/e"):
        with pytest.raises(UploadError):
            check_token_format(bad)


# --------------------------------------------------------------------------- headers


def test_declared_length_decides_before_reading():
    assert declared_length("10", None, 100) == 10
    assert declared_length(None, "chunked", 100) is None
    with pytest.raises(UploadTooLargeError, match="limit is 100 bytes"):
        declared_length("101", None, 100)
    with pytest.raises(UploadTooLargeError):
        declared_length("9" * 19, None, 100)
    with pytest.raises(LengthRequiredError):
        declared_length(None, None, 100)
    for bad in ("-1", "1e3", "", " ", "0x10", "9" * 20, "1,2"):
        with pytest.raises(MalformedUploadError):
            declared_length(bad, None, 100)
    with pytest.raises(MalformedUploadError, match="only one"):
        declared_length("10", "chunked", 100)
    with pytest.raises(MalformedUploadError, match="Transfer-Encoding"):
        declared_length(None, "gzip, chunked", 100)


def test_boundary_from_content_type():
    assert multipart_boundary("multipart/form-data; boundary=abc") == b"abc"
    assert multipart_boundary('Multipart/Form-Data; charset=utf-8; boundary="a b:c"') == b"a b:c"
    with pytest.raises(UnsupportedMediaError):
        multipart_boundary("image/jpeg")
    with pytest.raises(UnsupportedMediaError):
        multipart_boundary(None)
    for bad in ("multipart/form-data", "multipart/form-data; boundary=", 
                "multipart/form-data; boundary=" + "a" * 71, "multipart/form-data; boundary=a\x00b"):
        with pytest.raises(MalformedUploadError):
            multipart_boundary(bad)


@NORMAL
@given(st.text(max_size=200))
def test_boundary_parser_raises_only_upload_errors(text):
    try:
        b = multipart_boundary(text)
    except UploadError:
        return
    assert 1 <= len(b) <= 70


# --------------------------------------------------------------------------- body reading


def test_iter_body_content_length_and_truncation():
    assert b"".join(iter_body(io.BytesIO(b"abcdef"), 6, 100, chunk_size=2)) == b"abcdef"
    with pytest.raises(MalformedUploadError, match="ended after 3 of the 6 bytes"):
        b"".join(iter_body(io.BytesIO(b"abc"), 6, 100))


def test_iter_body_chunked_limit_is_enforced_while_reading():
    body = b"4\r\nabcd\r\n3;ext=1\r\nefg\r\n0\r\nTrailer: x\r\n\r\n"
    assert b"".join(iter_body(io.BytesIO(body), None, 100)) == b"abcdefg"
    endless = io.BytesIO(b"".join(b"400\r\n" + b"x" * 1024 + b"\r\n" for _ in range(50)))
    got = 0
    with pytest.raises(UploadTooLargeError, match="chunked upload exceeds"):
        for block in iter_body(endless, None, 4096):
            got += len(block)
    assert got <= 4096 and endless.tell() < 6 * 1029     # stopped reading at the limit
    for bad in (b"zz\r\n", b"4\r\nab", b"4\r\nabcdXY", b"", b"-1\r\n", b" \r\n", b"4" * 2000):
        with pytest.raises(MalformedUploadError):
            b"".join(iter_body(io.BytesIO(bad), None, 100))


@NORMAL
@given(st.binary(max_size=400))
def test_iter_body_chunked_raises_only_upload_errors(data):
    try:
        out = b"".join(iter_body(io.BytesIO(data), None, 256))
    except UploadError:
        return
    assert len(out) <= 256


# --------------------------------------------------------------------------- multipart parser


def _feed_split(body: bytes, boundary: bytes, cuts: list[int], max_bytes: int = 1 << 20):
    parser = MultipartParser(boundary, max_bytes)
    last = 0
    for c in sorted(set(min(max(c, 0), len(body)) for c in cuts)) + [len(body)]:
        parser.feed(body[last:c])
        last = c
    return parser.close()


def _outcome(fn):
    try:
        up = fn()
    except UploadError as exc:
        return type(exc)
    return (up.data, up.filename, up.content_type, up.fields)


def test_parser_reads_a_browser_form(phone_jpeg):
    body, ctype = build_form(phone_jpeg, filename="IMG_0001.JPG", content_type="image/jpeg",
                             fields={"step": "photo-left"})
    up = parse_form([body], multipart_boundary(ctype))
    assert up.data == phone_jpeg and up.filename == "IMG_0001.JPG"
    assert up.content_type == "image/jpeg" and up.fields == {"step": "photo-left"}


def test_parser_errors_name_the_problem(phone_jpeg):
    body, ctype = build_form(phone_jpeg)
    b = multipart_boundary(ctype)
    with pytest.raises(MalformedUploadError, match="incomplete"):
        parse_form([body[:-10]], b)
    with pytest.raises(UploadTooLargeError):
        parse_form([body], b, max_bytes=len(body) - 1)
    other, _ = build_form(phone_jpeg, field_name="file", boundary=b.decode())
    with pytest.raises(MalformedUploadError, match="no field named 'photo'"):
        parse_form([other], b)
    two = body.replace(b"--" + b + b"--", b"--" + b + body.split(b"--" + b, 2)[1] + b"--" + b + b"--")
    with pytest.raises(MalformedUploadError, match="2 fields named 'photo'"):
        parse_form([two], b)
    no_disp = b"--B\r\nContent-Type: image/jpeg\r\n\r\nxx\r\n--B--\r\n"
    with pytest.raises(MalformedUploadError, match="Content-Disposition"):
        parse_form([no_disp], b"B")
    big_headers = b"--B\r\nX: " + b"a" * 9000 + b"\r\n\r\nxx\r\n--B--\r\n"
    with pytest.raises(MalformedUploadError, match="too long"):
        parse_form([big_headers], b"B")
    many = b"".join(b"--B\r\nContent-Disposition: form-data; name=\"f%d\"\r\n\r\nv\r\n" % i
                    for i in range(20)) + b"--B--\r\n"
    with pytest.raises(MalformedUploadError, match="more than 16 parts"):
        parse_form([many], b"B")


def test_parser_limit_is_enforced_on_every_feed():
    parser = MultipartParser(b"B", max_bytes=1000)
    parser.feed(b"--B\r\nContent-Disposition: form-data; name=\"photo\"; filename=\"a\"\r\n\r\n")
    with pytest.raises(UploadTooLargeError):
        for _ in range(100):
            parser.feed(b"\xff" * 100)


@NORMAL
@given(data=st.binary(max_size=3000),
       filename=st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=40),
       fields=st.dictionaries(st.text("abcdefghij", min_size=1, max_size=5),
                              st.text(st.characters(blacklist_categories=("Cs",)), max_size=30),
                              max_size=3),
       cuts=st.lists(st.integers(0, 4000), max_size=12))
def test_parser_round_trip_under_any_split(data, filename, fields, cuts):
    fields.pop("photo", None)
    body, ctype = build_form(data, filename=filename, content_type="image/jpeg", fields=fields)
    up = _feed_split(body, multipart_boundary(ctype), cuts)
    assert up.data == data and up.filename == filename and up.content_type == "image/jpeg"
    assert up.fields == fields


@NORMAL
@given(body=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 2000), max_size=8))
def test_parser_on_garbage_raises_only_upload_errors(body, cuts):
    whole = _outcome(lambda: parse_form([body], b"Bnd", max_bytes=1500))
    split = _outcome(lambda: _feed_split(body, b"Bnd", cuts, max_bytes=1500))
    assert whole == split   # the same answer however the body was read
    assert isinstance(whole, tuple) or issubclass(whole, UploadError)


_TEMPLATE, _ = build_form(b"\xff\xd8\xffDATA", boundary="Bnd", fields={"step": "photo-left"})


@NORMAL
@given(st.data())
def test_parser_on_mutated_forms_raises_only_upload_errors(data):
    body = bytearray(_TEMPLATE)
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "insert", "delete", "dup"]))
        i = data.draw(st.integers(0, max(0, len(body) - 1)))
        if op == "flip" and body:
            body[i] = data.draw(st.integers(0, 255))
        elif op == "insert":
            body[i:i] = data.draw(st.sampled_from([b"\r\n", b"--", b"--Bnd", b"\r\n--Bnd", b"\"", b";",
                                                   b"\r\n\r\n", b"\x00"]))
        elif op == "delete":
            del body[i:i + data.draw(st.integers(1, 10))]
        else:
            body[i:i] = body[i:i + data.draw(st.integers(1, 40))]
    cuts = data.draw(st.lists(st.integers(0, len(body)), max_size=6))
    whole = _outcome(lambda: parse_form([bytes(body)], b"Bnd"))
    assert whole == _outcome(lambda: _feed_split(bytes(body), b"Bnd", cuts))


@fuzz_only
@HEAVY
@given(body=st.binary(max_size=4000), cuts=st.lists(st.integers(0, 4000), max_size=8))
def test_fuzz_parser_10k(body, cuts):
    body = _TEMPLATE[:len(body) % len(_TEMPLATE)] + body
    assert _outcome(lambda: parse_form([body], b"Bnd")) == _outcome(lambda: _feed_split(body, b"Bnd", cuts))


# --------------------------------------------------------------------------- content checks


def test_real_phone_jpeg_and_png_are_accepted(phone_jpeg):
    info = validate_image(phone_jpeg, "IMG_0001.JPG", "image/jpeg")
    assert info.kind is JPEG and (info.width, info.height) == (480, 640) and info.decoded
    assert validate_image(phone_jpeg, None, None).kind is JPEG
    assert validate_image(phone_jpeg, "blob", "application/octet-stream").kind is JPEG
    info = validate_image(_png(), "x.png", "image/png")
    assert info.kind is PNG and (info.width, info.height) == (32, 24)


def test_misleading_names_and_types_are_refused(phone_jpeg):
    for name in ("photo.png", "photo.exe", "photo.html", "../../etc/x.gif", "a.jpg.php"):
        with pytest.raises(UnsupportedMediaError, match="misleading"):
            validate_image(phone_jpeg, name, "image/jpeg")
    for ctype in ("image/png", "text/html", "image/heic"):
        with pytest.raises(UnsupportedMediaError, match="misleading"):
            validate_image(phone_jpeg, "photo.jpg", ctype)
    with pytest.raises(UnsupportedMediaError, match="misleading"):
        validate_image(_png(), "photo.jpg", None)


def test_non_images_and_broken_images_are_refused(phone_jpeg):
    cases = {b"": "empty", b"<html><body>hi</body></html>": "text", b"MZ\x90\x00" + b"\x00" * 60: "program",
             b"%PDF-1.4 ...": "PDF", b"GIF89a" + b"\x00" * 20: "does not take",
             phone_jpeg[:len(phone_jpeg) // 2]: "corrupt or truncated",
             b"\xff\xd8\xff" + b"\x00" * 100: "corrupt", _png()[:40]: "corrupt"}
    for data, words in cases.items():
        with pytest.raises(UnsupportedMediaError, match=words):
            validate_image(data, "photo.jpg" if data[:1] == b"\xff" else None, None)


def test_decompression_bomb_is_refused():
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))
    bomb = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    with pytest.raises(UnsupportedMediaError, match="limit of"):
        validate_image(bomb, "bomb.png", "image/png")
    with pytest.raises(UnsupportedMediaError, match="limit is 100 pixels"):
        validate_image(_png(), None, None, max_pixels=100)


def test_heic_is_checked_structurally():
    info = validate_image(_heic(), "IMG_0001.HEIC", "image/heic")
    assert info.kind is HEIC and not info.decoded and info.width is None
    assert validate_image(_heic(b"mif1", (b"mif1", b"heic")), "x.heif", "image/heif").kind is HEIC
    bad = {_heic(b"avif", (b"avif",)): "brand", _heic(b"isom", (b"mp41",)): "brand",
           _heic(with_meta=False): "no 'meta'", _heic()[:-5]: "past the end", _heic() + b"\x00\x00": "truncated",
           b"\x00\x00\x00\x0cftypheic": "ftyp"}
    for data, words in bad.items():
        with pytest.raises(UnsupportedMediaError, match=words):
            validate_image(data, None, None)
    with pytest.raises(UnsupportedMediaError, match="misleading"):
        validate_image(_heic(), "photo.jpg", None)


_SAMPLES = None


def _samples():
    global _SAMPLES
    if _SAMPLES is None:
        _SAMPLES = [_jpeg(), _png(), _heic()]
    return _SAMPLES


@NORMAL
@given(st.data())
def test_content_check_raises_only_its_typed_error(data):
    base = bytearray(data.draw(st.sampled_from(_samples())))
    for _ in range(data.draw(st.integers(0, 5))):
        i = data.draw(st.integers(0, len(base)))
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        if op == "flip" and i < len(base):
            base[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del base[i:]
        else:
            base[i:i] = data.draw(st.binary(max_size=16))
    name = data.draw(st.one_of(st.none(), st.text(max_size=20)))
    ctype = data.draw(st.one_of(st.none(), st.sampled_from(["image/jpeg", "image/png", "image/heic", "x/y", ""])))
    try:
        info = validate_image(bytes(base), name, ctype)
    except UnsupportedMediaError:
        return
    assert sniff_kind(bytes(base)) is info.kind


@NORMAL
@given(st.binary(max_size=600))
def test_content_check_on_arbitrary_bytes(data):
    try:
        validate_image(data)
    except UnsupportedMediaError:
        pass


@fuzz_only
@HEAVY
@given(prefix=st.sampled_from([b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n", b"\x00\x00\x00\x18ftypheic"]),
       data=st.binary(max_size=2000))
def test_fuzz_content_check_10k(prefix, data):
    try:
        validate_image(prefix + data)
    except UnsupportedMediaError:
        pass


def test_stored_names_come_from_the_content_only(phone_jpeg):
    digest, name = stored_name(phone_jpeg, JPEG)
    assert name == f"{digest}.jpg" and len(digest) == 64 and "/" not in name
