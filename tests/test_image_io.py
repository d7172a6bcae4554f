"""Tests of core.io.image_io: resolution rules, format round trips, FVC TIFFs, malformed files.

Files are built in tmp_path; the FVC2002 images are read from ../shared/data.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from core.errors import ImageError, ImageFormatError
from core.image import FingerImage, ImageModality
from core.io.image_io import encode_image, read_image, read_image_array, write_image

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FVC_DB1 = DATA / "fvc2002" / "DB1_B" / "101_1.tif"
FVC_DB2 = DATA / "fvc2002" / "DB2_B" / "101_1.tif"
needs_data = pytest.mark.skipif(not FVC_DB1.is_file(), reason=f"{DATA} is not present")

_EXTS = [".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg"]
_LOSSLESS = [".png", ".tif", ".bmp"]
_FIXTURE_OK = [HealthCheck.function_scoped_fixture]


# --------------------------------------------------------------------------- FVC2002


@needs_data
def test_fvc2002_tiff_with_default_ppi():
    im = read_image(FVC_DB1, default_ppi=500, modality=ImageModality.CONTACT)
    assert im.shape == (374, 388)  # (height, width): the file is 388 wide and 374 high
    assert im.pixels.dtype == np.uint8 and im.ppi == 500.0
    assert im.modality is ImageModality.CONTACT
    assert 0 < im.pixels.mean() < 255
    with Image.open(FVC_DB1) as ref:
        np.testing.assert_array_equal(im.pixels, np.asarray(ref))


@needs_data
def test_fvc2002_tiff_without_ppi_says_to_pass_ppi():
    with pytest.raises(ImageFormatError, match=r"101_1\.tif.*stores no resolution.*--ppi"):
        read_image(FVC_DB1)
    assert read_image(FVC_DB2, default_ppi=569).shape == (560, 296)
    assert read_image(FVC_DB1, ppi=512).ppi == 512.0
    pixels, ppi = read_image_array(FVC_DB1)
    assert pixels.shape == (374, 388) and ppi is None


# --------------------------------------------------------------------------- round trips


def _smooth(h: int, w: int, a: float, b: float, colour: bool) -> np.ndarray:
    """A low-frequency test image (JPEG reproduces it closely)."""
    y, x = np.mgrid[0:h, 0:w]
    grey = 128 + 90 * np.sin(a * x / w * np.pi) * np.cos(b * y / h * np.pi)
    img = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    return np.dstack([img, img[:, ::-1], 255 - img]) if colour else img


@settings(max_examples=40, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(data=st.data(), ext=st.sampled_from(_LOSSLESS + [".tiff"]), colour=st.booleans(),
       ppi=st.one_of(st.integers(1, 20000), st.sampled_from([500.5, 569.3, 1000.1, 96.0]), st.none()))
def test_lossless_round_trip_keeps_pixels_and_ppi(tmp_path, data, ext, colour, ppi):
    shape = data.draw(st.tuples(st.integers(1, 40), st.integers(1, 40)))
    pixels = data.draw(hnp.arrays(np.uint8, shape + ((3,) if colour else ())))
    path = tmp_path / f"im{ext}"
    write_image(path, pixels, ppi=ppi)
    assert path.read_bytes() == encode_image(pixels, ext, ppi=ppi)
    back, got_ppi = read_image_array(path)
    np.testing.assert_array_equal(back, pixels)
    assert got_ppi == (None if ppi is None else float(ppi))


@settings(max_examples=25, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(ext=st.sampled_from([".jpg", ".jpeg"]), colour=st.booleans(), ppi=st.integers(1, 65535),
       h=st.integers(16, 64), w=st.integers(16, 64), a=st.floats(0.5, 2), b=st.floats(0.5, 2),
       quality=st.integers(80, 95))
def test_jpeg_round_trip_keeps_ppi_shape_and_approximate_pixels(tmp_path, ext, colour, ppi, h, w,
                                                                 a, b, quality):
    pixels = _smooth(h, w, a, b, colour)
    path = tmp_path / f"im{ext}"
    write_image(path, pixels, ppi=ppi, quality=quality)
    assert path.read_bytes() == encode_image(pixels, "jpeg", ppi=ppi, quality=quality)
    back, got_ppi = read_image_array(path)
    assert got_ppi == float(ppi) and back.shape == pixels.shape
    assert np.abs(back.astype(int) - pixels).mean() < 3.0


@pytest.mark.parametrize("ext", _EXTS)
def test_finger_image_round_trip_through_read_image(tmp_path, ext):
    im = FingerImage(_smooth(30, 20, 1.0, 2.0, False), ppi=500)
    path = tmp_path / f"f{ext}"
    write_image(path, im)
    back = read_image(path, modality=ImageModality.CONTACTLESS)
    assert back.ppi == 500.0 and back.shape == (30, 20)
    assert back.modality is ImageModality.CONTACTLESS
    assert np.abs(back.pixels.astype(int) - im.pixels).max() <= (0 if ext in _LOSSLESS + [".tiff"] else 8)


@pytest.mark.parametrize("ext", _EXTS)
def test_encoding_is_deterministic_and_writes_leave_no_temporary(tmp_path, ext):
    pixels = _smooth(25, 31, 2.0, 1.0, True)
    assert encode_image(pixels, ext, ppi=500) == encode_image(pixels.copy(), ext, ppi=500)
    write_image(tmp_path / f"a{ext}", pixels, ppi=500)
    assert [p.name for p in tmp_path.iterdir()] == [f"a{ext}"]


@pytest.mark.parametrize("ext", _EXTS)
def test_written_file_without_ppi_has_no_resolution(tmp_path, ext):
    path = tmp_path / f"n{ext}"
    write_image(path, np.full((4, 5), 7, np.uint8))
    with pytest.raises(ImageFormatError, match="no resolution"):
        read_image(path)
    assert read_image(path, default_ppi=700).ppi == 700.0


# --------------------------------------------------------------------------- resolution rules


def _pil_bytes(im: Image.Image, fmt: str, **options) -> bytes:
    buf = io.BytesIO()
    im.save(buf, format=fmt, **options)
    return buf.getvalue()


def test_file_resolution_wins_over_default_and_explicit_ppi_wins_over_file(tmp_path):
    path = tmp_path / "r.png"
    write_image(path, np.zeros((3, 3), np.uint8), ppi=1000)
    assert read_image(path, default_ppi=500).ppi == 1000.0
    assert read_image(path, ppi=250).ppi == 250.0


@pytest.mark.parametrize("fmt", ["PNG", "TIFF", "BMP", "JPEG"])
def test_unequal_x_and_y_resolution_is_an_error(tmp_path, fmt):
    path = tmp_path / f"u.{fmt.lower()}"
    path.write_bytes(_pil_bytes(Image.new("L", (4, 4), 100), fmt, dpi=(500, 400)))
    with pytest.raises(ImageFormatError, match=r"u\..*resolution differ \(500 vs 400 ppi\)"):
        read_image(path)
    with pytest.raises(ImageFormatError, match="differ"):
        read_image_array(path)
    assert read_image(path, ppi=500).ppi == 500.0


def test_tiff_resolution_in_centimetres_and_without_unit(tmp_path):
    im = Image.new("L", (4, 4), 1)
    path = tmp_path / "cm.tif"
    path.write_bytes(_pil_bytes(im, "TIFF", resolution_unit=3, x_resolution=200, y_resolution=200))
    assert read_image(path).ppi == 508.0
    path.write_bytes(_pil_bytes(im, "TIFF", resolution_unit=1, x_resolution=2, y_resolution=2))
    with pytest.raises(ImageFormatError, match="no resolution"):
        read_image(path)


def test_jpeg_jfif_density_in_dots_per_centimetre(tmp_path):
    data = bytearray(encode_image(np.zeros((8, 8), np.uint8), "jpeg", ppi=200))
    assert data[6:11] == b"JFIF\x00" and data[13] == 1  # APP0: units byte, then X/Y density
    data[13] = 2  # the same density, now in dots per centimetre
    path = tmp_path / "cm.jpg"
    path.write_bytes(bytes(data))
    assert read_image(path).ppi == 508.0


def test_jpeg_exif_resolution_is_ignored(tmp_path):
    exif = Image.Exif()
    exif[0x011A], exif[0x011B], exif[0x0128] = 72.0, 72.0, 2
    path = tmp_path / "phone.jpg"
    im = Image.new("RGB", (6, 4), (10, 200, 30))
    path.write_bytes(_pil_bytes(im, "JPEG", exif=exif.tobytes()))
    pixels, ppi = read_image_array(path)
    assert pixels.shape == (4, 6, 3) and ppi is None


def test_invalid_ppi_arguments():
    arr = np.zeros((2, 2), np.uint8)
    for bad in (0, -5, float("nan"), float("inf"), "many"):
        with pytest.raises(ImageError):
            encode_image(arr, "png", ppi=bad)
    with pytest.raises(ImageFormatError, match="whole pixels per inch"):
        encode_image(arr, "jpeg", ppi=500.5)
    with pytest.raises(ImageError, match="contradicts"):
        encode_image(FingerImage(arr, ppi=500), "png", ppi=400)


# --------------------------------------------------------------------------- pixel conversions


@pytest.mark.parametrize("fmt", ["PNG", "TIFF"])
def test_16_bit_grey_scaled_to_8_bit(tmp_path, fmt):
    values = np.array([[0, 128, 129, 257], [32896, 65278, 65407, 65535]], dtype=np.uint16)
    path = tmp_path / f"d.{fmt.lower()}"
    path.write_bytes(_pil_bytes(Image.fromarray(values), fmt, dpi=(500, 500)))
    im = read_image(path)
    np.testing.assert_array_equal(im.pixels, [[0, 0, 1, 1], [128, 254, 255, 255]])
    pixels, ppi = read_image_array(path)
    assert pixels.shape == (2, 4) and ppi == 500.0


def test_colour_and_alpha_converted_to_grey(tmp_path):
    rgb = _smooth(10, 12, 1.0, 1.0, True)
    path = tmp_path / "c.png"
    write_image(path, rgb, ppi=500)
    expect = np.asarray(Image.fromarray(rgb).convert("L"))
    np.testing.assert_array_equal(read_image(path).pixels, expect)
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 9, np.uint8)])
    path.write_bytes(_pil_bytes(Image.fromarray(rgba), "PNG", dpi=(500, 500)))
    np.testing.assert_array_equal(read_image(path).pixels, expect)
    pixels, _ = read_image_array(path)
    np.testing.assert_array_equal(pixels, rgb)
    palette = Image.fromarray(rgb).quantize(8)
    path.write_bytes(_pil_bytes(palette, "PNG"))
    assert read_image_array(path)[0].shape == (10, 12, 3)
    assert read_image(path, ppi=500).shape == (10, 12)


def test_exif_orientation_is_applied(tmp_path):
    pixels = np.zeros((4, 6, 3), np.uint8)
    pixels[0, 0] = 255  # a white top-left corner
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise when displayed
    path = tmp_path / "o.png"
    path.write_bytes(_pil_bytes(Image.fromarray(pixels), "PNG", exif=exif.tobytes()))
    up, _ = read_image_array(path)
    assert up.shape == (6, 4, 3) and up[0, -1, 0] == 255


def test_write_rejects_wrong_arrays_and_extensions(tmp_path):
    with pytest.raises(ImageError, match="uint8"):
        write_image(tmp_path / "a.png", np.zeros((3, 3), np.uint16))
    with pytest.raises(ImageError, match=r"\(H, W, 3\)"):
        write_image(tmp_path / "a.png", np.zeros((3, 3, 4), np.uint8))
    with pytest.raises(ImageFormatError, match=r"a\.gif.*unknown image extension"):
        write_image(tmp_path / "a.gif", np.zeros((3, 3), np.uint8))
    with pytest.raises(ImageFormatError, match="unknown image format"):
        encode_image(np.zeros((3, 3), np.uint8), "webp", ppi=None)
    with pytest.raises(ImageError, match="quality"):
        encode_image(np.zeros((3, 3), np.uint8), "jpg", ppi=None, quality=0)
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- malformed files


@pytest.mark.parametrize("ext", _EXTS)
def test_empty_file(tmp_path, ext):
    path = tmp_path / f"empty{ext}"
    path.write_bytes(b"")
    with pytest.raises(ImageFormatError, match=rf"empty\{ext}.*empty"):
        read_image(path, ppi=500)


def test_non_image_with_png_name(tmp_path):
    path = tmp_path / "upload.png"
    path.write_bytes(b"<html><body>502 Bad Gateway</body></html>\n")
    with pytest.raises(ImageFormatError, match=r"upload\.png.*not an image"):
        read_image(path, ppi=500)
    with pytest.raises(ImageFormatError, match="not an image"):
        read_image_array(path)


@pytest.mark.parametrize("ext", _EXTS)
def test_truncated_file(tmp_path, ext):
    data = encode_image(_smooth(64, 64, 3.0, 2.0, True), ext, ppi=500)
    path = tmp_path / f"cut{ext}"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageFormatError, match=rf"cut\{ext}.*truncated or corrupt"):
        read_image(path)


@pytest.mark.parametrize("cut", [1, 12, 13, 20])
def test_png_cut_in_its_last_chunks_is_truncated(tmp_path, cut):
    data = encode_image(_smooth(16, 16, 1.0, 1.0, False), "png", ppi=500)
    path = tmp_path / "end.png"
    path.write_bytes(data[:-cut])
    with pytest.raises(ImageFormatError, match=r"end\.png.*truncated or corrupt"):
        read_image(path)


def test_missing_file_is_a_typed_error(tmp_path):
    with pytest.raises(ImageFormatError, match="cannot read"):
        read_image(tmp_path / "absent.png", ppi=500)


@settings(max_examples=60, deadline=None, suppress_health_check=_FIXTURE_OK)
@given(cut=st.integers(0, 2000), junk=st.binary(max_size=64))
def test_damaged_png_never_escapes_as_untyped_error(tmp_path, cut, junk):
    data = encode_image(_smooth(32, 32, 2.0, 2.0, False), "png", ppi=500)
    path = tmp_path / "d.png"
    path.write_bytes(data[:cut] + junk)
    try:
        im = read_image(path)
    except ImageFormatError:
        return
    assert im.pixels.dtype == np.uint8
