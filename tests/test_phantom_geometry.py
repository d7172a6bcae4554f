"""Tests of the phantom finger's shape and true surface: sizes, coordinate tables, normals, truth.

Uses an analytic stand-in ridge pattern (concentric rings) so the geometry is tested on its own.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.errors import InputError
from core.finger import FingerKind
from core.phantom.shape import SHAPE_RANGES, FingerShape, sample_shape
from core.phantom.surface import RIDGED_HALF_ANGLE_RAD, FingerSurface, print_domain


class RingPattern:
    """Analytic stand-in with the RidgePattern API: rings of period 0.5 mm about a core."""

    def __init__(self, u_range, w_range, core=(0.0, 10.0), period=0.5):
        self.u_range_mm, self.w_range_mm = tuple(u_range), tuple(w_range)
        self.core, self.period = core, period
        rng = np.random.default_rng(0)
        n = 40
        u = rng.uniform(u_range[0] + 1.5, u_range[1] - 1.5, n)
        w = rng.uniform(w_range[0] + 1.5, w_range[1] - 1.5, n)
        self.minutiae = SimpleNamespace(u_mm=u, w_mm=w, direction=rng.uniform(0, 2 * np.pi, n),
                                        type=rng.integers(1, 3, n))

    def _inside(self, u, w):
        (u0, u1), (w0, w1) = self.u_range_mm, self.w_range_mm
        return (u >= u0) & (u <= u1) & (w >= w0) & (w <= w1)

    def sample(self, u, w):
        u, w = np.broadcast_arrays(np.asarray(u, float), np.asarray(w, float))
        r = np.hypot(u - self.core[0], w - self.core[1])
        return np.where(self._inside(u, w), 0.5 + 0.5 * np.cos(2 * np.pi * r / self.period), 0.5)

    def sample_gradient(self, u, w):
        u, w = np.broadcast_arrays(np.asarray(u, float), np.asarray(w, float))
        du, dw = u - self.core[0], w - self.core[1]
        r = np.maximum(np.hypot(du, dw), 1e-9)
        g = -0.5 * np.sin(2 * np.pi * r / self.period) * 2 * np.pi / self.period
        ins = self._inside(u, w)
        return np.where(ins, g * du / r, 0.0), np.where(ins, g * dw / r, 0.0)


def make_surface(kind="index", seed=0, relief=0.05):
    shape = sample_shape(kind, np.random.default_rng(seed))
    u_range, w_range = print_domain(shape)
    return FingerSurface(shape, RingPattern(u_range, w_range), relief)


@pytest.fixture(scope="module")
def surface():
    return make_surface()


def random_skin_points(surface, n=4000, seed=1, theta_max=np.pi * 0.98, w_min=0.3):
    rng = np.random.default_rng(seed)
    w = rng.uniform(w_min, surface.length_w_mm - 0.2, n)
    frac = rng.uniform(-1, 1, n) * theta_max / np.pi
    theta = frac * np.pi
    s = surface.s_of_w(w)
    u, w2 = surface.to_uw(s, theta)
    return u, w2


@pytest.mark.parametrize("kind", list(FingerKind))
def test_widths_and_lengths_per_kind_in_range(kind):
    rng = np.random.default_rng(42)
    shapes = [sample_shape(kind, rng) for _ in range(40)]
    r = SHAPE_RANGES[kind]
    widths = np.array([s.width_mm for s in shapes])
    assert r["width_mm"][0] <= widths.min() and widths.max() <= r["width_mm"][1]
    assert widths.max() - widths.min() > 0.3 * (r["width_mm"][1] - r["width_mm"][0])   # subjects vary
    for s in shapes:
        assert 24.0 <= s.length_mm <= 32.0
        y = np.linspace(s.y_base, s.y_tip, 2001)
        a = s.half_width(y)
        assert a.max() == pytest.approx(s.width_mm / 2, rel=1e-9)      # widest at the base
        assert a[-1] == 0.0                                           # a rounded apex on the axis
        assert np.all(np.diff(a) <= 1e-12)                            # tapers monotonically
        b = s.half_thickness(y)
        assert np.allclose(b, s.thickness_ratio * a)
        assert 0.7 <= s.thickness_ratio <= 0.9


def test_kind_widths_are_ordered_like_real_fingers():
    rng = np.random.default_rng(3)
    mean = {k: np.mean([sample_shape(k, rng).width_mm for _ in range(30)]) for k in FingerKind}
    assert mean[FingerKind.THUMB] > mean[FingerKind.MIDDLE] > mean[FingerKind.INDEX] > mean[FingerKind.LITTLE]
    assert 20.0 <= mean[FingerKind.THUMB] <= 23.0 and 15.0 <= mean[FingerKind.INDEX] <= 17.0


def test_profile_slope_is_continuous_at_the_cap_and_matches_finite_differences():
    s = sample_shape("index", np.random.default_rng(5))
    y = np.linspace(s.y_base + 0.01, s.y_tip - 0.05, 500)
    h = 1e-6
    fd = (s.half_width(y + h) - s.half_width(y - h)) / (2 * h)
    assert np.allclose(s.half_width_slope(y), fd, rtol=1e-5, atol=1e-6)
    a, da = s.half_width_and_slope(y)
    assert np.allclose(a, s.half_width(y)) and np.allclose(da, s.half_width_slope(y))
    left, right = s.half_width_slope(s.y_cap - 1e-7), s.half_width_slope(s.y_cap + 1e-7)
    assert left == pytest.approx(right, abs=1e-5)


def test_bad_shape_and_unknown_kind_raise_typed_errors():
    with pytest.raises(InputError):
        FingerShape("index", -1.0, 0.8, 26.0, 0.1, 7.0)
    with pytest.raises(InputError):
        sample_shape("toe", np.random.default_rng(0))


def test_forward_then_inverse_gives_back_skin_coordinates(surface):
    u, w = random_skin_points(surface)
    s, theta = surface.to_s_theta(u, w)
    u2, w2 = surface.to_uw(s, theta)
    assert np.max(np.abs(u2 - u)) < 1e-3 and np.max(np.abs(w2 - w)) < 1e-3
    # and through 3D: the base point's height is s, its angle is theta
    p = surface.point_at(u, w, with_relief=False)
    assert np.allclose(p[:, 1], s)
    a = surface.shape.half_width(s)
    assert np.allclose(p[:, 0], a * np.sin(theta)) and np.allclose(p[:, 2], surface.k * a * np.cos(theta))


def test_w_is_arc_length_along_the_pad_centre_line(surface):
    w = np.linspace(0.0, surface.length_w_mm, 20001)
    p = surface.point_at(np.zeros_like(w), w, with_relief=False)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    assert np.max(np.abs(arc - w)) < 2e-3
    assert np.allclose(p[0], [0.0, surface.shape.y_tip, 0.0], atol=1e-9)     # w = 0 is the apex


def test_small_step_in_u_has_its_3d_length_everywhere_and_w_steps_on_the_pad(surface):
    u, w = random_skin_points(surface, theta_max=np.pi * 0.95, w_min=0.5)
    d = 0.01
    base = surface.point_at(u, w, with_relief=False)
    pu = np.linalg.norm(surface.point_at(u + d, w, with_relief=False) - base, axis=1)
    assert np.max(np.abs(pu / d - 1.0)) < 1e-3                                # u is exact arc length
    pw = np.linalg.norm(surface.point_at(u, w + d, with_relief=False) - base, axis=1)
    theta = surface.to_s_theta(u, w)[1]
    pad = (np.abs(theta) < np.radians(40)) & (w > surface.shape.cap_mm + 1.0)
    assert np.max(np.abs(pw[pad] / d - 1.0)) < 0.03                          # near-isometry on the pad
    body = (np.abs(theta) < RIDGED_HALF_ANGLE_RAD) & (w > 12.0)
    assert np.max(np.abs(pw[body] / d - 1.0)) < 0.01
    # In the tip cap the chart is stretched and sheared (sections shrink to the apex): about
    # 5-15 % on the pad, up to 2x on the far sides near the apex. Reported, not hidden.
    cap = (np.abs(theta) < np.radians(60)) & (w > 4.0) & (w < surface.shape.cap_mm)
    assert np.max(np.abs(pw[cap] / d - 1.0)) < 0.3


def test_tangents_match_finite_differences(surface):
    u, w = random_skin_points(surface, n=500, theta_max=np.pi * 0.9, w_min=1.0)
    fr = surface.frame(u, w)
    h = 1e-5
    du = (surface.point_at(u + h, w, with_relief=False) - surface.point_at(u - h, w, with_relief=False)) / (2 * h)
    dw = (surface.point_at(u, w + h, with_relief=False) - surface.point_at(u, w - h, with_relief=False)) / (2 * h)
    assert np.max(np.abs(du - fr.t_u)) < 1e-4
    assert np.max(np.abs(dw - fr.t_w)) < 1e-3 * np.maximum(1.0, np.abs(fr.t_w).max())


def test_normals_are_unit_orthogonal_and_outward(surface):
    u, w = random_skin_points(surface)
    fr = surface.frame(u, w)
    assert np.allclose(np.linalg.norm(fr.normals, axis=1), 1.0)
    assert np.max(np.abs(np.sum(fr.normals * fr.t_u, 1))) < 1e-9
    assert np.max(np.abs(np.sum(fr.normals * fr.t_w, 1))) < 1e-9
    axis = np.stack([np.zeros_like(fr.s), fr.s, np.zeros_like(fr.s)], 1)
    assert np.all(np.sum(fr.normals * (fr.points - axis), 1) > 0)           # outward
    pad = surface.frame(np.zeros(5), np.linspace(surface.shape.cap_mm + 2.0, 20, 5))
    assert np.all(pad.normals[:, 2] > 0.99)                                   # +z out of the pad
    # relief normals are unit, tilted away from the base normal by the ridge slope
    nr = surface.relief_normals(u, w, fr)
    assert np.allclose(np.linalg.norm(nr, axis=1), 1.0)
    assert np.all(np.sum(nr * fr.normals, 1) > 0.7)


def test_relief_displaces_along_the_normal_within_its_height(surface):
    u, w = random_skin_points(surface, theta_max=RIDGED_HALF_ANGLE_RAD)
    base = surface.point_at(u, w, with_relief=False)
    true = surface.point_at(u, w)
    fr = surface.frame(u, w)
    off = true - base
    h = surface.relief(u, w)
    assert np.allclose(off, h[:, None] * fr.normals)
    assert np.all(np.abs(h) <= surface.relief_mm / 2 + 1e-12)
    assert np.ptp(h) > 0.9 * surface.relief_mm                               # crests and valleys
    assert np.allclose(h, surface.relief_mm * (surface.ridge_profile(u, w) - 0.5))
    # no ridges on the nail
    nail = surface.relief(np.full(10, surface.half_perimeter(15.0)), np.full(10, 15.0))
    assert np.all(nail == 0.0)


def test_dense_samples_lie_on_the_surface_with_the_requested_spacing(surface):
    smp = surface.sample(0.1)
    assert np.allclose(smp.points, surface.point_at(smp.u, smp.w))
    assert np.all(surface.on_surface(smp.u, smp.w))
    from scipy.spatial import cKDTree
    base = smp.points - smp.relief[:, None] * smp.normals
    d, _ = cKDTree(base).query(base, k=2)
    assert np.median(d[:, 1]) == pytest.approx(0.1, rel=0.05)
    # area of the lattice cells ~ the surface area of the segment (a cone-ish tube plus a cap)
    area = len(smp) * 0.01
    shp = surface.shape
    approx = surface.half_perimeter(15.0) * 2 * surface.length_w_mm
    assert 0.7 * approx < area < 1.1 * approx
    part = surface.sample(0.1, theta_range=(-0.5, 0.5))
    assert np.all(np.abs(surface.to_s_theta(part.u, part.w)[1]) <= 0.5 + 1e-9)
    assert shp.kind == FingerKind.INDEX


def test_true_minutiae_lie_on_the_surface_with_tangent_directions(surface):
    m = surface.minutiae_3d()
    assert len(m) > 20
    assert np.allclose(m.positions, surface.point_at(m.u, m.w))
    assert np.allclose(np.linalg.norm(m.directions, axis=1), 1.0)
    assert np.max(np.abs(np.sum(m.directions * m.normals, 1))) < 1e-9
    # the 3D direction, pulled back through the Jacobian, gives the 2D direction
    fr = surface.frame(m.u, m.w)
    J = np.stack([fr.t_u, fr.t_w], axis=2)                   # (M, 3, 2)
    coef = np.linalg.lstsq(J[0], m.directions[0], rcond=None)[0]
    for i in range(len(m)):
        coef = np.linalg.lstsq(J[i], m.directions[i], rcond=None)[0]
        ang = np.arctan2(-coef[1], coef[0]) % (2 * np.pi)
        assert abs(np.angle(np.exp(1j * (ang - m.direction_2d[i])))) < 1e-6
    assert set(np.unique(m.types)) <= {1, 2}


def test_locate_recovers_skin_coordinates_and_signed_distance(surface):
    rng = np.random.default_rng(9)
    u, w = random_skin_points(surface, n=2000, theta_max=np.pi * 0.9, w_min=2.0)
    fr = surface.frame(u, w)
    off = rng.uniform(-0.3, 0.3, len(u))
    pts = surface.point_at(u, w) + off[:, None] * fr.normals
    loc = surface.locate(pts)
    assert np.all(loc.on_surface)
    foot = surface.point_at(loc.u, loc.w, with_relief=False)
    assert np.max(np.linalg.norm(foot - fr.points, axis=1)) < 1e-4
    assert np.max(np.abs(loc.distance_mm - off)) < 1e-4
    assert np.allclose(loc.relief_mm, surface.relief(u, w), atol=1e-4)
    with pytest.raises(InputError):
        surface.locate(np.array([[np.nan, 0.0, 0.0]]))
    # across the nail centre line (u = +-half perimeter) the foot point wraps around
    w_n = np.full(50, 15.0)
    ph = surface.half_perimeter(w_n)
    u_n = ph * np.linspace(0.97, 1.0, 50) * np.where(np.arange(50) % 2, 1, -1)
    pts = surface.point_at(u_n, w_n) + 0.05 * surface.frame(u_n, w_n).normals
    loc = surface.locate(pts)
    foot = surface.point_at(loc.u, loc.w, with_relief=False)
    assert np.max(np.linalg.norm(foot - surface.point_at(u_n, w_n, with_relief=False), axis=1)) < 1e-4


def test_weak_relief_and_bad_relief():
    weak = make_surface(relief=0.015)
    u, w = random_skin_points(weak, theta_max=1.0)
    assert np.abs(weak.relief(u, w)).max() <= 0.0075 + 1e-12
    with pytest.raises(InputError):
        make_surface(relief=-0.1)



@settings(max_examples=25, deadline=None)
@given(width=st.floats(12.0, 24.0), ratio=st.floats(0.7, 0.9), length=st.floats(24.0, 32.0),
       taper=st.floats(0.0, 0.2), cap_frac=st.floats(0.35, 0.55), seed=st.integers(0, 2 ** 16))
def test_property_charts_invert_and_normals_point_out_for_any_shape(width, ratio, length, taper, cap_frac, seed):
    shape = FingerShape("index", width, ratio, length, taper, cap_frac * width)
    u_range, w_range = print_domain(shape)
    surf = FingerSurface(shape, RingPattern(u_range, w_range), 0.05)
    u, w = random_skin_points(surf, n=300, seed=seed)
    s, theta = surf.to_s_theta(u, w)
    u2, w2 = surf.to_uw(s, theta)
    assert np.max(np.abs(u2 - u)) < 1e-3 and np.max(np.abs(w2 - w)) < 1e-3
    fr = surf.frame(u, w)
    axis = np.stack([np.zeros_like(s), s, np.zeros_like(s)], 1)
    assert np.all(np.sum(fr.normals * (fr.points - axis), 1) > 0)
    assert np.allclose(np.linalg.norm(fr.t_u, axis=1), 1.0)
    assert u_range[1] < surf.half_perimeter(surf.length_w_mm)        # ridges stop before the nail
