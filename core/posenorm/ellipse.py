"""Ellipse fits to the cross-sections of a finger (paper: "Pose Normalization", eqs. ellipse-angle).

OpenCV's fits (AMS by default, the paper's direct fit on request) with the axes ordered major first.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError

__all__ = ["SectionEllipse", "FIT_METHODS", "fit_section_ellipse", "ellipse_points",
           "ellipse_residuals", "orientation_std", "breadth_angle", "MIN_SECTION_POINTS", "ARC_DEGREES_OF_FREEDOM",
           "SHAPE_DEVIATION"]

#: A slice needs this many points to be fitted (the conic has 5 degrees of freedom; a partial
#: arc with ridge relief needs many more for a stable orientation).
MIN_SECTION_POINTS = 40

#: A fitted ellipse flatter than this (b / a) is degenerate (a line, a scanned plane), not a
#: finger section (b / a is 0.7-1 for fingers).
MIN_AXIS_RATIO = 0.1

#: Fit methods: ``"ams"`` is ``cv2.fitEllipseAMS`` (approximate mean square; well behaved on
#: partial arcs), ``"direct"`` is ``cv2.fitEllipseDirect`` (Fitzgibbon's direct least squares with
#: the constraint 4AC - B^2 = 1, the paper's eqs. ellipse..H). The choice is measured in
#: docs/pipeline/pose.md ("Which ellipse fit").
FIT_METHODS = {"ams": cv2.fitEllipseAMS, "direct": cv2.fitEllipseDirect}
#: Independent pieces of information per fitted arc assumed by :func:`orientation_std`: the
#: residuals of a real section (ridges, a shape that is not an ellipse) are smooth along the arc,
#: not independent per point.
ARC_DEGREES_OF_FREEDOM = 12
#: Assumed rms deviation of a finger's section from its best ellipse, as a fraction of the
#: semi-major axis (the realistic phantom's sections: 1-2 %).
SHAPE_DEVIATION = 0.01


@dataclass(frozen=True)
class SectionEllipse:
    """An ellipse fitted to one slice, in the slice plane's 2D coordinates (mm).

    Attributes
    ----------
    centre : (2,) float64, centre (the paper's X_C, Y_C), mm.
    major : semi-major axis a, mm.
    minor : semi-minor axis b <= a, mm.
    angle : direction of the major axis, radians in [0, pi) (an axis: defined modulo pi; the
        paper's theta after its case distinctions, which only order the axes).
    """

    centre: np.ndarray
    major: float
    minor: float
    angle: float

    @property
    def anisotropy(self) -> float:
        """(a - b) / (a + b): 0 for a circle, the larger the better roll is defined."""
        return (self.major - self.minor) / (self.major + self.minor)

    @property
    def major_direction(self) -> np.ndarray:
        """(2,) unit vector along the major axis (sign arbitrary)."""
        return np.array([np.cos(self.angle), np.sin(self.angle)])

    @property
    def minor_direction(self) -> np.ndarray:
        """(2,) unit vector along the minor axis: the major direction turned by +90 degrees."""
        return np.array([-np.sin(self.angle), np.cos(self.angle)])


def fit_section_ellipse(points: np.ndarray, method: str = "ams") -> SectionEllipse | None:
    """Fit an ellipse to the 2D points of one slice.

    Parameters
    ----------
    points : (N, 2) slice-plane coordinates, mm; N >= :data:`MIN_SECTION_POINTS`.
    method : ``"ams"`` or ``"direct"`` (see :data:`FIT_METHODS`).

    Returns
    -------
    SectionEllipse, or None when the fit is degenerate (a line, a hyperbola-like blow-up, non-finite
    output, an ellipse far larger than the points' own spread, or flatter than
    :data:`MIN_AXIS_RATIO`).

    Raises
    ------
    InputError
        On an unknown method or points that are not (N, 2).
    """
    if method not in FIT_METHODS:
        raise InputError(f"unknown ellipse fit {method!r}; use one of {sorted(FIT_METHODS)}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"a section is (N, 2) points, got shape {pts.shape}")
    if len(pts) < MIN_SECTION_POINTS:
        return None
    mean = pts.mean(axis=0)
    local = pts - mean                        # float32 fits stay accurate near the origin
    spread = float(np.sqrt(np.max(np.sum(local * local, axis=1))))
    if not spread > 0:
        return None
    try:
        (cx, cy), (w, h), angle_deg = FIT_METHODS[method](local.astype(np.float32))
    except cv2.error:
        return None
    values = np.array([cx, cy, w, h, angle_deg], float)
    if not np.all(np.isfinite(values)) or min(w, h) <= 0:
        return None
    major, minor = 0.5 * max(w, h), 0.5 * min(w, h)
    centre_off = float(np.hypot(cx, cy))
    if major > 4.0 * spread or centre_off > 3.0 * spread or minor < MIN_AXIS_RATIO * major:
        return None
    angle = np.radians(angle_deg) + (0.0 if w >= h else 0.5 * np.pi)   # order the axes: major first
    return SectionEllipse(np.array([cx, cy]) + mean, float(major), float(minor), float(np.mod(angle, np.pi)))


def ellipse_points(ellipse: SectionEllipse, n: int = 180) -> np.ndarray:
    """(n, 2) points evenly spaced in the ellipse parameter, for drawing, mm."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return (ellipse.centre + np.outer(ellipse.major * np.cos(t), ellipse.major_direction)
            + np.outer(ellipse.minor * np.sin(t), ellipse.minor_direction))


def ellipse_residuals(ellipse: SectionEllipse, points: np.ndarray) -> np.ndarray:
    """(N,) approximate signed geometric distances of 2D points from the ellipse, mm (+ outside).

    First-order (Sampson-like) distance of the normalised implicit form
    ``f = (x'/a)^2 + (y'/b)^2 - 1`` divided by its gradient norm; exact on the axes, within a few
    percent elsewhere for distances much smaller than b.
    """
    d = np.asarray(points, dtype=np.float64) - ellipse.centre
    xp = d @ ellipse.major_direction
    yp = d @ ellipse.minor_direction
    a2, b2 = ellipse.major ** 2, ellipse.minor ** 2
    f = xp * xp / a2 + yp * yp / b2 - 1.0
    g = 2.0 * np.hypot(xp / a2, yp / b2)
    return f / np.maximum(g, 1e-12)


def orientation_std(ellipse: SectionEllipse, points: np.ndarray,
                    dof: int = ARC_DEGREES_OF_FREEDOM, shape_floor: float = SHAPE_DEVIATION) -> float:
    """Standard deviation (radians) of the fitted major-axis angle, from the fit's Jacobian.

    Linearised least squares on the geometric residuals r(centre, a, b, angle):
    ``cov = s^2 (J^T J)^-1 * N / dof`` with ``s`` the residual rms over the N points, at least
    ``shape_floor * a`` (a finger is not an ellipse; a flexible fit hides part of the difference
    in its parameters, so the residual alone understates it), and ``dof`` independent pieces of
    information per arc (the residuals are correlated along the arc). Large when the arc is
    short (a side scan: the orientation is extrapolated) or the section is nearly circular (the
    orientation is undefined: J's angle column vanishes as a -> b).
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > 1000:                  # the estimate does not depend on N (see the formula)
        pts = pts[np.linspace(0, len(pts) - 1, 1000).astype(np.int64)]
    r0 = ellipse_residuals(ellipse, pts)
    base = np.array([ellipse.centre[0], ellipse.centre[1], ellipse.major, ellipse.minor, ellipse.angle])
    steps = np.array([1e-4, 1e-4, 1e-4, 1e-4, 1e-5])      # centre, a, b (mm), angle (rad)
    jac = np.empty((len(pts), 5))
    for k in range(5):
        p = base.copy()
        p[k] += steps[k]
        moved = SectionEllipse(p[:2], float(p[2]), float(p[3]), float(p[4]))
        jac[:, k] = (ellipse_residuals(moved, pts) - r0) / steps[k]
    s2 = max(float(np.mean(r0 * r0)), (shape_floor * ellipse.major) ** 2)
    jtj = jac.T @ jac
    try:
        inv = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        return float("inf")
    var = s2 * inv[4, 4] * len(pts) / max(dof, 1)
    return float(np.sqrt(var)) if np.isfinite(var) and var >= 0 else float("inf")


#: Half-width of the search of :func:`breadth_angle` around the ellipse's major axis, radians.
BREADTH_SEARCH_RAD = np.radians(10.0)
#: A flank counts as seen when points fall in 9 of the 10 sectors of +-25 degrees around it.
_FLANK_HALF_RAD = np.radians(25.0)


def breadth_angle(ellipse: SectionEllipse, points: np.ndarray) -> float:
    """Direction of the section's greatest breadth near the ellipse's major axis, radians (mod pi).

    The breadth in direction phi is the distance between the two support lines perpendicular to
    it (the 0.5 % most extreme projections on each side, robust to stray points; only the points
    within 25 degrees of the two flanks can be extreme there); a parabola through the breadths at
    11 angles within +-10 degrees gives its maximum. Any deformation that keeps a mirror symmetry
    of the section (pad-nail or left-right) leaves this direction on the frame's axis, whereas the
    ellipse fitted to the pad side alone turns with a left-right asymmetry of the flanks
    (docs/pipeline/pose.md). NaN when either flank (the points around the major axis' two ends)
    is not in the slice, or the breadth has no maximum there (near-circular sections).
    """
    d = np.asarray(points, dtype=np.float64) - ellipse.centre
    psi = np.arctan2(d[:, 1], d[:, 0])
    offsets = np.linspace(-BREADTH_SEARCH_RAD, BREADTH_SEARCH_RAD, 11)
    phis = ellipse.angle + offsets
    dirs = np.stack([np.cos(phis), np.sin(phis)])
    support = []
    for sign, end in ((1.0, ellipse.angle), (-1.0, ellipse.angle + np.pi)):
        rel = np.angle(np.exp(1j * (psi - end)))
        near = np.abs(rel) < _FLANK_HALF_RAD
        hist = np.histogram(rel[near], bins=10, range=(-_FLANK_HALF_RAD, _FLANK_HALF_RAD))[0]
        if np.count_nonzero(hist) < 9:
            return float("nan")
        proj = sign * (d[near] @ dirs)                       # (m, 11), larger = farther out
        k = max(int(0.005 * len(d)), 1)
        support.append(np.partition(proj, len(proj) - k, axis=0)[len(proj) - k])
    breadth = support[0] + support[1]
    c2, c1, _ = np.polyfit(offsets, breadth, 2)
    if not c2 < 0:
        return float("nan")
    peak = -c1 / (2.0 * c2)
    if abs(peak) > BREADTH_SEARCH_RAD:
        return float("nan")
    return float(np.mod(ellipse.angle + peak, np.pi))
