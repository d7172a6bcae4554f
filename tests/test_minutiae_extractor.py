"""The extractor interface, its registry, real FVC2002 prints, and bad input.

Bad input (empty, constant, tiny, huge, non-image) gives a typed error or an empty list with a reason.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.errors import ImageError, ImageFormatError, InputError, PipelineError
from core.image import FingerImage, ImageModality
from core.io.image_io import read_image
from core.minutia import MinutiaType
import core.minutiae.extractor as extractor_module
from core.minutiae import (ExtractionResult, MinutiaeExtractor, PARAMS_BY_MODALITY,
                           available_extractors, get_extractor, register_extractor)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "fvc2002"
needs_data = pytest.mark.skipif(not (DATA / "DB1_B").is_dir(), reason="FVC2002 data not present")


def fvc(name: str, db: str = "DB1_B", ppi: float = 500.0) -> FingerImage:
    return read_image(DATA / db / f"{name}.tif", default_ppi=ppi, modality=ImageModality.CONTACT)


@pytest.fixture(scope="module")
def result_101_1():
    return get_extractor().extract(fvc("101_1"))


@needs_data
def test_real_print_gives_plausible_minutiae(result_101_1):
    r = result_101_1
    assert r.reason is None
    assert 12 <= len(r.minutiae) <= 80
    assert 6.5 < r.period < 11                      # FVC2002 DB1 ridge period at 500 ppi
    h, w = r.shape
    for m in r.minutiae:
        assert 0 <= m.x < w and 0 <= m.y < h
        assert r.mask[int(m.y), int(m.x)]
        assert 0 <= m.direction < 2 * np.pi and 1 <= m.quality <= 100
    types = {m.type for m in r.minutiae}
    assert types <= {MinutiaType.ENDING, MinutiaType.BIFURCATION} and len(types) == 2
    # minutiae are apart: no two closer than 3 pixels
    xy = np.array([[m.x, m.y] for m in r.minutiae])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + 1e9 * np.eye(len(xy))
    assert d.min() >= 3
    # the foreground is the finger, not the white platen
    assert 0.3 < r.mask.mean() < 0.9
    assert set(r.timings) >= {"segment", "orientation", "enhance", "thin", "minutiae", "total"}


@needs_data
def test_extraction_is_deterministic(result_101_1):
    again = get_extractor().extract(fvc("101_1"))
    assert again.minutiae == result_101_1.minutiae


def _gradient_orientation(pixels: np.ndarray, block: int = 17) -> np.ndarray:
    """Ridge orientation (image angle mod pi) by the textbook gradient structure tensor, made
    here from the raw pixels: independent of the extractor's own orientation estimate."""
    import cv2
    g = cv2.GaussianBlur(pixels.astype(np.float32), (0, 0), 1.5)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)
    k = (block, block)
    gxx, gyy, gxy = (cv2.boxFilter(a, -1, k) for a in (gx * gx, gy * gy, gx * gy))
    return (0.5 * np.arctan2(2 * gxy, gxx - gyy) + np.pi / 2) % np.pi   # ridges across gradients


@needs_data
def test_minutia_directions_follow_the_ridge_flow(result_101_1):
    """Each direction is parallel (mod pi) to the ridge flow measured independently at the
    minutia (101_1: median 1.5 degrees, 90th percentile 4 degrees; random would be 45 / 81)."""
    r = result_101_1
    theta = _gradient_orientation(fvc("101_1").pixels)
    errs = []
    for m in r.minutiae:
        image_angle = -m.direction                  # core.minutia convention -> image angle
        t = theta[int(m.y), int(m.x)]
        errs.append(abs((image_angle - t + np.pi / 2) % np.pi - np.pi / 2))
    assert len(errs) >= 12
    assert np.median(np.rad2deg(errs)) < 10 and np.percentile(np.rad2deg(errs), 90) < 25


@needs_data
def test_resolution_scales_the_parameters():
    """The DB2_B (569 ppi) print measures a longer ridge period in pixels than DB1_B's."""
    r = get_extractor().extract(fvc("101_1", "DB2_B", 569.0))
    assert r.reason is None and len(r.minutiae) >= 12
    assert 7.5 < r.period < 13


@needs_data
def test_bright_ridge_modality_uses_the_3d_parameter_set():
    img = fvc("101_1")
    bright = FingerImage(255 - img.pixels, ppi=500, modality=ImageModality.UNWRAPPED_3D,
                         mask=np.ones(img.shape, bool))
    assert not PARAMS_BY_MODALITY[ImageModality.UNWRAPPED_3D].ridges_dark
    a = get_extractor().extract(img)
    b = get_extractor().extract(bright)
    # the inverted image with the bright-ridge parameters sees the same ridges
    assert abs(len(a.minutiae) - len(b.minutiae)) <= 0.2 * len(a.minutiae)
    assert np.mean(a.skeleton == b.skeleton) > 0.97


@pytest.fixture(autouse=True)
def _restore_registry():
    before = dict(extractor_module._REGISTRY)
    yield
    extractor_module._REGISTRY.clear()
    extractor_module._REGISTRY.update(before)


def test_registry_knows_fpstation_and_accepts_plugins():
    assert "fpstation" in available_extractors()
    with pytest.raises(InputError, match="unknown minutiae extractor"):
        get_extractor("no-such-sdk")

    @register_extractor("test-constant")
    class Constant(MinutiaeExtractor):
        def _extract(self, image):
            return ExtractionResult([], 0.0, "nothing here", image.shape, image.ppi)

    ex = get_extractor("test-constant")
    r = ex.extract(FingerImage(np.zeros((10, 10), np.uint8)))
    assert r.reason == "nothing here" and "total" in r.timings and ex.name == "test-constant"


def test_plugin_failures_become_pipeline_errors():
    @register_extractor("test-broken")
    class Broken(MinutiaeExtractor):
        def _extract(self, image):
            raise IndexError("boom")

    with pytest.raises(PipelineError, match="test-broken"):
        get_extractor("test-broken").extract(FingerImage(np.zeros((10, 10), np.uint8)))


# ---- bad input -------------------------------------------------------------------------------

def test_not_a_finger_image_is_a_typed_error():
    with pytest.raises(ImageError, match="FingerImage"):
        get_extractor().extract(np.zeros((100, 100), np.uint8))


def test_empty_image_is_a_typed_error():
    with pytest.raises(ImageError, match="no pixels"):
        get_extractor().extract(FingerImage(np.zeros((0, 0), np.uint8)))


@pytest.mark.parametrize("value", [0, 128, 255])
def test_constant_image_gives_no_minutiae_and_a_reason(value):
    r = get_extractor().extract(FingerImage(np.full((300, 300), value, np.uint8)))
    assert r.minutiae == [] and "no ridge area" in r.reason and r.quality == 0


def test_tiny_image_gives_no_minutiae_and_a_reason():
    rng = np.random.default_rng(0)
    r = get_extractor().extract(FingerImage(rng.integers(0, 255, (20, 30), dtype=np.uint8)))
    assert r.minutiae == [] and "too small" in r.reason


def test_huge_image_is_refused_quickly_with_a_typed_error():
    px = np.zeros((4000, 5000), np.uint8)          # 20 megapixels
    with pytest.raises(ImageError, match="larger than"):
        get_extractor().extract(FingerImage(px))


def test_noise_is_rated_far_below_a_ridge_pattern():
    """Noise has no ridges: its quality is far below a ridge pattern's (noise 8-9, ridges 99)
    and it gives few minutiae, or none with a reason."""
    rng = np.random.default_rng(3)
    extractor = get_extractor()
    noise = extractor.extract(FingerImage(rng.integers(0, 256, (200, 200), dtype=np.uint8)))
    y, x = np.mgrid[0:200, 0:200].astype(float)
    ridges = np.clip(127 + 100 * np.cos((x + 6 * np.sin(y / 23.0)) * 2 * np.pi / 9.0), 0, 255)
    clean = extractor.extract(FingerImage(ridges.astype(np.uint8)))
    assert noise.quality < 30 < 70 < clean.quality
    assert len(noise.minutiae) < 20
    assert noise.minutiae or noise.reason


def test_non_image_file_is_a_typed_error(tmp_path):
    bad = tmp_path / "finger.tif"
    bad.write_text("this is not an image")
    with pytest.raises(ImageFormatError):
        read_image(bad, default_ppi=500)


def test_a_pattern_finer_than_ridges_is_not_a_fingerprint():
    """A one-pixel checkerboard leaves the ridge filters only numerical noise: no minutiae,
    said as such (before, the noise's random skeleton decided which rule refused it)."""
    y, x = np.mgrid[0:300, 0:300]
    checker = ((x + y) % 2 * 255).astype(np.uint8)
    r = get_extractor().extract(FingerImage(checker))
    assert r.minutiae == [] and "no ridges at the ridge period" in r.reason


@needs_data
def test_far_more_candidates_than_a_finger_has_is_not_a_fingerprint():
    from dataclasses import replace
    from core.minutiae.extractor import CONTACT, FpstationExtractor

    img = fvc("101_1")
    assert FpstationExtractor().extract(img).minutiae
    r = FpstationExtractor(replace(CONTACT, max_candidates=20)).extract(img)
    assert r.minutiae == [] and "candidates" in r.reason


@needs_data
def test_the_minutiae_count_is_capped_best_quality_first():
    from dataclasses import replace
    from core.minutiae.extractor import CONTACT, FpstationExtractor

    img = fvc("101_1")
    full = FpstationExtractor().extract(img).minutiae
    capped = FpstationExtractor(replace(CONTACT, max_minutiae=5)).extract(img).minutiae
    assert len(capped) == 5
    assert sorted(m.quality for m in capped) == sorted(m.quality for m in full)[-5:]


@needs_data
def test_holes_in_a_3d_mask_get_no_minutiae_near_them():
    img = fvc("101_1")
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w]
    hole = (yy - 190) ** 2 + (xx - 190) ** 2 < 40 ** 2
    bright = FingerImage(255 - img.pixels, ppi=500, modality=ImageModality.UNWRAPPED_3D,
                         mask=~hole)
    r = get_extractor().extract(bright)
    assert len(r.minutiae) >= 10
    assert not r.mask[hole].any()
    d = np.array([np.hypot(m.x - 190, m.y - 190) for m in r.minutiae])
    border = PARAMS_BY_MODALITY[ImageModality.UNWRAPPED_3D].border
    assert d.min() >= 40 + border - 1             # the border rule applies at the hole's rim


@pytest.mark.parametrize("ppi", [72.0, 96.0, 5000.0])
def test_implausible_resolution_gives_a_reason(ppi):
    rng = np.random.default_rng(1)
    r = get_extractor().extract(FingerImage(rng.integers(0, 255, (300, 300), dtype=np.uint8),
                                            ppi=ppi))
    assert r.minutiae == [] and "ppi" in r.reason
