"""Measurements used by evaluations, checked on synthetic inputs with known answers."""
from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import ImageError, PointCloudError
from core.measure.ridges import block_ridge_periods, median_ridge_period_mm
from core.measure.surface import median_spacing_mm, relief_peak_to_valley_mm
from core.npzfile import npz_bytes


def grating(period_mm: float, angle: float, ppi: float = 500.0, shape=(256, 256)) -> np.ndarray:
    px = period_mm * ppi / 25.4
    yy, xx = np.mgrid[: shape[0], : shape[1]].astype(float)
    phase = 2 * np.pi * (xx * np.cos(angle) + yy * np.sin(angle)) / px
    return (127.5 + 100 * np.cos(phase)).astype(np.uint8)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.38, 0.6), st.floats(0, np.pi), st.sampled_from([500.0, 569.0]))
def test_period_of_a_grating_is_recovered(period, angle, ppi):
    got = median_ridge_period_mm(grating(period, angle, ppi), ppi=ppi)
    assert got == pytest.approx(period, rel=0.04)


def test_blocks_outside_the_mask_are_ignored():
    img = grating(0.45, 0.3)
    img[:, 128:] = grating(0.9, 1.0)[:, 128:]
    mask = np.zeros(img.shape, bool)
    mask[:, :128] = True
    periods = block_ridge_periods(img, mask)
    assert len(periods) == 8 and np.allclose(periods, 0.45, rtol=0.05)
    assert np.isnan(median_ridge_period_mm(img, np.zeros(img.shape, bool)))
    with pytest.raises(ImageError):
        block_ridge_periods(np.zeros((4, 4, 3)))


def cylinder_with_relief(relief_mm: float, spacing_mm: float = 0.04, radius=8.0, noise=0.0):
    rng = np.random.default_rng(3)
    s = np.arange(-8, 8, spacing_mm)
    theta = np.arange(-0.9, 0.9, spacing_mm / radius)
    ss, tt = np.meshgrid(s, theta)
    arc = tt * radius
    h = relief_mm / 2 * np.cos(2 * np.pi * (arc + 0.3 * ss) / 0.47)
    r = radius + h + rng.normal(0, noise, h.shape)
    return np.stack([r * np.sin(tt), ss, r * np.cos(tt)], axis=-1).reshape(-1, 3)


@pytest.mark.parametrize("relief", [0.03, 0.05, 0.08])
def test_relief_of_a_ridged_cylinder(relief):
    got = relief_peak_to_valley_mm(cylinder_with_relief(relief, noise=0.002))
    assert got == pytest.approx(relief, rel=0.15, abs=0.004)


def test_spacing_of_a_grid():
    pts = cylinder_with_relief(0.0, spacing_mm=0.05)
    assert median_spacing_mm(pts) == pytest.approx(0.05, rel=0.05)
    with pytest.raises(PointCloudError):
        median_spacing_mm(np.zeros((1, 3)))
    with pytest.raises(PointCloudError):
        relief_peak_to_valley_mm(np.zeros((10, 3)))


def test_npz_bytes_are_deterministic_and_loadable():
    arrays = {"b": np.arange(5, dtype=np.int16), "a": np.full((2, 3), np.nan, np.float32)}
    data = npz_bytes(arrays)
    assert data == npz_bytes(dict(reversed(list(arrays.items()))))
    loaded = np.load(io.BytesIO(data))
    assert loaded["b"].dtype == np.int16 and np.array_equal(loaded["b"], arrays["b"])
    assert np.isnan(loaded["a"]).all() and loaded["a"].shape == (2, 3)
    assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zipfile.ZipFile(io.BytesIO(data)).infolist())
