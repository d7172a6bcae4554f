"""Pose normalisation (core.posenorm): ellipse fits, the axis line, uniqueness of the pose, truth, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import InputError, PipelineError
from core.pose import Pose, rotation_from_euler
from core.posenorm import normalise_pose
from core.posenorm.axis import fit_axis_line, provisional_axis
from core.posenorm.ellipse import (SectionEllipse, breadth_angle, ellipse_residuals, fit_section_ellipse,
                                   orientation_std)

SLOW = settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                     HealthCheck.function_scoped_fixture])


def _ellipse_arc(a, b, angle, centre, arc_deg, n=600, start_deg=-90.0):
    t = np.radians(np.linspace(start_deg, start_deg + arc_deg, n, endpoint=arc_deg < 360))
    x, y = a * np.cos(t), b * np.sin(t)
    c, s = np.cos(angle), np.sin(angle)
    return np.c_[c * x - s * y + centre[0], s * x + c * y + centre[1]]


def _axis_diff(a, b):
    """Difference of two axis angles modulo pi, radians in [0, pi/2]."""
    return abs(np.angle(np.exp(2j * (a - b)))) / 2


def synthetic_finger(*, ratio=0.8, arc_deg=250.0, length=28.0, width=16.0, seed=0, noise=0.005):
    """Points (finger frame) of a tapered elliptic tube with an ellipsoidal tip, seen over an arc.

    Independent of the phantom generator: sections (x/a)^2 + (z/b)^2 = 1 centred on the y axis,
    a shrinking to 0 at y = length / 2 over a cap of 0.4 * width; the visible arc is centred on
    the pad (+z), as a sensor that saw the pad sees it.
    """
    rng = np.random.default_rng(seed)
    cap = 0.4 * width
    y = rng.uniform(-0.5 * length, 0.5 * length, 60000)
    a0 = 0.5 * width * (1 - 0.08 * (y + 0.5 * length) / length)
    tau = np.clip((y - (0.5 * length - cap)) / cap, 0, 1)
    a = a0 * np.sqrt(1 - tau ** 2)
    keep = a > 0.3
    y, a = y[keep], a[keep]
    theta = np.radians(rng.uniform(-0.5 * arc_deg, 0.5 * arc_deg, len(y)))
    pts = np.c_[a * np.sin(theta), y, ratio * a * np.cos(theta)]
    return pts + rng.normal(0, noise, pts.shape)


@pytest.fixture(scope="module")
def finger():
    return synthetic_finger()


@pytest.fixture(scope="module")
def reference(finger):
    return normalise_pose(finger)


# ----------------------------------------------------------------------------- ellipse fits

@given(a=st.floats(3, 12), ratio=st.floats(0.5, 0.95), angle=st.floats(0, np.pi - 1e-6),
       cx=st.floats(-20, 20), cy=st.floats(-20, 20), arc=st.floats(150, 360),
       method=st.sampled_from(["ams", "direct"]))
@settings(max_examples=60, deadline=None)
def test_fit_recovers_an_ellipse_from_an_arc(a, ratio, angle, cx, cy, arc, method):
    pts = _ellipse_arc(a, ratio * a, angle, (cx, cy), arc)
    e = fit_section_ellipse(pts, method)
    assert e is not None
    assert np.allclose(e.centre, [cx, cy], atol=2e-3 * a)
    assert e.major == pytest.approx(a, rel=2e-3) and e.minor == pytest.approx(ratio * a, rel=2e-3)
    assert 0 <= e.angle < np.pi and _axis_diff(e.angle, angle) < np.radians(0.1)
    assert np.abs(ellipse_residuals(e, pts)).max() < 5e-3 * a


def test_axes_are_ordered_major_first():
    """OpenCV reports width and height in either order; the major axis comes out first."""
    pts = _ellipse_arc(3.0, 9.0, 0.0, (0, 0), 360)          # major along y
    for method in ("ams", "direct"):
        e = fit_section_ellipse(pts, method)
        assert e.major == pytest.approx(9.0, rel=1e-3) and e.minor == pytest.approx(3.0, rel=1e-3)
        assert _axis_diff(e.angle, np.pi / 2) < 1e-3
        assert np.allclose(np.abs(e.minor_direction), [1, 0], atol=1e-3)


def test_degenerate_sections_give_none():
    line = np.c_[np.linspace(0, 10, 200), np.zeros(200)]
    assert fit_section_ellipse(line) is None
    assert fit_section_ellipse(_ellipse_arc(5, 4, 0, (0, 0), 360, n=10)) is None   # too few
    with pytest.raises(InputError):
        fit_section_ellipse(np.zeros((100, 3)))
    with pytest.raises(InputError, match="unknown ellipse fit"):
        fit_section_ellipse(_ellipse_arc(5, 4, 0, (0, 0), 360), "hough")


@given(a=st.floats(4, 12), ratio=st.floats(0.6, 0.9), angle=st.floats(0, np.pi - 1e-6))
@settings(max_examples=30, deadline=None)
def test_breadth_is_the_major_axis_of_an_ellipse(a, ratio, angle):
    pts = _ellipse_arc(a, ratio * a, angle, (1.0, -2.0), 360, n=4000)
    e = fit_section_ellipse(pts)
    assert _axis_diff(breadth_angle(e, pts), angle) < np.radians(0.2)


def test_breadth_needs_both_flanks():
    pts = _ellipse_arc(8, 6, 0.0, (0, 0), 170, start_deg=90)     # only the -x flank
    assert np.isnan(breadth_angle(fit_section_ellipse(pts), pts))


def test_breadth_ignores_a_flank_asymmetry_that_turns_the_pad_side_ellipse():
    """One flank fuller than the other (mirror-symmetric pad to nail): the ellipse of the pad
    side turns, the greatest breadth does not."""
    t = np.radians(np.linspace(-125, 125, 6000))
    r = 1 + 0.04 * np.sin(t) ** 3
    pts = np.c_[8 * r * np.sin(t), 6.5 * r * np.cos(t)]
    e = fit_section_ellipse(pts)
    assert _axis_diff(e.angle, 0.0) > np.radians(1.0)
    assert _axis_diff(breadth_angle(e, pts), 0.0) < np.radians(0.1)


def test_orientation_uncertainty_grows_for_short_arcs_and_circles():
    rng = np.random.default_rng(3)

    def std(ratio, arc):
        pts = _ellipse_arc(8, 8 * ratio, 0.3, (0, 0), arc, n=3000) + rng.normal(0, 0.01, (3000, 2))
        return orientation_std(fit_section_ellipse(pts), pts)

    assert std(0.8, 360) < std(0.8, 170) < std(0.8, 110)
    assert std(0.8, 250) < std(0.97, 250) < std(0.995, 250)


# --------------------------------------------------------------------------------- the axis

def test_axis_line_ignores_a_stray_centre():
    t = np.linspace(-10, 10, 25)
    d = np.array([0.2, 0.95, -0.1]) / np.linalg.norm([0.2, 0.95, -0.1])
    c = np.outer(t, d) + [1.0, 2.0, 3.0]
    c[7] += [2.0, 0.0, -1.0]
    line = fit_axis_line(c, np.ones(len(c)))
    assert abs(abs(line.direction @ d) - 1) < 1e-10
    assert line.weights[7] == 0 and np.all(line.weights[np.arange(25) != 7] > 0.9)


def test_provisional_axis_of_a_stubby_finger():
    """A scanned thumb is as wide as it is long: its largest principal axis is across the finger,
    the normals still give the axis roughly (the slices refine it)."""
    pts = synthetic_finger(length=22.0, width=22.0, arc_deg=250)
    pca = np.linalg.eigh(np.cov(pts.T))[1][:, -1]
    assert abs(pca[1]) < 0.5                                  # PCA would slice along x
    ax = provisional_axis(pts)
    assert abs(ax.direction[1]) > np.cos(np.radians(20)) and ax.elongation > 0.6
    r = normalise_pose(pts)
    assert np.all(np.abs(Pose(r.pose.rotation).euler_deg) < 0.3)


# ------------------------------------------------------------------------ unique canonical pose

def test_synthetic_finger_frame_is_recovered(finger, reference):
    r = reference
    err = Pose(r.pose.rotation).euler_deg
    assert np.all(np.abs(err) < 0.2), err
    assert r.roll_method == "breadth" and r.tip_confidence > 0.9 and r.pad_confidence > 0.9
    assert r.pose.translation[1] == pytest.approx(finger[:, 1].max(), abs=0.3)   # origin at the tip
    assert abs(r.pose.translation[0]) < 0.05 and abs(r.pose.translation[2]) < 0.05


@given(roll=st.floats(-180, 180), pitch=st.floats(-89, 89), yaw=st.floats(-180, 180),
       t=st.tuples(*[st.floats(-100, 100)] * 3))
@SLOW
def test_any_starting_pose_gives_the_same_canonical_pose(finger, reference, roll, pitch, yaw, t):
    """Equivariance: normalise(P p) = P normalise(p), for any rotation (the tip and pad sides
    resolve the 180-degree ambiguities of the axis and of the ellipses' orientation)."""
    moved = Pose.from_euler_deg(roll, pitch, yaw, translation=t)
    ref = reference
    r = normalise_pose(moved.apply(finger))
    expected = moved @ ref.pose
    diff = Pose(expected.rotation.T @ r.pose.rotation).euler_deg
    assert np.all(np.abs(diff) < 0.05), diff
    assert np.allclose(r.pose.translation, expected.translation, atol=0.05)
    canonical = r.normalise(moved.apply(finger))
    assert np.abs(canonical - ref.normalise(finger)).max() < 0.05


def test_roll_from_the_ellipses_only(finger, reference):
    r = normalise_pose(finger, roll_from="ellipse")
    assert r.roll_method == "ellipse" and reference.roll_method == "breadth"
    assert np.all(np.abs(Pose(r.pose.rotation).euler_deg) < 0.3)
    with pytest.raises(InputError, match="roll_from"):
        normalise_pose(finger, roll_from="nail")


def test_direct_fit_gives_the_same_pose(finger, reference):
    a, d = reference, normalise_pose(finger, method="direct")
    assert np.all(np.abs(Pose(a.pose.rotation.T @ d.pose.rotation).euler_deg) < 0.2)
    assert d.method == "direct"


def test_single_side_arc_uses_the_ellipses_and_says_roll_is_weak(reference):
    pts = synthetic_finger(arc_deg=170)
    pts = pts @ rotation_from_euler(np.radians(40), 0, 0).T      # the sensor saw 40 deg off the pad
    r = normalise_pose(pts)
    assert r.roll_method == "ellipse"
    assert abs(Pose(r.pose.rotation).euler_deg[0] - 40) < 1.0
    assert r.roll_confidence < reference.roll_confidence


def test_near_circular_sections_lower_the_roll_confidence(reference):
    normal = reference
    round_ = normalise_pose(synthetic_finger(ratio=0.99))
    assert round_.anisotropy < 0.01 < normal.anisotropy
    assert round_.roll_confidence < 0.3 < normal.roll_confidence
    assert any("nearly circular" in w for w in round_.warnings)
    assert round_.pitch_confidence > 0.8          # the axis is as good as ever


# ------------------------------------------------------------------------------- bad input

def test_a_sphere_is_not_elongated():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(30000, 3))
    v = 8 * v / np.linalg.norm(v, axis=1, keepdims=True)
    with pytest.raises(InputError, match="not elongated"):
        normalise_pose(v[v[:, 2] > -3])


def test_a_short_piece_is_too_short_to_slice(finger):
    stub = finger[np.abs(finger[:, 1]) < 3.5]
    with pytest.raises(InputError, match="too short to slice"):
        normalise_pose(stub)


def test_a_missing_tip_lowers_every_confidence(finger, reference):
    full = reference
    cut = normalise_pose(finger[finger[:, 1] < 14.0 - 0.4 * 16.0])      # below the tip cap
    assert cut.tip_confidence < 0.6 < full.tip_confidence
    assert max(cut.confidences) <= cut.tip_confidence + 1e-12
    assert any("tip" in w for w in cut.warnings)
    assert cut.pose.rotation[1, 1] > 0.99           # the taper still says where the tip is


def test_a_closed_tube_leaves_the_pad_side_unclear():
    pts = synthetic_finger(arc_deg=360)
    r = normalise_pose(pts)
    assert r.pad_confidence < 0.5 and r.roll_confidence < 0.5
    assert any("pad side" in w for w in r.warnings)


def test_malformed_clouds_are_refused(finger):
    with pytest.raises(InputError, match="too few"):
        normalise_pose(finger[:500])
    bad = finger.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        normalise_pose(bad)
    with pytest.raises(InputError, match="shape"):
        normalise_pose(finger[:, :2])
    with pytest.raises(InputError, match="stable band"):
        normalise_pose(finger, band=(0.8, 0.1))
    with pytest.raises(InputError, match="unknown ellipse fit"):
        normalise_pose(finger, method="hough")


def test_a_cloud_without_its_middle_is_a_pipeline_error(finger):
    middle = (finger[:, 1] > -10.5) & (finger[:, 1] < 7.5)           # nearly all the stable band
    keep = ~middle
    keep[np.flatnonzero(middle)[::400]] = True                       # a few stray points there
    with pytest.raises(PipelineError, match="stable band could be fitted"):
        normalise_pose(finger[keep])


def test_result_dict_is_json_ready(reference):
    import json

    d = reference.to_dict()
    json.dumps(d)
    assert {"pose", "roll_confidence", "pitch_confidence", "yaw_confidence", "band_ellipses"} <= set(d)
    assert all(e["minor_mm"] <= e["major_mm"] for e in d["band_ellipses"])


def test_section_ellipse_directions_are_orthonormal():
    e = SectionEllipse(np.zeros(2), 5.0, 3.0, 0.7)
    assert e.major_direction @ e.minor_direction == pytest.approx(0.0, abs=1e-15)
    assert e.anisotropy == pytest.approx(0.25)
