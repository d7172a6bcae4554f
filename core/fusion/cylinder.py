"""Rough alignment of two side scans from shape and ridges: a common finger axis, then the ridge
relief correlated on a cylinder about it (the fallback's global step).

Shape alone fixes four of the six degrees of freedom (the finger's axis); the roll about the axis
and the slide along it are found by one FFT correlation of the two scans' cylindrical relief maps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from core.errors import PipelineError
from core.fusion.coarse import RigidFit
from core.fusion.refine import subsample
from core.fusion.ridges import RIDGE_SMOOTH_MM, RIDGE_WINDOW_MM, fill_gaps, masked_ncc, normalise_ridges
from core.fusion import transforms
from core.pose import Pose

#: Reference radius of the cylindrical maps, mm (a finger's: only the map's aspect depends on it).
CYLINDER_RADIUS_MM = 8.0
#: Half-range of the angle around the axis mapped for each scan, radians.
_PHI_MAX = np.radians(115.0)


def axis_frame(points: np.ndarray, *, slice_mm: float = 1.0, max_points: int = 40000) -> Pose:
    """The frame of a partial finger scan's axis: scan frame -> (x, y = axis toward +y of the scan,
    z = toward the scanner), origin on the axis.

    The axis direction starts from the points' principal direction; cross-sections 1 mm thick in
    the middle of the scan (10-70 % of its length from the base) get a circle each (algebraic
    least squares, all slices at once), and a line through the circle centres gives the axis.

    Parameters
    ----------
    points : (N, 3) one scan in its scanner frame (looking along -z), mm.
    slice_mm : thickness of the cross-sections, mm.
    max_points : subsample size.

    Returns
    -------
    Pose, scan frame -> axis frame.

    Raises
    ------
    PipelineError : too few cross-sections to fit an axis.
    """
    p = points[subsample(len(points), max_points, 7)]
    c = p.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((p - c).T))
    a = vecs[:, 2] * (1.0 if vecs[1, 2] >= 0 else -1.0)
    ez, ex = _across(a)
    s = (p - c) @ a
    x, z = (p - c) @ ex, (p - c) @ ez
    lo, hi = np.percentile(s, [10.0, 70.0])
    inside = (s >= lo) & (s < hi)
    k = np.floor((s[inside] - lo) / slice_mm).astype(np.int64)
    x, z = x[inside], z[inside]
    n = int(k.max()) + 1 if len(k) else 0
    centres, heights = _circle_centres(k, x, z, n, slice_mm, lo)
    if len(heights) < 3:
        raise PipelineError("the scan is too short to find the finger's axis (fewer than 3 cross-sections)")
    design = np.stack([np.ones_like(heights), heights], axis=1)
    (cx0, cx1), (cz0, cz1) = (np.linalg.lstsq(design, centres[:, j], rcond=None)[0] for j in (0, 1))
    origin = c + ex * cx0 + ez * cz0
    axis = a + ex * cx1 + ez * cz1
    axis /= np.linalg.norm(axis)
    ez, ex = _across(axis)
    rot = np.stack([ex, axis, ez])
    return Pose(rot, -rot @ origin)


def _across(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit z (the scanner's +z made orthogonal to ``axis``) and x = axis x z."""
    ez = np.array([0.0, 0.0, 1.0]) - axis * axis[2]
    ez /= np.linalg.norm(ez)
    return ez, np.cross(axis, ez)


def _circle_centres(k, x, z, n, slice_mm, lo):
    """Kasa circle fit ``x^2 + z^2 = 2 a x + 2 b z + c`` of every slice at once (bincount sums,
    batched 3x3 solves). Returns (centres (S, 2), slice heights (S,)) of slices with 50+ points."""
    r2 = x * x + z * z
    sums = lambda v: np.bincount(k, v, n)          # noqa: E731
    sxx, sxz, szz, sx, sz, cnt = sums(x * x), sums(x * z), sums(z * z), sums(x), sums(z), sums(np.ones_like(x))
    mat = np.stack([np.stack([4 * sxx, 4 * sxz, 2 * sx], -1), np.stack([4 * sxz, 4 * szz, 2 * sz], -1),
                    np.stack([2 * sx, 2 * sz, cnt], -1)], axis=1)
    rhs = np.stack([sums(2 * x * r2), sums(2 * z * r2), sums(r2)], axis=-1)
    good = (cnt >= 50) & (np.abs(np.linalg.det(mat)) > 1e-12)
    if not good.any():
        return np.zeros((0, 2)), np.zeros(0)
    sol = np.linalg.solve(mat[good], rhs[good][..., None])[..., 0]
    return sol[:, :2], (np.flatnonzero(good) + 0.5) * slice_mm + lo


@dataclass(frozen=True, eq=False)
class CylinderMap:
    """A scan's ridge relief on the cylinder about an axis.

    Pixel (col, row) is at angle ``phi = phi0 + col * pitch / radius`` about the axis (phi =
    atan2(x, z) in the axis frame, 0 toward the scanner) and height ``y = y0 - row * pitch``.

    Attributes
    ----------
    ridges : (H, W) float32, normalised local depth (0 outside ``mask``).
    mask : (H, W) bool.
    phi0, y0 : radians and mm of pixel (0, 0); pitch : mm; radius : mm.
    """

    ridges: np.ndarray
    mask: np.ndarray
    phi0: float
    y0: float
    pitch: float
    radius: float


def cylinder_map(points: np.ndarray, normals: np.ndarray, depth: np.ndarray, frame: Pose, *,
                 pitch_mm: float = 0.1, radius_mm: float = CYLINDER_RADIUS_MM,
                 max_points: int = 600000) -> CylinderMap:
    """Rasterise a scan's local depth on the cylinder about ``frame``'s y axis.

    Points whose normal faces away from the axis (cos < 0.3 with the radial direction) are left
    out; each pixel takes the mean depth of its points; gaps of the sampling are filled, and the
    relief is normalised (:func:`core.fusion.ridges.normalise_ridges`).

    Parameters
    ----------
    points, normals : (N, 3) scan frame; depth : (N,) local depth, mm.
    frame : Pose, scan frame -> axis frame (:func:`axis_frame`).
    pitch_mm, radius_mm : map pixel size (arc length at ``radius_mm``) and reference radius.
    max_points : subsample size (every point of a scan by default: each pixel averages its
        points, which a noisy scan needs).

    Returns
    -------
    CylinderMap
    """
    sel = subsample(len(points), max_points, 11)
    q = transforms.apply(frame, points[sel])
    nq = transforms.rotate(frame, normals[sel])
    phi = np.arctan2(q[:, 0], q[:, 2])
    radial = np.stack([np.sin(phi), np.zeros_like(phi), np.cos(phi)], axis=1)
    facing = np.einsum("ij,ij->i", nq, radial) > 0.3
    phi0, y0 = -_PHI_MAX, float(q[:, 1].max()) + 1.0
    col = np.rint((phi - phi0) * radius_mm / pitch_mm).astype(np.int64)
    row = np.rint((y0 - q[:, 1]) / pitch_mm).astype(np.int64)
    w = int(2 * _PHI_MAX * radius_mm / pitch_mm) + 1
    h = int((y0 - q[:, 1].min() + 1.0) / pitch_mm) + 1
    ok = facing & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    flat = row[ok] * w + col[ok]
    cnt = np.bincount(flat, minlength=h * w)
    mean = np.bincount(flat, depth[sel][ok], h * w) / np.maximum(cnt, 1)
    known = (cnt > 0).reshape(h, w)
    filled, region = fill_gaps(mean.reshape(h, w), known, 1.0)
    ridges = normalise_ridges(filled, region, RIDGE_WINDOW_MM / pitch_mm, RIDGE_SMOOTH_MM / pitch_mm)
    return CylinderMap(ridges, region, phi0, y0, pitch_mm, radius_mm)


def _rotation_about_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, eq=False)
class CylinderAlignment:
    """Candidate rough alignments from the cylindrical correlation, best first.

    Attributes
    ----------
    fits : tuple of RigidFit (method "ridge"), right scan frame -> left scan frame.
    peaks : (K,) NCC of each candidate's correlation peak.
    """

    fits: tuple
    peaks: np.ndarray


def cylinder_registration(left_points: np.ndarray, left_normals: np.ndarray, left_depth: np.ndarray,
                          right_points: np.ndarray, right_normals: np.ndarray, right_depth: np.ndarray,
                          *, pitch_mm: float = 0.1, min_overlap_mm2: float = 30.0,
                          candidates: int = 2) -> CylinderAlignment:
    """Rough right -> left alignment: each scan's axis frame, then the roll about the axis and the
    slide along it that best correlate the two cylindrical relief maps (one masked FFT NCC).

    The two axes, each fitted to one side of the finger, disagree by up to a millimetre or two
    across the axis; the ridge blocks (core.fusion.blocks) and ICP remove that.

    Parameters
    ----------
    left_*, right_* : points (N, 3), unit normals (N, 3) and local depth (N,) of each scan,
        in its own frame, mm.
    pitch_mm : map pixel size, mm.
    min_overlap_mm2 : shifts with a smaller common area are not considered.
    candidates : number of separated correlation peaks returned.

    Returns
    -------
    CylinderAlignment
    """
    fl, fr = axis_frame(left_points), axis_frame(right_points)
    ml = cylinder_map(left_points, left_normals, left_depth, fl, pitch_mm=pitch_mm)
    mr = cylinder_map(right_points, right_normals, right_depth, fr, pitch_mm=pitch_mm)
    ncc = masked_ncc(ml.ridges, ml.mask, mr.ridges, mr.mask, int(min_overlap_mm2 / pitch_mm ** 2))
    hb, wb = mr.ridges.shape
    peaks = (ncc == maximum_filter(ncc, size=21)) & (ncc > 0)
    idx = np.flatnonzero(peaks)
    order = idx[np.argsort(-ncc.ravel()[idx])][:candidates]
    fits, values = [], []
    for flat in order:                                  # a couple of candidate peaks
        i, j = np.unravel_index(flat, ncc.shape)
        dphi = ml.phi0 - mr.phi0 + (j - (wb - 1)) * pitch_mm / ml.radius
        dy = ml.y0 - mr.y0 - (i - (hb - 1)) * pitch_mm
        shift = Pose(_rotation_about_y(dphi), np.array([0.0, dy, 0.0]))
        fits.append(RigidFit(fl.inverse() @ shift @ fr, np.zeros(0, bool), float("nan"), "ridge"))
        values.append(float(ncc.ravel()[flat]))
    return CylinderAlignment(tuple(fits), np.array(values))
