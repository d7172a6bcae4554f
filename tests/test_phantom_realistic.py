"""The realistic phantom shape (core.phantom.realistic) and the near-circular option: geometry, chart, truth."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.finger import FingerKind
from core.phantom import simulate as sim
from core.phantom.realistic import (RealisticFingerSurface, RealisticShape, realistic_print_domain,
                                    sample_realistic_shape, section_principal_angle)
from core.phantom.scan import simulate_scan
from core.phantom.shape import NEAR_CIRCULAR_RATIO, sample_shape


@pytest.fixture(scope="module")
def surface():
    surf, _ = sim.phantom_surface(5, "index", shape_model="realistic")
    return surf


def _uw(surface, n, seed, w_min=4.0):
    rng = np.random.default_rng(seed)
    w = rng.uniform(w_min, surface.length_w_mm - 0.3, n)
    lo, hi = surface.u_limits(w)
    return lo + (hi - lo) * rng.uniform(0.01, 0.99, n), w


def test_realistic_draw_keeps_the_base_draw():
    for kind in FingerKind:
        base = sample_shape(kind, np.random.default_rng(11))
        real = sample_realistic_shape(kind, np.random.default_rng(11))
        assert isinstance(real, RealisticShape)
        assert (real.width_mm, real.thickness_ratio, real.length_mm, real.taper, real.cap_mm) == \
            (base.width_mm, base.thickness_ratio, base.length_mm, base.taper, base.cap_mm)
        assert real.to_dict()["model"] == "realistic"


def test_near_circular_changes_only_the_ratio():
    base = sample_shape("thumb", np.random.default_rng(4))
    nc = sample_shape("thumb", np.random.default_rng(4), near_circular=True)
    assert NEAR_CIRCULAR_RATIO[0] <= nc.thickness_ratio <= NEAR_CIRCULAR_RATIO[1]
    assert (nc.width_mm, nc.length_mm, nc.taper, nc.cap_mm) == \
        (base.width_mm, base.length_mm, base.taper, base.cap_mm)


def test_the_surface_is_the_realistic_one(surface):
    assert isinstance(surface, RealisticFingerSurface)
    with pytest.raises(InputError, match="unknown shape model"):
        sim.phantom_surface(1, "index", shape_model="cylinder")


@given(seed=st.integers(0, 10_000))
@settings(max_examples=20, deadline=None)
def test_chart_round_trip(surface, seed):
    u, w = _uw(surface, 200, seed, w_min=0.2)
    s, theta = surface.to_s_theta(u, w)
    u2, w2 = surface.to_uw(s, theta)
    assert np.allclose(u2, u, atol=1e-9) and np.allclose(w2, w, atol=1e-9)
    assert np.all(surface.on_surface(u, w))


def test_u_is_arc_length_and_tangents_are_derivatives(surface):
    u, w = _uw(surface, 3000, 1)
    fr = surface.frame(u, w)
    h = 1e-5
    du = (surface.frame(u + h, w).points - surface.frame(u - h, w).points) / (2 * h)
    dw = (surface.frame(u, w + h).points - surface.frame(u, w - h).points) / (2 * h)
    assert np.allclose(np.linalg.norm(fr.t_u, axis=1), 1.0)
    assert np.percentile(np.linalg.norm(du - fr.t_u, axis=1), 99) < 2e-3
    assert np.percentile(np.linalg.norm(dw - fr.t_w, axis=1), 99) < 2e-3
    on_pad = np.abs(fr.theta) < 0.05                               # w is arc length on the pad line
    assert np.allclose(np.linalg.norm(fr.t_w[on_pad], axis=1), 1.0, atol=2e-3)
    assert np.abs(np.sum(fr.normals * fr.t_u, axis=1)).max() < 1e-9
    assert np.abs(np.sum(fr.normals * fr.t_w, axis=1)).max() < 1e-9


@given(s=st.floats(-13.0, 5.0), theta=st.floats(-np.pi, np.pi))
@settings(max_examples=50, deadline=None)
def test_geometry_derivatives(surface, s, theta):
    shape = surface.shape
    p, d, p_s, a = shape.geometry(np.array([s]), np.array([theta]))
    h = 1e-6
    dt = (shape.geometry(np.array([s]), np.array([theta + h]))[0]
          - shape.geometry(np.array([s]), np.array([theta - h]))[0]) / (2 * h)
    ds = (shape.geometry(np.array([s + h]), np.array([theta]))[0]
          - shape.geometry(np.array([s - h]), np.array([theta]))[0]) / (2 * h)
    assert np.allclose(a * d, dt, atol=1e-5) and np.allclose(p_s, ds, atol=1e-5)


def test_normals_point_outward(surface):
    u, w = _uw(surface, 2000, 2)
    fr = surface.frame(u, w)
    step = surface.frame(u, w).points + 0.05 * fr.normals
    loc = surface.locate(step)
    assert np.all(loc.base_offset_mm > 0.04)


def test_apex_pad_line_and_the_truth_of_roll(surface):
    shape = surface.shape
    apex = surface.point_at(np.zeros(1), np.zeros(1), with_relief=False)[0]
    cx, cz, _, _ = shape.centre_and_slope(np.array([shape.y_tip]))
    assert np.allclose(apex, [cx[0], shape.y_tip, cz[0]], atol=1e-9)
    s = 0.5 * (shape.y_base + shape.y_cap)
    theta = np.linspace(-np.pi, np.pi, 20001)
    p = shape.geometry(np.full_like(theta, s), theta)[0]
    assert abs(theta[np.argmax(p[:, 2])]) < 2e-3                 # the pad's outermost point: theta 0
    flank_only = replace(shape, pad_flatten=0.0, nail_bulge=0.0, nail_plate_mm=0.0, chord_tilt=0.0)
    assert abs(section_principal_angle(flank_only, s)) < 1e-6   # mirror-symmetric pad to nail
    tilted = replace(flank_only, chord_tilt=0.01)
    assert abs(np.degrees(section_principal_angle(tilted, s))) > 0.2


def test_the_ridged_domain_lies_on_the_surface(surface):
    (u0, u1), (w0, w1) = realistic_print_domain(surface.shape)
    assert u0 < 0 < u1 and w0 == 0.0 and w1 == pytest.approx(surface.length_w_mm - 1.5)
    lo, hi = surface.u_limits(np.linspace(w1 * 0.5, w1, 20))
    assert np.all(lo < u0) and np.all(hi > u1)                    # ridges stop before the nail


def test_locate_finds_surface_points(surface):
    u, w = _uw(surface, 500, 3)
    loc = surface.locate(surface.point_at(u, w))
    assert np.allclose(loc.u, u, atol=1e-6) and np.allclose(loc.w, w, atol=1e-6)
    assert np.abs(loc.distance_mm).max() < 1e-6 and loc.on_surface.all()


def test_a_realistic_scan_is_consistent_with_its_truth(surface):
    _, rngs = sim.phantom_surface(5, "index", shape_model="realistic")
    scan = simulate_scan(surface, rngs["scan-left"], name="scan-left", spacing_mm=0.2)
    tr = scan.truth
    assert len(scan.cloud) > 3000
    assert np.allclose(tr.points_finger, surface.point_at(tr.u, tr.w), atol=1e-9)
    moved = scan.pose.apply(tr.points_finger)
    assert np.allclose(moved[:, :2], scan.cloud.points[:, :2], atol=1e-9)
    assert np.abs(moved[:, 2] - scan.cloud.points[:, 2]).max() < 6 * scan.noise_mm


def test_shape_validation():
    base = dict(kind="index", width_mm=16.0, thickness_ratio=0.8, length_mm=27.0, taper=0.1, cap_mm=7.0)
    with pytest.raises(InputError, match="too strong"):
        RealisticShape(**base, flank_asymmetry=0.5)
    with pytest.raises(InputError, match="cap_exponent"):
        RealisticShape(**base, cap_exponent=9.0)
    with pytest.raises(InputError, match="bend"):
        RealisticShape(**base, bend_z=0.5)
    with pytest.raises(InputError, match="RealisticShape"):
        RealisticFingerSurface(sample_shape("index", np.random.default_rng(1)), None, 0.05)
