"""The finger pose convention (docs/pose.md): axes, order, signs and round trips."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.pose import Pose, euler_from_rotation, rot_x, rot_y, rot_z, rotation_from_euler

angle = st.floats(min_value=-np.pi + 1e-6, max_value=np.pi - 1e-6, allow_nan=False)
pitch_angle = st.floats(min_value=-np.pi / 2 + 1e-3, max_value=np.pi / 2 - 1e-3, allow_nan=False)
vec = st.tuples(*[st.floats(-100, 100, allow_nan=False)] * 3)

TIP = np.array([0.0, 1.0, 0.0])   # finger long axis, toward the tip
PAD = np.array([0.0, 0.0, 1.0])   # out of the pad


def test_axes_are_right_handed():
    assert np.allclose(np.cross([1, 0, 0], TIP), PAD)


def test_positive_pitch_tilts_tip_toward_sensor():
    tip = Pose.from_euler_deg(pitch=30).apply(TIP[None])[0]
    assert tip[2] == pytest.approx(np.sin(np.radians(30)))
    assert tip[1] == pytest.approx(np.cos(np.radians(30)))


def test_positive_roll_turns_pad_toward_plus_x_and_keeps_axis():
    pose = Pose.from_euler_deg(roll=40)
    pad = pose.apply(PAD[None])[0]
    assert pad[0] == pytest.approx(np.sin(np.radians(40)))
    assert np.allclose(pose.apply(TIP[None])[0], TIP)


def test_positive_yaw_turns_tip_toward_minus_x_in_sensor_plane():
    tip = Pose.from_euler_deg(yaw=25).apply(TIP[None])[0]
    assert tip[0] == pytest.approx(-np.sin(np.radians(25)))
    assert tip[2] == pytest.approx(0.0)


def test_order_is_roll_then_pitch_then_yaw():
    r = rotation_from_euler(0.3, -0.2, 0.5)
    assert np.allclose(r, rot_z(0.5) @ rot_x(-0.2) @ rot_y(0.3))
    assert not np.allclose(r, rot_y(0.3) @ rot_x(-0.2) @ rot_z(0.5))


@given(angle, pitch_angle, angle)
def test_euler_round_trip(roll, pitch, yaw):
    got = euler_from_rotation(rotation_from_euler(roll, pitch, yaw))
    assert np.allclose(rotation_from_euler(*got), rotation_from_euler(roll, pitch, yaw), atol=1e-9)
    assert np.allclose(got, (roll, pitch, yaw), atol=1e-6)


@settings(max_examples=50)
@given(angle, pitch_angle, angle, vec, st.floats(0.5, 2.0))
def test_inverse_and_composition(roll, pitch, yaw, t, scale):
    pose = Pose.from_euler(roll, pitch, yaw, t, scale)
    pts = np.random.default_rng(0).normal(size=(20, 3)) * 10
    assert np.allclose(pose.inverse().apply(pose.apply(pts)), pts, atol=1e-9)
    other = Pose.from_euler(yaw, roll, pitch / 2, (1, 2, 3))
    assert np.allclose((pose @ other).apply(pts), pose.apply(other.apply(pts)), atol=1e-9)
    assert np.allclose(pose.matrix()[:3, :3] @ pts.T + pose.matrix()[:3, 3:], pose.apply(pts).T)


def test_dict_round_trip_keeps_matrix_and_reports_degrees():
    pose = Pose.from_euler_deg(12, -7, 33, (1.5, -2, 100))
    d = pose.to_dict()
    assert d["roll_deg"] == pytest.approx(12) and d["yaw_deg"] == pytest.approx(33)
    back = Pose.from_dict(d)
    assert np.allclose(back.rotation, pose.rotation) and np.allclose(back.translation, pose.translation)


@pytest.mark.parametrize("rotation", [np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(3) * 2])
def test_invalid_rotations_are_rejected(rotation):
    with pytest.raises(InputError):
        Pose(rotation, np.zeros(3))
