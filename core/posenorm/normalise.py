"""Canonical finger pose from cross-sectional ellipses (paper: "Pose Normalization").

Slice along the axis, fit an ellipse per slice, fit a line to the stable band's centres, roll from the ellipses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError, PipelineError
from core.pointcloud import PointCloud
from core.pose import Pose
from core.posenorm.axis import AxisLine, fit_axis_line, provisional_axis
from core.posenorm.ellipse import (FIT_METHODS, MIN_SECTION_POINTS, SectionEllipse, breadth_angle,
                                   ellipse_residuals, fit_section_ellipse, orientation_std)

__all__ = ["PoseNormalisation", "SectionFits", "normalise_pose", "N_SLICES", "STABLE_BAND",
           "MAX_POINTS", "MIN_POINTS", "MIN_LENGTH_MM", "MIN_ELONGATION", "confidence"]

#: Slices along the axis over the cloud's extent (about 0.7 mm thick on a 28 mm finger).
N_SLICES = 40
#: The stable band, as fractions of the extent from the joint end: the paper drops the bottom
#: 10 % (joint) and the top 20 % (tip).
STABLE_BAND = (0.10, 0.80)
#: Larger clouds are stride-subsampled to this many points first (about 3000 points per slice;
#: more do not make the fits better: the ridges and the shape, not the point count, limit them).
MAX_POINTS = 120_000
#: Points per slice handed to the fit at most (stride subsample inside the slice).
MAX_SECTION_POINTS = 2500
#: Fewer points than this are not a finger scan.
MIN_POINTS = 2000
#: A cloud shorter than this along its axis is too short to slice (a finger's distal segment is
#: 24-32 mm; the stable band of a 10 mm cloud is 7 mm).
MIN_LENGTH_MM = 10.0
#: A cloud whose normals' scatter has ``1 - lambda_0 / lambda_1`` below this is not elongated
#: (a sphere or a cap of one gives 0-0.35, a finger scan 0.8-0.95).
MIN_ELONGATION = 0.5
#: Fewest fitted slices in the stable band.
MIN_BAND_SECTIONS = 6
#: Angle uncertainty (degrees) at which a confidence is 0.5 (see :func:`confidence`).
CONFIDENCE_SCALE_DEG = 2.0
#: Shape term of the roll uncertainty: ``SHAPE_ROLL_DEG / anisotropy^2`` degrees (0.5 degree at
#: anisotropy 0.15, 1 at 0.11, 5 at 0.05, 90 at 0.012). Calibrated on the realistic phantom
#: (truth-fused, 50 fingers each): median roll errors of 0.63 degree at median anisotropy 0.149
#: and 4.3 degrees at 0.051 (near-circular) both give about 0.012 x anisotropy^-2; an inverse
#: first power does not fit both.
SHAPE_ROLL_DEG = 0.012


@dataclass(frozen=True, eq=False)
class SectionFits:
    """The slices of one pass and their ellipses; per-slice arrays of length n.

    The slicing frame: slice i holds the points whose coordinate ``t = (p - origin) . axis`` lies
    in ``[edges[i], edges[i + 1])``; its 2D coordinates are ``((p - origin) . basis[0],
    (p - origin) . basis[1])``. ``axis`` points toward the fingertip.

    Attributes
    ----------
    origin : (3,) mm.
    axis : (3,) unit, toward the tip.
    basis : (2, 3) orthonormal, perpendicular to ``axis``, ``basis[0] x basis[1] = axis``.
    edges : (n + 1,) slice boundaries along ``axis``, mm.
    counts : (n,) points per slice (in the subsample used).
    ellipses : tuple of n SectionEllipse or None (not fitted: too few points or degenerate).
    in_band : (n,) bool, the slice is in the stable band and fitted.
    centres : (n, 3) ellipse centres in the cloud frame, NaN where not fitted, mm.
    residual_rms : (n,) rms distance of the slice's points from its ellipse, mm (NaN if not fitted).
    angle_std : (n,) standard deviation of the ellipse's orientation from its fit, radians
        (:func:`core.posenorm.ellipse.orientation_std`; NaN outside the band).
    breadth : (n,) direction of greatest breadth in the slice plane, radians modulo pi
        (:func:`core.posenorm.ellipse.breadth_angle`; NaN outside the band or where a flank is
        missing).
    coverage : (n, 2) mean unit vector from the ellipse centre to the slice's points (0 if not
        fitted): near 0 for a closed section, about 0.5-0.9 toward the side a sensor saw.
    line : AxisLine fitted to the band centres.
    line_weights : (n,) robust weight of each slice in the line fit (0 outside the band).
    """

    origin: np.ndarray
    axis: np.ndarray
    basis: np.ndarray
    edges: np.ndarray
    counts: np.ndarray
    ellipses: tuple
    in_band: np.ndarray
    centres: np.ndarray
    residual_rms: np.ndarray
    angle_std: np.ndarray
    breadth: np.ndarray
    coverage: np.ndarray
    line: AxisLine
    line_weights: np.ndarray

    def __len__(self) -> int:
        return len(self.counts)

    @property
    def mid(self) -> np.ndarray:
        """(n,) slice middles along the axis, mm."""
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    def slice_coordinates(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(slice index (N,) int, -1 outside; 2D coordinates (N, 2) mm) of cloud-frame points."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        t = d @ self.axis
        idx = np.searchsorted(self.edges, t, side="right") - 1
        idx = np.where((idx >= 0) & (idx < len(self.counts)), idx, -1)
        return idx, d @ self.basis.T


@dataclass(frozen=True, eq=False)
class PoseNormalisation:
    """Result of :func:`normalise_pose`.

    Attributes
    ----------
    pose : Pose finger frame -> cloud frame (docs/pose.md): ``pose.inverse().apply(points)`` is
        the cloud in the canonical pose (tip along +y, pad toward +z, origin on the axis at the
        distal end of the cloud).
    sections : SectionFits of the final pass (along the refined axis).
    first_pass : SectionFits of the first pass (along the provisional axis).
    roll_confidence, pitch_confidence, yaw_confidence : 0-1, see :func:`confidence`.
    roll_std_deg, pitch_std_deg, yaw_std_deg : the estimated uncertainties they come from, degrees.
    tip_confidence : 0-1, how clearly the tip end differs from the joint end (1: sections shrink
        to a rounded tip; low when the tip is missing). Multiplies every confidence.
    pad_confidence : 0-1, how clearly the points lie on one side of the sections (the side the
        sensor saw: the ridged pad). Multiplies the roll confidence.
    elongation : the cloud's elongation (see ProvisionalAxis.elongation).
    anisotropy : median (a - b) / (a + b) of the band ellipses (near 0: near-circular sections).
    points_used : points after the subsample.
    method : ellipse fit, ``"ams"`` or ``"direct"``.
    roll_method : ``"breadth"`` (both flanks in the cloud: the direction of greatest breadth) or
        ``"ellipse"`` (the ellipses' major axes: a single side scan).
    warnings : tuple of str: conditions a person should know (near-circular sections, tip unclear).
    """

    pose: Pose
    sections: SectionFits
    first_pass: SectionFits
    roll_confidence: float
    pitch_confidence: float
    yaw_confidence: float
    roll_std_deg: float
    pitch_std_deg: float
    yaw_std_deg: float
    tip_confidence: float
    pad_confidence: float
    elongation: float
    anisotropy: float
    points_used: int
    method: str
    roll_method: str
    warnings: tuple = ()

    @property
    def angles_deg(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of the finger in the cloud frame, degrees (docs/pose.md)."""
        return self.pose.euler_deg

    @property
    def confidences(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) confidences, 0-1."""
        return self.roll_confidence, self.pitch_confidence, self.yaw_confidence

    def normalise(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) cloud-frame points in the canonical finger frame, mm."""
        return self.pose.inverse().apply(points)

    def to_dict(self) -> dict:
        """JSON-ready summary (the pose, angles, confidences, per-slice ellipses in the band)."""
        s = self.sections
        band = [i for i in range(len(s)) if s.in_band[i]]
        return {
            "pose": self.pose.to_dict(),
            "roll_confidence": self.roll_confidence, "pitch_confidence": self.pitch_confidence,
            "yaw_confidence": self.yaw_confidence, "roll_std_deg": self.roll_std_deg,
            "pitch_std_deg": self.pitch_std_deg, "yaw_std_deg": self.yaw_std_deg,
            "tip_confidence": self.tip_confidence, "pad_confidence": self.pad_confidence,
            "elongation": self.elongation, "anisotropy": self.anisotropy,
            "points_used": self.points_used, "method": self.method, "roll_method": self.roll_method,
            "slices": len(s), "band_slices": len(band), "warnings": list(self.warnings),
            "band_ellipses": [{"position_mm": float(s.mid[i]), "centre_mm": s.centres[i].tolist(),
                               "major_mm": s.ellipses[i].major, "minor_mm": s.ellipses[i].minor,
                               "residual_rms_mm": float(s.residual_rms[i])} for i in band],
        }


def confidence(std_deg: float, scale_deg: float = CONFIDENCE_SCALE_DEG) -> float:
    """Map an angle uncertainty to 0-1: ``1 / (1 + (std / scale)^2)`` (0.5 at ``scale``)."""
    if not np.isfinite(std_deg):
        return 0.0
    return float(1.0 / (1.0 + (std_deg / scale_deg) ** 2))


def normalise_pose(points, *, method: str = "ams", n_slices: int = N_SLICES,
                   band: tuple[float, float] = STABLE_BAND, max_points: int = MAX_POINTS,
                   roll_from: str = "auto") -> PoseNormalisation:
    """Estimate the canonical finger pose of a 3D finger cloud (fused or a single scan).

    Steps (paper: "Pose Normalization"; deviations in docs/pipeline/pose.md): a provisional axis
    from the surface normals; which end is the tip (the sections shrink there); slices along the
    axis with an ellipse per slice; a robust line through the stable band's centres; one more pass
    along that line; roll from the band sections' width direction (their greatest breadth when
    both flanks are in the cloud, else the ellipses' major axis: an axis, modulo 180 degrees) with
    the sign fixed by the pad side (the points lie on the side the sensor saw, the ridged pad).

    Parameters
    ----------
    points : (N, 3) mm, or a PointCloud, in any pose.
    method : ellipse fit, ``"ams"`` (default) or ``"direct"``.
    n_slices : slices over the cloud's extent along the axis.
    band : stable band as fractions of the extent from the joint end.
    max_points : stride subsample to at most this many points first.
    roll_from : ``"auto"`` (the greatest breadth where both flanks are in the cloud, else the
        ellipses) or ``"ellipse"`` (the ellipses' major axes only: the paper's rule, for comparison).

    Returns
    -------
    PoseNormalisation

    Raises
    ------
    InputError
        Fewer than :data:`MIN_POINTS` points, non-finite points, a cloud that is not elongated
        (a sphere, a blob) or shorter than :data:`MIN_LENGTH_MM` along its axis.
    PipelineError
        Fewer than 6 slices of the stable band could be fitted.
    """
    pts = _validated(points)
    if roll_from not in ("auto", "ellipse"):
        raise InputError(f"roll_from must be 'auto' or 'ellipse', got {roll_from!r}")
    if method not in FIT_METHODS:
        raise InputError(f"unknown ellipse fit {method!r}; use one of {sorted(FIT_METHODS)}")
    if not (0.0 <= band[0] < band[1] <= 1.0):
        raise InputError(f"the stable band must be 0 <= lo < hi <= 1, got {band}")
    if n_slices < 2 * MIN_BAND_SECTIONS:
        raise InputError(f"n_slices must be at least {2 * MIN_BAND_SECTIONS}, got {n_slices}")
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(np.int64)]
    prov = provisional_axis(pts)
    if prov.elongation < MIN_ELONGATION:
        raise InputError(f"the cloud is not elongated like a finger (elongation {prov.elongation:.2f}, "
                         f"a finger scan has 0.8-0.95): check that it is one finger's distal segment")
    axis, tip_conf = _orient_to_tip(pts, prov.centroid, prov.direction, n_slices)
    first = _slice_and_fit(pts, prov.centroid, axis, n_slices, band, method, roll=False)
    direction = first.line.direction * np.sign(first.line.direction @ axis)
    final = _slice_and_fit(pts, first.line.point, direction, n_slices, band, method)
    y = final.line.direction * np.sign(final.line.direction @ direction)
    z, roll_std, pad_conf, anis, roll_method = _roll_axis(final, y, use_breadth=roll_from == "auto")
    x = np.cross(y, z)
    rotation = np.column_stack([x, y, z])
    t_apex = float(np.percentile((pts - final.line.point) @ y, 99.9))
    pose = Pose(rotation, final.line.point + t_apex * y)
    pitch_std, yaw_std = _axis_std(final, x, z)
    warnings = []
    if tip_conf < 0.5:
        warnings.append("the tip end is unclear (tip missing?): the axis may point to the joint")
    if anis < 0.04:
        warnings.append(f"the sections are nearly circular (anisotropy {anis:.3f}): roll is weak")
    if pad_conf < 0.5:
        warnings.append("the points surround the sections evenly: the pad side (roll sign) is unclear")
    return PoseNormalisation(
        pose, final, first,
        roll_confidence=confidence(roll_std) * tip_conf * pad_conf,
        pitch_confidence=confidence(pitch_std) * tip_conf,
        yaw_confidence=confidence(yaw_std) * tip_conf,
        roll_std_deg=roll_std, pitch_std_deg=pitch_std, yaw_std_deg=yaw_std,
        tip_confidence=tip_conf, pad_confidence=pad_conf, elongation=prov.elongation,
        anisotropy=anis, points_used=len(pts), method=method, roll_method=roll_method,
        warnings=tuple(warnings))


# ------------------------------------------------------------------------------------- steps

def _validated(points) -> np.ndarray:
    if isinstance(points, PointCloud):
        pts = points.points
    else:
        pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("the cloud has NaN or infinite coordinates; drop those points first")
    if len(pts) < MIN_POINTS:
        raise InputError(f"{len(pts)} points are too few for pose normalisation; a finger scan "
                         f"has at least {MIN_POINTS}")
    return pts


def _extent(t: np.ndarray) -> tuple[float, float]:
    lo, hi = np.percentile(t, [0.05, 99.95])
    if hi - lo < MIN_LENGTH_MM:
        raise InputError(f"the cloud spans only {hi - lo:.1f} mm along its axis, too short to slice; "
                         f"pose normalisation needs at least {MIN_LENGTH_MM:g} mm of the finger")
    return float(lo), float(hi)


def _orient_to_tip(pts: np.ndarray, centre: np.ndarray, axis: np.ndarray,
                   n_slices: int) -> tuple[np.ndarray, float]:
    """Point ``axis`` to the tip: the end whose sections are smaller (they shrink to the apex).

    The spread of each slice is the rms distance of its points from their own mean (no fit: the
    tip slices are small arcs). Compares the outer fifth at each end; the confidence grows with
    the log ratio of their median spreads (a full tip gives about 0.4, a finger cut below the
    tip about 0.1, a cylinder 0).
    """
    d = pts - centre
    t = d @ axis
    lo, hi = _extent(t)
    idx = np.clip(((t - lo) / (hi - lo) * n_slices).astype(np.int64), 0, n_slices - 1)
    q = d - np.outer(t, axis)
    n = np.bincount(idx, minlength=n_slices).astype(float)
    s1 = np.stack([np.bincount(idx, q[:, k], minlength=n_slices) for k in range(3)], axis=1)
    s2 = np.bincount(idx, np.sum(q * q, axis=1), minlength=n_slices)
    ok = n >= MIN_SECTION_POINTS
    spread = np.full(n_slices, np.nan)
    mean = s1[ok] / n[ok, None]
    spread[ok] = np.sqrt(np.maximum(s2[ok] / n[ok] - np.sum(mean * mean, axis=1), 0.0))
    k = max(n_slices // 5, 2)
    low_end, high_end = np.nanmedian(spread[:k]), np.nanmedian(spread[-k:])
    if not (np.isfinite(low_end) and np.isfinite(high_end)) or min(low_end, high_end) <= 0:
        return axis, 0.0
    log_ratio = float(np.log(low_end / high_end))          # > 0: the high end is smaller: the tip
    conf = float(np.clip(abs(log_ratio) / 0.15, 0.0, 1.0))
    return (axis if log_ratio >= 0 else -axis), conf


def _basis(axis: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal basis of the plane perpendicular to ``axis`` with e0 x e1 = axis."""
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    e0 = np.cross(helper, axis)
    e0 /= np.linalg.norm(e0)
    return np.stack([e0, np.cross(axis, e0)])


def _slice_and_fit(pts: np.ndarray, origin: np.ndarray, axis: np.ndarray, n_slices: int,
                   band: tuple[float, float], method: str, *, roll: bool = True) -> SectionFits:
    """Cut the cloud into slices along ``axis``, fit an ellipse per slice and a line to the band.

    ``roll``: also measure what the roll needs in the band (orientation uncertainty, breadth).
    """
    axis = axis / np.linalg.norm(axis)
    basis = _basis(axis)
    d = pts - origin
    t = d @ axis
    lo, hi = _extent(t)
    edges = np.linspace(lo, hi, n_slices + 1)
    idx = np.searchsorted(edges, t, side="right") - 1
    inside = (idx >= 0) & (idx < n_slices)
    order = np.flatnonzero(inside)[np.argsort(idx[inside], kind="stable")]
    counts = np.bincount(idx[inside], minlength=n_slices)
    starts = np.concatenate([[0], np.cumsum(counts)])
    frac = (0.5 * (edges[:-1] + edges[1:]) - lo) / (hi - lo)
    in_band_pos = (frac >= band[0]) & (frac <= band[1])
    ellipses: list[SectionEllipse | None] = []
    centres = np.full((n_slices, 3), np.nan)
    rms = np.full(n_slices, np.nan)
    angle_std = np.full(n_slices, np.nan)
    breadth = np.full(n_slices, np.nan)
    coverage = np.zeros((n_slices, 2))
    for i in range(n_slices):
        sel = order[starts[i]:starts[i + 1]]
        if len(sel) > MAX_SECTION_POINTS:
            sel = sel[np.linspace(0, len(sel) - 1, MAX_SECTION_POINTS).astype(np.int64)]
        q = d[sel] @ basis.T
        ell = fit_section_ellipse(q, method) if len(sel) >= MIN_SECTION_POINTS else None
        ellipses.append(ell)
        if ell is not None:
            centres[i] = origin + axis * 0.5 * (edges[i] + edges[i + 1]) + ell.centre @ basis
            rms[i] = float(np.sqrt(np.mean(ellipse_residuals(ell, q) ** 2)))
            v = q - ell.centre
            coverage[i] = np.mean(v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12), axis=0)
            if roll and in_band_pos[i]:
                angle_std[i] = orientation_std(ell, q)
                breadth[i] = breadth_angle(ell, q)
    fitted = np.array([e is not None for e in ellipses])
    in_band = in_band_pos & fitted
    if np.count_nonzero(in_band) < MIN_BAND_SECTIONS:
        raise PipelineError(f"only {np.count_nonzero(in_band)} slices of the stable band could be fitted "
                            f"with an ellipse (need {MIN_BAND_SECTIONS}); the cloud has "
                            f"{len(pts)} points: is the middle of the finger missing, or the cloud too sparse?")
    band_idx = np.flatnonzero(in_band)
    line = fit_axis_line(centres[band_idx], counts[band_idx].astype(float))
    weights = np.zeros(n_slices)
    weights[band_idx] = line.weights
    return SectionFits(origin.copy(), axis, basis, edges, counts, tuple(ellipses), in_band, centres,
                       rms, angle_std, breadth, coverage, line, weights)


def _axial_mean(angle: np.ndarray, weight: np.ndarray) -> tuple[float, float]:
    """Weighted mean of axis angles (modulo pi, as doubled angles) and its standard error.

    The error combines the scatter over sqrt(n_eff) and half the difference between the means of
    the lower and upper halves of the band (a drift along the finger), radians.
    """
    phase = np.exp(2j * angle)
    total = np.sum(weight * phase)
    mean = 0.5 * np.angle(total)
    resultant = float(np.abs(total) / weight.sum())
    n_eff = weight.sum() ** 2 / np.sum(weight * weight)
    spread = np.sqrt(max(-2.0 * np.log(max(resultant, 1e-12)), 0.0)) / 2.0
    half = len(angle) // 2
    means = [0.5 * np.angle(np.sum(weight[s] * phase[s])) for s in (slice(0, half), slice(half, None))]
    split = abs(0.5 * np.angle(np.exp(2j * (means[0] - means[1]))))
    return float(mean), float(np.hypot(spread / np.sqrt(n_eff), 0.5 * split))


def _roll_axis(fits: SectionFits, y: np.ndarray, *, use_breadth: bool = True) -> tuple[np.ndarray, float, float, float, str]:
    """The pad normal z (unit, perpendicular to y) from the band ellipses, and its uncertainty.

    The width direction of the sections is their major axis (an axis: defined modulo 180
    degrees, averaged as doubled angles); where both flanks are in the cloud (a fused cloud), the
    direction of greatest breadth near it replaces it (``"breadth"``), else the ellipses'
    (``"ellipse"``). z is perpendicular to it and to y; its sign: the pad is the side where the
    points are (the sensor saw the ridged pad; the nail side is unseen or sparse).

    The uncertainty adds a shape term, ``SHAPE_ROLL_DEG / anisotropy^2``: a real section is not an
    ellipse, and the less eccentric it is, the more a small deviation turns its axes.

    Returns
    -------
    (z (3,), roll std in degrees, pad confidence 0-1, median anisotropy, roll method)
    """
    band = np.flatnonzero(fits.in_band & (fits.line_weights > 0))
    anis = np.array([fits.ellipses[i].anisotropy for i in band])
    w = fits.counts[band].astype(float) * anis
    if w.sum() <= 0:
        w = np.ones(len(band))
    breadth = fits.breadth[band]
    seen = np.isfinite(breadth)
    if use_breadth and np.count_nonzero(seen) >= MIN_BAND_SECTIONS:
        mean_angle, std = _axial_mean(breadth[seen], w[seen])
        method = "breadth"
    else:
        mean_angle, std = _axial_mean(np.array([fits.ellipses[i].angle for i in band]), w)
        fit = float(np.median(fits.angle_std[band]))      # common to all slices: not averaged out
        std = float(np.hypot(std, fit))
        method = "ellipse"
    anisotropy = float(np.median(anis))
    shape = SHAPE_ROLL_DEG / max(anisotropy, 1e-6) ** 2
    roll_std = float(np.hypot(np.degrees(std), shape))
    minor2 = np.array([-np.sin(mean_angle), np.cos(mean_angle)])
    z = minor2 @ fits.basis
    z = z - (z @ y) * y
    z /= np.linalg.norm(z)
    side = _pad_side(fits, band)
    cos_side = float(side @ z)
    z = z if cos_side >= 0 else -z
    pad_conf = float(np.clip(abs(cos_side) * np.linalg.norm(side) / 0.1, 0.0, 1.0))
    return z, roll_std, pad_conf, anisotropy, method


def _pad_side(fits: SectionFits, band: np.ndarray) -> np.ndarray:
    """(3,) mean unit vector from each band ellipse's centre to its slice's points (cloud frame).

    Its length is near 0 when the points surround the sections evenly and about 0.5-0.9 for the
    part of a section that a sensor sees.
    """
    w = fits.counts[band].astype(float)
    return (w[:, None] * fits.coverage[band]).sum(axis=0) / max(w.sum(), 1.0) @ fits.basis


def _axis_std(fits: SectionFits, x: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """(pitch std, yaw std) in degrees of the fitted axis direction.

    Two parts per component: the statistical error of the line's slope (residual rms over the
    spread of the centres along the line, over sqrt of their number) and half the difference
    between lines fitted to the lower and upper halves of the band (systematic bends). Pitch
    tilts the axis toward z, yaw toward -x (docs/pose.md).
    """
    line = fits.line
    w = line.weights
    live = w > 0
    pos, res, w = line.position[live], line.residuals[live], w[live]
    wsum = w.sum()
    n_eff = wsum ** 2 / np.sum(w * w)
    spread_t = np.sqrt(np.sum(w * (pos - np.sum(w * pos) / wsum) ** 2) / wsum)
    stds = []
    order = np.argsort(pos)
    half = len(order) // 2
    parts = [order[:half], order[half:]]
    dirs = []
    for part in parts:
        if len(part) >= 3:
            c = line.point + np.outer(pos[part], line.direction) + res[part]
            d = fit_axis_line(c, w[part], iterations=0).direction
            dirs.append(d * np.sign(d @ line.direction))
    for e in (z, x):
        r = res @ e
        rms = np.sqrt(np.sum(w * r * r) / wsum)
        stat = rms / max(spread_t, 1e-9) / np.sqrt(n_eff)
        split = 0.5 * abs(float((dirs[0] - dirs[1]) @ e)) if len(dirs) == 2 else 0.0
        stds.append(float(np.degrees(np.hypot(stat, split))))
    return stds[0], stds[1]
