"""The phantom finger's true 3D surface: base shape plus ridge relief, in skin coordinates (u, w).

Forward and inverse maps between skin coordinates, shape parameters and finger-frame points.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from core.errors import InputError
from core.phantom.shape import FingerShape

__all__ = ["FingerSurface", "SurfaceFrame", "SurfaceSamples", "SurfaceMinutiae", "SurfaceLocation",
           "RIDGED_HALF_ANGLE_RAD", "print_domain"]

#: The ridged skin covers the cross-section angles |theta| <= this (the nail and the skin beside it
#: are ridge-free); theta is the ellipse parameter, 0 on the pad centre line.
RIDGED_HALF_ANGLE_RAD = np.radians(120.0)
#: The ridged skin ends this far (along w) before the base section of the modelled segment.
_BASE_MARGIN_MM = 1.5
_N_THETA = 16385
_N_BODY = 3000
_N_CAP = 6000
_LOCATE_SPACING_MM = 0.1


@dataclass(frozen=True, eq=False)
class SurfaceFrame:
    """Base-surface geometry at skin points; arrays with a leading shape S.

    Attributes
    ----------
    points : (S..., 3) base (ridge-free) surface points, finger frame, mm.
    normals : (S..., 3) unit outward normals of the base surface.
    t_u : (S..., 3) dP/du at fixed w (a unit vector: u is arc length around the section).
    t_w : (S..., 3) dP/dw at fixed u (unit on the pad centre line, near unit elsewhere).
    s : (S...) axial coordinate y of the section, mm.
    theta : (S...) ellipse parameter of the section, radians (0 on the pad, +pi/2 at +x).
    """

    points: np.ndarray
    normals: np.ndarray
    t_u: np.ndarray
    t_w: np.ndarray
    s: np.ndarray
    theta: np.ndarray


@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Samples of the true surface on a regular lattice of skin coordinates; arrays of length N.

    Attributes
    ----------
    points : (N, 3) true surface points (with relief), finger frame, mm.
    normals : (N, 3) unit outward normals of the base surface.
    t_u, t_w : (N, 3) base-surface tangents dP/du, dP/dw (see :class:`SurfaceFrame`).
    u, w : (N,) skin coordinates, mm.
    relief : (N,) relief height along the normal, mm.
    spacing_mm : lattice pitch in u and w, mm.
    """

    points: np.ndarray
    normals: np.ndarray
    t_u: np.ndarray
    t_w: np.ndarray
    u: np.ndarray
    w: np.ndarray
    relief: np.ndarray
    spacing_mm: float

    def __len__(self) -> int:
        return int(self.u.shape[0])


@dataclass(frozen=True, eq=False)
class SurfaceMinutiae:
    """True minutiae on the 3D surface; arrays of length M.

    Attributes
    ----------
    positions : (M, 3) points of the true surface (with relief), finger frame, mm.
    directions : (M, 3) unit tangent directions: the 2D direction pushed forward by the
        base-surface Jacobian ``[dP/du, dP/dw]``.
    normals : (M, 3) unit outward base-surface normals.
    types : (M,) int64 MinutiaType codes.
    u, w : (M,) skin coordinates, mm.
    direction_2d : (M,) radians, the pattern's direction (core.minutia convention in the
        col=u, row=w image).
    """

    positions: np.ndarray
    directions: np.ndarray
    normals: np.ndarray
    types: np.ndarray
    u: np.ndarray
    w: np.ndarray
    direction_2d: np.ndarray

    def __len__(self) -> int:
        return int(self.u.shape[0])


@dataclass(frozen=True, eq=False)
class SurfaceLocation:
    """Where finger-frame points lie relative to the true surface; arrays of length N.

    Attributes
    ----------
    u, w : (N,) skin coordinates of the foot point on the base surface, mm.
    distance_mm : (N,) signed distance from the true (relief) surface along the normal, mm,
        positive outside the finger: ``(p - B(u, w)) . n - relief(u, w)``.
    base_offset_mm : (N,) signed distance from the base surface, mm.
    relief_mm : (N,) true ridge relief at the foot point, mm.
    on_surface : (N,) bool, the foot point is inside the skin-coordinate domain (not clipped at
        the open base section) and the tangential residual is below 1 micrometre.
    """

    u: np.ndarray
    w: np.ndarray
    distance_mm: np.ndarray
    base_offset_mm: np.ndarray
    relief_mm: np.ndarray
    on_surface: np.ndarray


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _ellipse_arc_table(k: float) -> tuple[np.ndarray, np.ndarray]:
    """theta (0..pi) and e(theta) = int_0^theta sqrt(cos^2 + k^2 sin^2), by Simpson on sub-steps."""
    theta = np.linspace(0.0, np.pi, _N_THETA)
    h = theta[1] - theta[0]
    f = lambda t: np.sqrt(np.cos(t) ** 2 + (k * np.sin(t)) ** 2)  # noqa: E731
    seg = h / 6.0 * (f(theta[:-1]) + 4.0 * f(theta[:-1] + 0.5 * h) + f(theta[1:]))
    return theta, np.concatenate([[0.0], np.cumsum(seg)])


def print_domain(shape: FingerShape) -> tuple[tuple[float, float], tuple[float, float]]:
    """The skin-coordinate rectangle that carries ridges for a shape: (u_range_mm, w_range_mm).

    u spans the ridged angles ``|theta| <= RIDGED_HALF_ANGLE_RAD`` of the widest section and w
    runs from the apex to 1.5 mm before the base section. Use it as the pattern's domain.
    """
    theta, e = _ellipse_arc_table(shape.thickness_ratio)
    u_max = shape.a0 * float(np.interp(RIDGED_HALF_ANGLE_RAD, theta, e))
    surf_len = _centre_line_length(shape)
    return (-u_max, u_max), (0.0, surf_len - _BASE_MARGIN_MM)


def _centre_line_tables(shape: FingerShape) -> tuple[np.ndarray, np.ndarray]:
    """Increasing s (axial y) and the arc length w(s) of the pad centre line from the apex."""
    s_body = np.linspace(shape.y_base, shape.y_cap, _N_BODY, endpoint=False)
    phi = np.linspace(0.0, 0.5 * np.pi, _N_CAP)
    s_cap = shape.y_cap + shape.cap_mm * np.sin(phi)
    s = np.concatenate([s_body, s_cap])
    s[-1] = shape.y_tip
    z = shape.half_thickness(s)
    seg = np.hypot(np.diff(s), np.diff(z))
    w = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    return s, w


def _centre_line_length(shape: FingerShape) -> float:
    return float(_centre_line_tables(shape)[1][0])


class FingerSurface:
    """The true surface of a phantom finger: base shape displaced along its normal by ridge relief.

    Skin coordinates (the pattern's): ``u`` is the signed arc length around the cross-section
    from the pad centre line (theta = 0), positive toward +x; ``w`` is the arc length along the
    pad centre line from the apex toward the base. Because every section is an ellipse with the
    same ratio ``k = b / a``, ``u = a(s) e(theta)`` with one arc-length table ``e``; ``w(s)`` is
    one table along the centre line. A point's true position is
    ``B(u, w) + relief(u, w) * n(u, w)`` with ``relief = relief_mm * (pattern(u, w) - 0.5) * fade``,
    ``fade`` going smoothly from 1 to 0 over the last ``fade_mm`` before the pattern's border.

    Parameters
    ----------
    shape : FingerShape.
    pattern : RidgePattern (core.phantom.pattern) defined in skin coordinates.
    relief_mm : crest-to-valley relief height, mm (0.03-0.08 typical, ~0.015 weak).
    fade_mm : width of the fade at the pattern's border, mm.
    """

    def __init__(self, shape: FingerShape, pattern, relief_mm: float, *, fade_mm: float = 1.0) -> None:
        if not (np.isfinite(relief_mm) and 0.0 <= relief_mm < 0.5):
            raise InputError(f"relief_mm must be in [0, 0.5) mm, got {relief_mm!r}")
        if not (np.isfinite(fade_mm) and fade_mm > 0):
            raise InputError(f"fade_mm must be positive, got {fade_mm!r}")
        self.shape = shape
        self.pattern = pattern
        self.relief_mm = float(relief_mm)
        self.fade_mm = float(fade_mm)
        self._build_chart(shape)
        u_rng = pattern.u_range_mm
        w_rng = pattern.w_range_mm
        self._pattern_box = (float(u_rng[0]), float(u_rng[1]), float(w_rng[0]), float(w_rng[1]))

    def _build_chart(self, shape: FingerShape) -> None:
        """The skin-chart tables of the elliptic sections (subclasses build their own)."""
        self.k = shape.thickness_ratio
        self._theta_tab, self._e_tab = _ellipse_arc_table(self.k)
        self.e_pi = float(self._e_tab[-1])
        s, w = _centre_line_tables(shape)
        self._s_tab = s                 # increasing
        self._w_tab = w                 # decreasing
        self._w_asc = w[::-1].copy()
        self._s_by_w = s[::-1].copy()
        self.length_w_mm = float(w[0])

    # -- coordinate tables ---------------------------------------------------------------------
    def s_of_w(self, w) -> np.ndarray:
        """Axial coordinate y (mm) of the section at centre-line arc length w (mm)."""
        return np.interp(np.asarray(w, dtype=np.float64), self._w_asc, self._s_by_w)

    def w_of_s(self, s) -> np.ndarray:
        """Centre-line arc length w (mm) from the apex at axial coordinate s (mm)."""
        return np.interp(np.asarray(s, dtype=np.float64), self._s_tab, self._w_tab)

    def half_perimeter(self, w) -> np.ndarray:
        """Largest |u| of the section at w (the nail centre line), mm."""
        return self.shape.half_width(self.s_of_w(w)) * self.e_pi

    def _e_of_theta(self, theta: np.ndarray) -> np.ndarray:
        return np.sign(theta) * np.interp(np.abs(theta), self._theta_tab, self._e_tab)

    def _theta_of_e(self, e: np.ndarray) -> np.ndarray:
        return np.sign(e) * np.interp(np.abs(e), self._e_tab, self._theta_tab)

    def to_uw(self, s, theta) -> tuple[np.ndarray, np.ndarray]:
        """Skin coordinates (u, w) in mm of shape parameters (s mm, theta radians in [-pi, pi])."""
        s = np.asarray(s, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        return self.shape.half_width(s) * self._e_of_theta(theta), self.w_of_s(s)

    def to_s_theta(self, u, w) -> tuple[np.ndarray, np.ndarray]:
        """Shape parameters (s mm, theta radians) of skin coordinates (u, w) mm.

        |u| beyond the section's half perimeter is clipped to the nail centre line (theta = +-pi).
        """
        u = np.asarray(u, dtype=np.float64)
        s = self.s_of_w(w)
        a = np.maximum(self.shape.half_width(s), 1e-12)
        e = np.clip(u / a, -self.e_pi, self.e_pi)
        return s, self._theta_of_e(e)

    def on_surface(self, u, w) -> np.ndarray:
        """True where (u, w) is on the modelled surface: 0 <= w <= length, |u| <= half perimeter."""
        u = np.asarray(u, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        return (w >= 0) & (w <= self.length_w_mm) & (np.abs(u) <= self.half_perimeter(w))

    def _u_bounds(self, w_rows: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """u at theta = t0 and t1 (radians) on the sections at w_rows, mm."""
        a = self.shape.half_width(self.s_of_w(w_rows))
        return a * self._e_of_theta(np.array(t0)), a * self._e_of_theta(np.array(t1))

    def _wrap_u(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """u moved across the nail centre line back into the section's range."""
        ph = np.maximum(self.half_perimeter(w), 1e-9)
        return np.mod(u + ph, 2.0 * ph) - ph

    # -- geometry -----------------------------------------------------------------------------
    def frame(self, u, w) -> SurfaceFrame:
        """Base-surface points, normals and tangents at skin points (see :class:`SurfaceFrame`).

        Parameters
        ----------
        u, w : broadcastable arrays, mm.
        """
        u, w = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(w, dtype=np.float64))
        shp = u.shape
        u, w = u.ravel(), w.ravel()
        k = self.k
        s = self.s_of_w(w)
        a, da = self.shape.half_width_and_slope(s)
        e = np.clip(u / np.maximum(a, 1e-12), -self.e_pi, self.e_pi)
        theta = self._theta_of_e(e)
        st, ct = np.sin(theta), np.cos(theta)
        n = len(u)
        points = np.empty((n, 3))
        points[:, 0] = a * st
        points[:, 1] = s
        points[:, 2] = k * a * ct
        nrm = np.empty((n, 3))
        kda = k * da
        inv = 1.0 / np.sqrt(k * k * st * st + kda * kda + ct * ct)
        nrm[:, 0] = k * st * inv
        nrm[:, 1] = -kda * inv
        nrm[:, 2] = ct * inv
        inv_ep = 1.0 / np.sqrt(ct * ct + (k * st) ** 2)
        t_u = np.empty((n, 3))
        t_u[:, 0] = ct * inv_ep
        t_u[:, 1] = 0.0
        t_u[:, 2] = -k * st * inv_ep
        dsdw = -1.0 / np.sqrt(1.0 + kda * kda)
        ratio = e * inv_ep
        t_w = np.empty((n, 3))
        t_w[:, 0] = da * (st - ratio * ct) * dsdw
        t_w[:, 1] = dsdw
        t_w[:, 2] = kda * (ct + ratio * st) * dsdw
        if shp != (n,):
            points, nrm, t_u, t_w = (x.reshape(shp + (3,)) for x in (points, nrm, t_u, t_w))
            s, theta = s.reshape(shp), theta.reshape(shp)
        return SurfaceFrame(points, nrm, t_u, t_w, s, theta)

    def _fade(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        u0, u1, w0, w1 = self._pattern_box
        d = np.minimum(np.minimum(u - u0, u1 - u), np.minimum(w - w0, w1 - w))
        return _smoothstep(d / self.fade_mm)

    def relief(self, u, w) -> np.ndarray:
        """Relief height along the normal, mm: ``relief_mm * (pattern(u, w) - 0.5) * fade``."""
        u, w = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(w, dtype=np.float64))
        return self.relief_mm * (self.pattern.sample(u, w) - 0.5) * self._fade(u, w)

    def ridge_profile(self, u, w) -> np.ndarray:
        """Faded ridge profile in [0, 1]: ``0.5 + (pattern(u, w) - 0.5) * fade`` (1 = crest).

        ``relief = relief_mm * (ridge_profile - 0.5)``; renderers use it for ink and albedo.
        """
        u, w = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(w, dtype=np.float64))
        return 0.5 + (self.pattern.sample(u, w) - 0.5) * self._fade(u, w)

    def relief_gradient(self, u, w) -> tuple[np.ndarray, np.ndarray]:
        """(d relief / du, d relief / dw), dimensionless (the fade's own slope is neglected)."""
        u, w = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(w, dtype=np.float64))
        gu, gw = self.pattern.sample_gradient(u, w)
        f = self.relief_mm * self._fade(u, w)
        return gu * f, gw * f

    def point_at(self, u, w, *, with_relief: bool = True) -> np.ndarray:
        """True surface points (..., 3) in the finger frame (mm) at skin coordinates (u, w) mm."""
        fr = self.frame(u, w)
        if not with_relief:
            return fr.points
        return fr.points + self.relief(u, w)[..., None] * fr.normals

    def relief_normals(self, u, w, frame: SurfaceFrame | None = None) -> np.ndarray:
        """Unit outward normals (..., 3) of the true (relief) surface, from the pattern gradient.

        ``normalize((t_u + h_u n) x (t_w + h_w n))`` oriented like n (curvature times relief
        terms are neglected: relative error below 1 %).
        """
        fr = self.frame(u, w) if frame is None else frame
        hu, hw = self.relief_gradient(u, w)
        su = fr.t_u + hu[..., None] * fr.normals
        sw = fr.t_w + hw[..., None] * fr.normals
        n = np.cross(sw, su)
        n *= np.sign(np.sum(n * fr.normals, axis=-1, keepdims=True))
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def sample(self, spacing_mm: float, *, theta_range: tuple[float, float] = (-np.pi, np.pi),
               w_range: tuple[float, float] | None = None) -> SurfaceSamples:
        """Dense samples of the true surface on a lattice of pitch ``spacing_mm`` in (u, w).

        Rows are at ``w = (i + 0.5) * spacing`` and columns at ``u = j * spacing``; only lattice
        points on the surface with theta in ``theta_range`` (radians) and w in ``w_range`` are
        kept. On the pad the 3D spacing equals the lattice pitch (u exactly, w to first order).

        Returns
        -------
        SurfaceSamples
        """
        if not (np.isfinite(spacing_mm) and spacing_mm > 0):
            raise InputError(f"spacing_mm must be positive, got {spacing_mm!r}")
        lo_w, hi_w = (0.0, self.length_w_mm) if w_range is None else w_range
        lo_w, hi_w = max(lo_w, 0.0), min(hi_w, self.length_w_mm)
        rows = np.arange(np.floor(lo_w / spacing_mm), np.ceil(hi_w / spacing_mm) + 1) + 0.5
        w_rows = rows * spacing_mm
        w_rows = w_rows[(w_rows >= lo_w) & (w_rows <= hi_w)]
        t0, t1 = max(theta_range[0], -np.pi), min(theta_range[1], np.pi)
        u_lo, u_hi = self._u_bounds(w_rows, t0, t1)
        j0 = np.ceil(u_lo / spacing_mm).astype(np.int64)
        j1 = np.floor(u_hi / spacing_mm).astype(np.int64)
        counts = np.maximum(j1 - j0 + 1, 0)
        total = int(counts.sum())
        row_idx = np.repeat(np.arange(len(w_rows)), counts)
        starts = np.cumsum(counts) - counts
        j = np.arange(total) - np.repeat(starts, counts) + np.repeat(j0, counts)
        u = j * spacing_mm
        w = w_rows[row_idx]
        fr = self.frame(u, w)
        h = self.relief(u, w)
        pts = fr.points + h[:, None] * fr.normals
        return SurfaceSamples(pts, fr.normals, fr.t_u, fr.t_w, u, w, h, float(spacing_mm))

    # -- truth ---------------------------------------------------------------------------------
    @cached_property
    def minutiae_mask(self) -> np.ndarray:
        """(M_pattern,) bool: pattern minutiae kept as true 3D minutiae (on the surface, full relief)."""
        m = self.pattern.minutiae
        u, w = np.asarray(m.u_mm, float), np.asarray(m.w_mm, float)
        if len(u) == 0:
            return np.zeros(0, bool)
        return self.on_surface(u, w) & (self._fade(u, w) >= 1.0 - 1e-9)

    def minutiae_3d(self) -> SurfaceMinutiae:
        """The true minutiae on the surface (pattern minutiae where the relief is at full strength).

        Returns
        -------
        SurfaceMinutiae with positions on the true surface and the 2D directions pushed forward
        by the base-surface Jacobian: ``t = t_u cos(d) - t_w sin(d)`` normalised (the 2D unit
        vector is ``(cos d, -sin d)`` in (u, w)).
        """
        m = self.pattern.minutiae
        keep = self.minutiae_mask
        u = np.asarray(m.u_mm, float)[keep]
        w = np.asarray(m.w_mm, float)[keep]
        d = np.asarray(m.direction, float)[keep]
        fr = self.frame(u, w)
        pos = fr.points + self.relief(u, w)[:, None] * fr.normals
        tan = fr.t_u * np.cos(d)[:, None] - fr.t_w * np.sin(d)[:, None]
        tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
        return SurfaceMinutiae(pos.reshape(-1, 3), tan.reshape(-1, 3), fr.normals.reshape(-1, 3),
                               np.asarray(m.type, np.int64)[keep], u, w, d)

    @cached_property
    def _locate_index(self) -> tuple[cKDTree, np.ndarray, np.ndarray]:
        smp = self.sample(_LOCATE_SPACING_MM)
        base = smp.points - smp.relief[:, None] * smp.normals
        return cKDTree(base), smp.u, smp.w

    def locate(self, points, *, iterations: int = 4) -> SurfaceLocation:
        """Foot points on the base surface and distances from the true surface of finger-frame points.

        A KD-tree on base-surface samples (0.1 mm) gives a start, then Gauss-Newton steps on the
        base surface (``J = [t_u, t_w]``) refine (u, w). Meant for points within about 1 mm of
        the surface (evaluations: "distance of a mapped point from the true surface", "true
        relief at the same surface point").

        Parameters
        ----------
        points : (N, 3) finger-frame points, mm.
        iterations : Gauss-Newton steps.

        Returns
        -------
        SurfaceLocation
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(pts)):
            raise InputError("locate() needs finite points")
        tree, su, sw = self._locate_index
        _, idx = tree.query(pts)
        u, w = su[idx].copy(), sw[idx].copy()
        for _ in range(iterations):
            fr = self.frame(u, w)
            r = pts - fr.points
            a11 = np.sum(fr.t_u * fr.t_u, 1)
            a12 = np.sum(fr.t_u * fr.t_w, 1)
            a22 = np.sum(fr.t_w * fr.t_w, 1)
            b1 = np.sum(fr.t_u * r, 1)
            b2 = np.sum(fr.t_w * r, 1)
            det = a11 * a22 - a12 * a12
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            du = (a22 * b1 - a12 * b2) / det
            dw = (a11 * b2 - a12 * b1) / det
            w = np.clip(w + dw, 0.0, self.length_w_mm)
            u = self._wrap_u(u + du, w)                     # across the nail centre line: wrap
        fr = self.frame(u, w)
        r = pts - fr.points
        base_off = np.sum(r * fr.normals, 1)
        tang = r - base_off[:, None] * fr.normals
        h = self.relief(u, w)
        inside = (w < self.length_w_mm - 1e-9) & (np.linalg.norm(tang, axis=1) < 1e-3)
        return SurfaceLocation(u, w, base_off - h, base_off, h, inside)
