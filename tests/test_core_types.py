"""Validation of the core data types: PointCloud, FingerImage, Minutia, Capture, finger codes."""
from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.capture import Capture, CaptureModality, DeviceIdentity, sha256_bytes
from core.errors import ImageError, InputError, PointCloudError
from core.finger import FingerKind, FingerPosition
from core.image import FingerImage, ImageModality, mm_to_pixels, pixels_to_mm
from core.minutia import (Minutia, MinutiaType, angle_difference, direction_from_vector,
                          direction_vector, minutiae_from_array, minutiae_to_array)
from core.pointcloud import PointCloud
from core.pose import Pose


def test_pointcloud_rejects_bad_shapes_and_non_finite():
    with pytest.raises(PointCloudError, match="shape"):
        PointCloud(np.zeros((5, 2)))
    pts = np.zeros((4, 3))
    pts[2, 1] = np.nan
    with pytest.raises(PointCloudError, match="1 of 4"):
        PointCloud(pts)
    with pytest.raises(PointCloudError, match="normals"):
        PointCloud(np.zeros((4, 3)), normals=np.zeros((3, 3)))
    with pytest.raises(PointCloudError, match="attribute 'depth'"):
        PointCloud(np.zeros((4, 3)), attributes={"depth": np.zeros(5)})


def test_pointcloud_requirements_and_units():
    with pytest.raises(PointCloudError, match="at least 10 points"):
        PointCloud(np.zeros((3, 3))).require_points(10, "unwrapping")
    rng = np.random.default_rng(1)
    metres = PointCloud(rng.uniform(0, 0.02, (100, 3)))
    with pytest.raises(PointCloudError, match="metres"):
        metres.check_millimetres()
    PointCloud(metres.points * 1000).check_millimetres()


def test_pointcloud_transform_moves_points_and_rotates_normals():
    cloud = PointCloud(np.array([[0.0, 1.0, 0.0]]), normals=np.array([[0.0, 0.0, 1.0]]),
                       attributes={"depth": np.array([0.5])})
    moved = cloud.transformed(Pose.from_euler_deg(pitch=90, translation=(1, 2, 3)))
    assert np.allclose(moved.points, [[1.0, 2.0, 4.0]])
    assert np.allclose(moved.normals, [[0.0, -1.0, 0.0]])
    assert moved.attributes["depth"][0] == 0.5
    assert len(cloud.subset(np.array([], int))) == 0


def test_finger_image_validation_and_units():
    img = FingerImage(np.zeros((10, 20), np.uint8), ppi=500, modality="contact")
    assert img.modality is ImageModality.CONTACT and img.foreground.all()
    assert img.mm_per_pixel == pytest.approx(0.0508)
    assert mm_to_pixels(25.4, 500) == pytest.approx(500)
    assert pixels_to_mm(mm_to_pixels(3.3, 569), 569) == pytest.approx(3.3)
    for bad in (np.zeros((4, 4), np.float32), np.zeros((4, 4, 3), np.uint8), np.zeros((0, 4), np.uint8)):
        with pytest.raises(ImageError):
            FingerImage(bad)
    with pytest.raises(ImageError, match="pixels per inch"):
        FingerImage(np.zeros((4, 4), np.uint8), ppi=0)
    with pytest.raises(ImageError, match="mask"):
        FingerImage(np.zeros((4, 4), np.uint8), mask=np.ones((3, 4), bool))


@given(st.floats(-10, 10, allow_nan=False))
def test_direction_vector_round_trip(d):
    v = direction_vector(d)
    assert angle_difference(direction_from_vector(v[0], v[1]), d) < 1e-9


def test_direction_convention_is_counter_clockwise_as_displayed():
    # 90 degrees points up the image, i.e. toward smaller y
    assert np.allclose(direction_vector(np.pi / 2), [0.0, -1.0], atol=1e-12)
    assert angle_difference(0.1, 2 * np.pi - 0.1) == pytest.approx(0.2)


def test_minutia_normalises_and_array_round_trip():
    m = Minutia(3.5, 4.0, -np.pi / 2, MinutiaType.BIFURCATION, 150)
    assert m.direction == pytest.approx(1.5 * np.pi) and m.quality == 100
    back = minutiae_from_array(minutiae_to_array([m, Minutia(1, 2, 0.5)]))
    assert back[0] == m and back[1].type is MinutiaType.ENDING
    assert minutiae_to_array([]).shape == (0, 5)


def test_finger_positions_follow_iso_order():
    assert FingerPosition(2).label == "right index"
    assert FingerPosition.LEFT_LITTLE.kind is FingerKind.LITTLE
    assert FingerPosition.for_kind("thumb", "left") == FingerPosition.LEFT_THUMB
    assert FingerPosition.UNKNOWN.kind is None


def test_capture_validates_hash_and_timestamp():
    device = DeviceIdentity("scanner", "emu", "SN1")
    ok = Capture(CaptureModality.SCAN_3D, "scan-left", "a.ply", sha256_bytes(b"x"), device,
                 datetime(2026, 1, 1, tzinfo=timezone.utc))
    assert ok.modality is CaptureModality.SCAN_3D
    with pytest.raises(InputError, match="sha256"):
        Capture("scan-3d", "scan-left", "a.ply", "abc", device, datetime(2026, 1, 1, tzinfo=timezone.utc))
    with pytest.raises(InputError, match="timezone"):
        Capture("scan-3d", "scan-left", "a.ply", sha256_bytes(b"x"), device, datetime(2026, 1, 1))
    assert DeviceIdentity.from_dict(device.to_dict()) == device
    with pytest.raises(InputError):
        DeviceIdentity.from_dict({"model": "x"})
