"""Realistic phantom finger shape: non-elliptic sections, a nail plate, a bent axis and a blunt tip.

The section model with its derivatives (RealisticShape) and its tabulated skin chart (RealisticFingerSurface).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from core.errors import InputError
from core.finger import FingerKind
from core.phantom.shape import FingerShape, sample_shape
from core.phantom.surface import RIDGED_HALF_ANGLE_RAD, FingerSurface, SurfaceFrame, _BASE_MARGIN_MM

__all__ = ["RealisticShape", "REALISM_RANGES", "sample_realistic_shape", "section_principal_angle",
           "SectionChart",
           "section_chart", "RealisticFingerSurface", "realistic_print_domain", "SHAPE_MODELS"]

#: The phantom's shape models (``phantom_surface(..., shape_model=...)``).
SHAPE_MODELS = ("ellipse", "realistic")

#: Ranges (min, max) of the realism parameters drawn by :func:`sample_realistic_shape`; signed
#: ones are drawn with a random sign. See :class:`RealisticShape` for their meaning.
REALISM_RANGES: dict[str, tuple[float, float]] = {
    "pad_flatten": (0.05, 0.10),
    "pad_flatten_slope": (-0.3, 0.3),
    "nail_bulge": (0.02, 0.06),
    "flank_asymmetry": (0.02, 0.05),     # signed
    "chord_tilt": (0.0, 0.01),           # signed: the widest chord turns by up to 1.4 degrees
    "nail_plate_mm": (0.25, 0.45),
    "nail_half_angle_deg": (45.0, 60.0),
    "ratio_slope": (-0.06, 0.06),
    "bend_z_deg": (1.2, 2.5),            # half the total bend toward the pad
    "bend_x_deg": (0.3, 1.0),            # signed
    "cap_exponent": (2.3, 3.0),
    "apex_shift": (0.08, 0.2),
}

#: The realism fields of :class:`RealisticShape` (checked, and written by ``to_dict``).
_REALISM_FIELDS = ("pad_flatten", "pad_flatten_slope", "nail_bulge", "flank_asymmetry", "chord_tilt",
                   "nail_plate_mm", "nail_half_angle", "ratio_slope", "bend_z", "bend_x",
                   "cap_exponent", "apex_shift")
_NAIL_EDGE_RAD = np.radians(12.0)      # width of the nail fold (the plate's smooth edge)
_N_ROWS_BODY = 300
_N_ROWS_CAP = 300
_N_THETA = 2049
_N_LINE_BODY = 3000
_N_LINE_CAP = 6000
_EPS_T = 1e-12


def _smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S(x), S'(x)) of the cubic smoothstep, clipped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x)


@dataclass(frozen=True)
class RealisticShape(FingerShape):
    """A finger whose sections are not ellipses, in the finger frame (mm, radians).

    Built on a :class:`FingerShape` (the same width, ratio, length, taper and cap length). The
    section at height s is the closed curve, for the section parameter theta in [-pi, pi] (0 on
    the pad centre line, +pi/2 toward +x, +-pi on the nail centre line)::

        P(s, theta) = C(s) + R(theta, s) * (sin theta, 0, k(s) cos theta) + (0, s, 0),
        R = a(s) m(theta, s) + plate(theta, s),
        m = 1 - f(s) c+^4 + g c-^3 + alpha sin^3(theta) + gamma sin^5(theta) cos(theta),

    with ``c+ = max(cos theta, 0)`` and ``c- = max(-cos theta, 0)``:

    - ``f`` flattens the pad (``pad_flatten`` at mid-length, changing by ``pad_flatten_slope``
      from base to tip); ``g`` bulges the nail side (``nail_bulge``);
    - ``alpha`` makes one flank fuller and the other flatter (``flank_asymmetry``): left-right
      asymmetry. The term depends on sin(theta) only, so the section stays mirror-symmetric
      between pad and nail: its principal axes stay x and z and the pad's outermost point stays
      on theta = 0. Asymmetries that turn the pad (move those) are a roll, not an asymmetry:
      they would change the truth rather than test against it (docs/phantom.md);
    - ``gamma`` (``chord_tilt``) moves one flank's widest point toward the pad and the other's
      toward the nail: the direction of greatest breadth turns by about 135 gamma degrees and
      the principal axes by about 45 gamma degrees (measured at k = 0.82), while the pad centre
      line and the pad's outermost point stay on theta = 0. Which of these directions "is" the
      roll of a real finger is a convention; the truth here is the pad (+z through theta = 0);
    - ``plate`` is a nail plate of height ``nail_plate_mm`` over ``|theta| > pi -
      nail_half_angle`` with 12-degree folds, ending (the free edge) halfway along the tip cap;
    - ``k(s) = thickness_ratio (1 + ratio_slope (s^ - 1/2))`` with ``s^ = (s - y_base) /
      length_mm``;
    - ``C(s) = (bend_x, 0, bend_z) * length_mm * (s^2 - s^ + 1/6) - (0, 0, apex_shift * b0 *
      tau^2)``: a bow whose chord is the y axis (the quadratic has no mean and no linear part
      over the segment, so the y axis is the least-squares line of the section centres), and in
      the cap the apex moves toward the nail (``tau`` = position in the cap, 0..1);
    - ``a(s)``: the linear taper times the cap ``(1 - tau^p)^(1/p)`` with ``p = cap_exponent``
      (2 would be the ellipsoidal cap; larger is blunter).

    The finger frame stays the truth: +y along the chord of the bent axis toward the tip, +z
    toward the pad centre line (theta = 0) of the unbent section.
    """

    pad_flatten: float = 0.0
    pad_flatten_slope: float = 0.0
    nail_bulge: float = 0.0
    flank_asymmetry: float = 0.0
    chord_tilt: float = 0.0
    nail_plate_mm: float = 0.0
    nail_half_angle: float = np.radians(50.0)
    ratio_slope: float = 0.0
    bend_z: float = 0.0
    bend_x: float = 0.0
    cap_exponent: float = 2.0
    apex_shift: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in _REALISM_FIELDS:
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise InputError(f"RealisticShape.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)
        if not (0.0 <= self.pad_flatten < 0.3 and 0.0 <= self.nail_bulge < 0.3
                and abs(self.flank_asymmetry) < 0.15 and abs(self.chord_tilt) < 0.15):
            raise InputError("RealisticShape: section modulation too strong (pad_flatten, nail_bulge "
                             "< 0.3; |flank_asymmetry|, |chord_tilt| < 0.15)")
        if not (1.5 <= self.cap_exponent <= 5.0):
            raise InputError(f"RealisticShape.cap_exponent must be in [1.5, 5], got {self.cap_exponent}")
        if not (0.0 <= self.nail_plate_mm < 1.5 and 0.0 < self.nail_half_angle < np.radians(80.0)):
            raise InputError("RealisticShape: nail plate must be 0-1.5 mm high over less than 80 degrees")
        if abs(self.bend_z) > 0.2 or abs(self.bend_x) > 0.2 or abs(self.ratio_slope) > 0.5:
            raise InputError("RealisticShape: bend must be below 0.2 rad and ratio_slope below 0.5")

    # -- axial profile -------------------------------------------------------------------------
    def _s_hat(self, s: np.ndarray) -> np.ndarray:
        return (s - self.y_base) / self.length_mm

    def _cap_factor(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(c, dc/dy) of the cap ``(1 - tau^p)^(1/p)``; the slope is finite (clipped near the apex)."""
        p = self.cap_exponent
        tau = np.clip((y - self.y_cap) / self.cap_mm, 0.0, 1.0)
        c = np.maximum(1.0 - tau ** p, 0.0) ** (1.0 / p)
        tc = np.minimum(tau, 1.0 - _EPS_T)
        dc = -(tc ** (p - 1.0)) * (1.0 - tc ** p) ** (1.0 / p - 1.0) / self.cap_mm
        return c, np.where(tau > 0, dc, 0.0)

    def half_width(self, y) -> np.ndarray:
        """a(y), mm: the base ellipse's half-width before the section modulation m."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        body, _ = self._body(y)
        return body * self._cap_factor(y)[0]

    def half_width_and_slope(self, y) -> tuple[np.ndarray, np.ndarray]:
        """(a(y), da/dy)."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        body, slope = self._body(y)
        c, dc = self._cap_factor(y)
        return body * c, slope * c + body * dc

    def half_width_slope(self, y) -> np.ndarray:
        """da/dy (finite everywhere)."""
        return self.half_width_and_slope(y)[1]

    def half_thickness(self, y) -> np.ndarray:
        """k(y) a(y), mm: the base ellipse's half-thickness before the modulation."""
        y = np.clip(np.asarray(y, dtype=np.float64), self.y_base, self.y_tip)
        return self.ratio_and_slope(y)[0] * self.half_width(y)

    def ratio_and_slope(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k(s), dk/ds)."""
        sh = self._s_hat(np.asarray(s, dtype=np.float64))
        k = self.thickness_ratio * (1.0 + self.ratio_slope * (sh - 0.5))
        return k, np.full_like(k, self.thickness_ratio * self.ratio_slope / self.length_mm)

    def centre_and_slope(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(cx, cz, dcx/ds, dcz/ds) of the bent centre line C(s), mm."""
        s = np.asarray(s, dtype=np.float64)
        sh = self._s_hat(s)
        q, dq = sh * sh - sh + 1.0 / 6.0, (2.0 * sh - 1.0)
        tau = np.clip((s - self.y_cap) / self.cap_mm, 0.0, 1.0)
        b0 = self.thickness_ratio * self.a0
        cx = self.bend_x * self.length_mm * q
        cz = self.bend_z * self.length_mm * q - self.apex_shift * b0 * tau * tau
        dcz = self.bend_z * dq - 2.0 * self.apex_shift * b0 * tau / self.cap_mm
        return cx, cz, self.bend_x * dq, dcz

    # -- the section -----------------------------------------------------------------------------
    def _modulation(self, theta: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(m, dm/dtheta, dm/ds)."""
        st, ct = np.sin(theta), np.cos(theta)
        cp, cm = np.maximum(ct, 0.0), np.maximum(-ct, 0.0)
        sh = self._s_hat(s)
        f = self.pad_flatten * (1.0 + self.pad_flatten_slope * (sh - 0.5))
        df = self.pad_flatten * self.pad_flatten_slope / self.length_mm
        al, g, ga = self.flank_asymmetry, self.nail_bulge, self.chord_tilt
        m = 1.0 - f * cp ** 4 + g * cm ** 3 + al * st ** 3 + ga * st ** 5 * ct
        m_t = (4.0 * f * cp ** 3 * st + 3.0 * g * cm * cm * st + 3.0 * al * st * st * ct
               + ga * (5.0 * st ** 4 * ct * ct - st ** 6))
        return m, m_t, -df * cp ** 4

    def _plate(self, theta: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(plate, d/dtheta, d/ds), mm."""
        if self.nail_plate_mm == 0.0:
            z = np.zeros(np.broadcast(theta, s).shape)
            return z, z, z
        psi = np.pi - np.abs(theta)                       # angle from the nail centre line
        sa, dsa = _smoothstep((self.nail_half_angle - psi) / _NAIL_EDGE_RAD)
        edge = 0.5 * self.cap_mm
        fs, dfs = _smoothstep((s - self.y_cap) / edge)
        h = self.nail_plate_mm
        return (h * sa * (1.0 - fs), h * dsa * np.sign(theta) / _NAIL_EDGE_RAD * (1.0 - fs),
                -h * sa * dfs / edge)

    def geometry(self, s, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Points and derivatives of the base (ridge-free) surface at shape parameters.

        Parameters
        ----------
        s, theta : broadcastable arrays: axial coordinate (mm, clipped to the segment) and
            section parameter (radians).

        Returns
        -------
        (P, D, P_s, a): P (..., 3) points, mm; D (..., 3) ``dP/dtheta / a(s)`` (finite at the
        apex, where ``dP/dtheta`` vanishes); P_s (..., 3) ``dP/ds`` at fixed theta; a (...) the
        half-width a(s), mm.
        """
        s = np.clip(np.asarray(s, np.float64), self.y_base, self.y_tip)
        theta = np.asarray(theta, np.float64)
        shape = np.broadcast_shapes(s.shape, theta.shape)
        # factors of s alone or theta alone keep their own shape (a chart's rows x angles grid
        # computes each once); every element's arithmetic is that of the broadcast arrays
        a, da = self.half_width_and_slope(s)
        k, dk = self.ratio_and_slope(s)
        cx, cz, dcx, dcz = self.centre_and_slope(s)
        m, m_t, m_s = self._modulation(theta, s)
        h, h_t, h_s = self._plate(theta, s)
        st, ct = np.sin(theta), np.cos(theta)
        r = a * m + h
        r_s = da * m + a * m_s + h_s
        inv_a = 1.0 / np.maximum(a, 1e-12)
        rn, rn_t = m + h * inv_a, m_t + h_t * inv_a        # R / a and dR/dtheta / a
        p = np.stack(np.broadcast_arrays(cx + r * st, s, cz + r * k * ct), axis=-1)
        d = np.stack(np.broadcast_arrays(rn_t * st + rn * ct, np.zeros(shape), k * (rn_t * ct - rn * st)),
                     axis=-1)
        p_s = np.stack(np.broadcast_arrays(dcx + r_s * st, np.ones(shape), dcz + (dk * r + k * r_s) * ct),
                       axis=-1)
        return p, d, p_s, np.broadcast_to(a, shape).copy()

    def to_dict(self) -> dict:
        """JSON-ready parameters (the base shape's and the realism's, angles in radians)."""
        out = super().to_dict()
        out["model"] = "realistic"
        for name in _REALISM_FIELDS:
            out[name] = getattr(self, name)
        return out


def sample_realistic_shape(kind: FingerKind | str, rng: np.random.Generator, *,
                           near_circular: bool = False) -> RealisticShape:
    """Draw a realistic finger: :func:`sample_shape`'s draw, then the realism parameters.

    The base parameters are those of ``sample_shape(kind, rng, near_circular=...)`` with the same
    generator state (the same size, ratio, taper and cap as the elliptic finger of the seed).
    """
    base = sample_shape(kind, rng, near_circular=near_circular)
    draw = {}
    for name, (lo, hi) in REALISM_RANGES.items():
        value = float(rng.uniform(lo, hi))
        if name in ("flank_asymmetry", "chord_tilt", "bend_x_deg"):
            value *= 1.0 if rng.uniform() < 0.5 else -1.0
        draw[name] = value
    return RealisticShape(
        base.kind, base.width_mm, base.thickness_ratio, base.length_mm, base.taper, base.cap_mm,
        pad_flatten=draw["pad_flatten"], pad_flatten_slope=draw["pad_flatten_slope"],
        nail_bulge=draw["nail_bulge"], flank_asymmetry=draw["flank_asymmetry"],
        chord_tilt=draw["chord_tilt"],
        nail_plate_mm=draw["nail_plate_mm"], nail_half_angle=np.radians(draw["nail_half_angle_deg"]),
        ratio_slope=draw["ratio_slope"], bend_z=np.radians(draw["bend_z_deg"]),
        bend_x=np.radians(draw["bend_x_deg"]), cap_exponent=draw["cap_exponent"],
        apex_shift=draw["apex_shift"])


def section_principal_angle(shape: RealisticShape, s: float, n: int = 4096) -> float:
    """Angle (radians) of the minor principal axis of the area enclosed by the section at s from +z.

    From the second moments of the enclosed area (Green's theorem on the closed curve); positive
    toward +x. 0 when the section's principal axes are the frame's x and z.
    """
    theta = np.linspace(-np.pi, np.pi, n, endpoint=False)
    p = shape.geometry(np.full(n, s), theta)[0]
    x, z = p[:, 0], p[:, 2]
    xn, zn = np.roll(x, -1), np.roll(z, -1)
    cross = x * zn - xn * z
    area = 0.5 * cross.sum()
    cx = ((x + xn) * cross).sum() / (6.0 * area)
    cz = ((z + zn) * cross).sum() / (6.0 * area)
    ixx = ((x * x + x * xn + xn * xn) * cross).sum() / (12.0 * area) - cx * cx   # E[x^2]
    izz = ((z * z + z * zn + zn * zn) * cross).sum() / (12.0 * area) - cz * cz
    ixz = ((x * zn + 2 * x * z + 2 * xn * zn + xn * z) * cross).sum() / (24.0 * area) - cx * cz
    major = 0.5 * np.arctan2(2.0 * ixz, ixx - izz)      # major axis from +x toward +z
    return float(-major)                                 # the minor axis from +z toward +x


class SectionChart:
    """Tabulated skin chart (u, w) of a :class:`RealisticShape`.

    ``u(s, theta)`` is the arc length of the section at s from the pad centre line (theta = 0),
    tabulated on rows of s (dense toward the apex) and a regular theta grid, bilinear between
    them; theta(s, u) inverts the same bilinear table exactly (a vectorised bisection), so the two
    maps are inverse to rounding. ``w(s)`` is the arc length of the pad centre line (theta = 0)
    from the apex, from chords of 9000 points.
    """

    def __init__(self, shape: RealisticShape) -> None:
        self.shape = shape
        body = np.linspace(shape.y_base, shape.y_cap, _N_ROWS_BODY, endpoint=False)
        cap = shape.y_cap + shape.cap_mm * np.sin(np.linspace(0.0, 0.5 * np.pi, _N_ROWS_CAP))
        self.rows = np.concatenate([body, cap])
        self.rows[-1] = shape.y_tip
        self.theta = np.linspace(-np.pi, np.pi, _N_THETA)
        self.d_theta = float(self.theta[1] - self.theta[0])
        speed = np.empty((len(self.rows), _N_THETA))                # |dP/dtheta|, mm per radian
        for r0 in range(0, len(self.rows), 100):                    # row blocks: bounded memory
            _, d, _, a = shape.geometry(self.rows[r0:r0 + 100, None], self.theta[None, :])
            speed[r0:r0 + 100] = a * np.linalg.norm(d, axis=-1)
        seg = 0.5 * (speed[:, 1:] + speed[:, :-1]) * self.d_theta
        mid = _N_THETA // 2
        table = np.zeros_like(speed)
        table[:, mid + 1:] = np.cumsum(seg[:, mid:], axis=1)
        table[:, :mid] = -np.cumsum(seg[:, :mid][:, ::-1], axis=1)[:, ::-1]
        self.u_table = table
        s_body = np.linspace(shape.y_base, shape.y_cap, _N_LINE_BODY, endpoint=False)
        s_cap = shape.y_cap + shape.cap_mm * np.sin(np.linspace(0.0, 0.5 * np.pi, _N_LINE_CAP))
        s = np.concatenate([s_body, s_cap])
        s[-1] = shape.y_tip
        line = shape.geometry(s, np.zeros_like(s))[0]
        chord = np.linalg.norm(np.diff(line, axis=0), axis=1)
        self.s_line = s                                              # increasing
        self.w_line = np.concatenate([np.cumsum(chord[::-1])[::-1], [0.0]])   # decreasing
        self.length_w_mm = float(self.w_line[0])

    def _row(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(self.rows, s, side="right") - 1, 0, len(self.rows) - 2)
        t = np.clip((s - self.rows[i]) / (self.rows[i + 1] - self.rows[i]), 0.0, 1.0)
        return i, t

    def _cell(self, s, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Table cell of shape parameters: row i and its fraction t, column j and its fraction f."""
        s, theta = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(theta, np.float64))
        i, t = self._row(s)
        x = (np.clip(theta, -np.pi, np.pi) + np.pi) / self.d_theta
        j = np.clip(np.floor(x).astype(np.int64), 0, _N_THETA - 2)
        return i, t, j, x - j

    def u_of(self, s, theta) -> np.ndarray:
        """u (mm) at shape parameters (s mm, theta radians in [-pi, pi]), bilinear in the table."""
        i, t, j, f = self._cell(s, theta)
        tab = self.u_table
        lo = (1.0 - t) * tab[i, j] + t * tab[i + 1, j]
        hi = (1.0 - t) * tab[i, j + 1] + t * tab[i + 1, j + 1]
        return lo + f * (hi - lo)

    def u_slope_s(self, s, theta) -> np.ndarray:
        """du/ds at fixed theta of the tabulated chart (constant between rows), dimensionless."""
        i, _, j, f = self._cell(s, theta)
        tab = self.u_table
        dr = self.rows[i + 1] - self.rows[i]
        lo = (tab[i + 1, j] - tab[i, j]) / dr
        hi = (tab[i + 1, j + 1] - tab[i, j + 1]) / dr
        return lo + f * (hi - lo)

    def theta_of(self, s, u) -> np.ndarray:
        """theta (radians) with ``u_of(s, theta) = u``; u beyond the section is clipped to +-pi."""
        s, u = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(u, np.float64))
        shp = s.shape
        s, u = s.ravel(), u.ravel()
        i, t = self._row(s)
        # the interpolated row at column j, gathered from the flat table (one index per row
        # instead of a 2-D fancy index, and 1 - t once: the bisection's cost, same values)
        flat = self.u_table.ravel()
        r0 = i * _N_THETA
        r1 = r0 + _N_THETA
        omt = 1.0 - t
        col = lambda j: omt * flat[r0 + j] + t * flat[r1 + j]  # noqa: E731
        lo = np.zeros(len(s), np.int64)
        hi = np.full(len(s), _N_THETA - 1, np.int64)
        for _ in range(int(np.ceil(np.log2(_N_THETA))) + 1):       # bisection on the columns
            mid = (lo + hi) // 2
            below = col(mid) <= u
            np.copyto(lo, mid, where=below)
            np.copyto(hi, mid, where=~below)
        j = np.clip(lo, 0, _N_THETA - 2)
        u0, u1 = col(j), col(j + 1)
        f = np.clip((u - u0) / np.where(u1 > u0, u1 - u0, 1.0), 0.0, 1.0)
        return (self.theta[j] + f * self.d_theta).reshape(shp)

    def s_of_w(self, w) -> np.ndarray:
        return np.interp(np.asarray(w, np.float64), self.w_line[::-1], self.s_line[::-1])

    def w_of_s(self, s) -> np.ndarray:
        return np.interp(np.asarray(s, np.float64), self.s_line, self.w_line)


@lru_cache(maxsize=8)
def section_chart(shape: RealisticShape) -> SectionChart:
    """The (cached) chart of a shape (about 0.3 s to build)."""
    return SectionChart(shape)


def realistic_print_domain(shape: RealisticShape) -> tuple[tuple[float, float], tuple[float, float]]:
    """Ridged skin-coordinate rectangle of a realistic shape: (u_range_mm, w_range_mm).

    u spans the ridged angles ``|theta| <= RIDGED_HALF_ANGLE_RAD`` of the widest section on each
    side (the sections are not symmetric); w runs from the apex to 1.5 mm before the base.
    """
    chart = section_chart(shape)
    body = chart.rows[chart.rows <= shape.y_cap]
    u_lo = float(np.min(chart.u_of(body, -RIDGED_HALF_ANGLE_RAD)))
    u_hi = float(np.max(chart.u_of(body, RIDGED_HALF_ANGLE_RAD)))
    return (u_lo, u_hi), (0.0, chart.length_w_mm - _BASE_MARGIN_MM)


class RealisticFingerSurface(FingerSurface):
    """The true surface of a realistic phantom finger (see :class:`RealisticShape`).

    The same skin coordinates as :class:`FingerSurface` (u: arc length around the section from
    the pad centre line, + toward +x; w: arc length of the pad centre line from the apex), from a
    tabulated chart instead of the ellipse's closed form; the same relief, truth and methods. The
    sections are not symmetric, so u runs over ``[u_min(w), u_max(w)]`` with ``u_min != -u_max``
    (:meth:`u_limits`); :meth:`half_perimeter` is the larger of the two.
    """

    def _build_chart(self, shape: FingerShape) -> None:
        if not isinstance(shape, RealisticShape):
            raise InputError("RealisticFingerSurface needs a RealisticShape; use FingerSurface for "
                             "elliptic sections")
        self.chart = section_chart(shape)
        self.k = shape.thickness_ratio
        c = self.chart
        self._s_tab, self._w_tab = c.s_line, c.w_line
        self._w_asc, self._s_by_w = c.w_line[::-1].copy(), c.s_line[::-1].copy()
        self.length_w_mm = c.length_w_mm

    def u_limits(self, w) -> tuple[np.ndarray, np.ndarray]:
        """(u at theta = -pi, u at theta = +pi) of the sections at w: the nail centre line, mm."""
        s = self.s_of_w(w)
        return self.chart.u_of(s, -np.pi), self.chart.u_of(s, np.pi)

    def half_perimeter(self, w) -> np.ndarray:
        """The larger |u| of the nail centre line at w, mm (see :meth:`u_limits`)."""
        lo, hi = self.u_limits(w)
        return np.maximum(-lo, hi)

    def to_uw(self, s, theta) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s, dtype=np.float64)
        return self.chart.u_of(s, theta), self.w_of_s(s)

    def to_s_theta(self, u, w) -> tuple[np.ndarray, np.ndarray]:
        s = self.s_of_w(w)
        return s, self.chart.theta_of(s, u)

    def on_surface(self, u, w) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        lo, hi = self.u_limits(w)
        return (w >= 0) & (w <= self.length_w_mm) & (u >= lo) & (u <= hi)

    def _u_bounds(self, w_rows: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.s_of_w(w_rows)
        return self.chart.u_of(s, t0), self.chart.u_of(s, t1)

    def _wrap_u(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        lo, hi = self.u_limits(w)
        period = np.maximum(hi - lo, 1e-9)
        return np.mod(u - lo, period) + lo

    def frame(self, u, w):
        """Base-surface points, normals and tangents at skin points (see :class:`SurfaceFrame`).

        ``t_u = dP/du`` (unit); ``t_w = dP/dw`` at fixed u: ``(P_s - t_u du/ds) ds/dw`` with
        ``du/ds`` of the tabulated chart and ``ds/dw = -1 / |dP/ds|`` on the pad centre line.
        """
        u, w = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(w, dtype=np.float64))
        shp = u.shape
        u, w = u.ravel(), w.ravel()
        s = self.s_of_w(w)
        theta = self.chart.theta_of(s, u)
        p, d, p_s, _ = self.shape.geometry(s, theta)
        t_u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        nrm = np.cross(d, p_s)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        line_s = self.shape.geometry(s, 0.0)[2]           # the pad centre line, theta = 0
        dsdw = -1.0 / np.linalg.norm(line_s, axis=1)
        t_w = (p_s - t_u * self.chart.u_slope_s(s, theta)[:, None]) * dsdw[:, None]
        if shp != (len(u),):
            p, nrm, t_u, t_w = (x.reshape(shp + (3,)) for x in (p, nrm, t_u, t_w))
            s, theta = s.reshape(shp), theta.reshape(shp)
        return SurfaceFrame(p, nrm, t_u, t_w, s, theta)
