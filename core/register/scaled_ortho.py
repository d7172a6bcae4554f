"""The scaled orthographic pose of a finger on a contact sensor (paper: eqs. pose_contact, contact_obj).

Minimal 3-point solver, vectorised RANSAC, robust refinement on a rotation vector, contact-boundary term.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.pose import Pose

# The model (paper eq. pose_contact): a 3D point p of the finger (cloud frame, mm) lands at
#     q = k * (R p)[x, y] + t        (q in the platen's y-up frame, mm; t = (t_x, t_y))
# which is ``Pose(R, (t_x, t_y, 0), k).apply(p)[:, :2]``. Image pixels (col, row) of a 500 ppi
# impression are q = (col * pitch, -row * pitch) (see :func:`platen_mm`).
#
# Departure from the paper (measured, docs/pipeline/registration.md): eq. contact_obj alone leaves
# the tilt of the finger badly determined, because a contact impression is a *flattened* patch
# (no foreshortening) of a nearly planar piece of skin; on phantoms it gave a 6 degree median
# pose error. The contact boundary fixes the tilt: the skin that just touches the platen lies at
# one height above it, so the boundary of the impression, lifted to 3D, lies in a plane parallel
# to the platen. :func:`refine_pose` adds that as a second, robust residual.

#: RANSAC samples drawn when the exhaustive set of triples is larger than this.
MAX_SAMPLES = 800


@dataclass(frozen=True)
class PoseFit:
    """A scaled orthographic contact pose fitted to 2D-3D pairs.

    Attributes
    ----------
    pose : Pose, cloud frame -> platen frame; ``scale`` is k, translation ``(t_x, t_y, 0)`` mm.
    inliers : (N,) bool, pairs whose 2D error is within the tolerance.
    errors_mm : (N,) float64, 2D error of every pair, mm.
    residual_mm : float, mean 2D error of the inliers (eq. contact_obj), mm.
    boundary_rms_mm : float, RMS height spread of the boundary points about their plane
        (NaN when no boundary term was used), mm.
    n_boundary : int, boundary points kept by the robust loss (0 without the term).
    """

    pose: Pose
    inliers: np.ndarray
    errors_mm: np.ndarray
    residual_mm: float
    boundary_rms_mm: float
    n_boundary: int

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def platen_mm(xy_px: np.ndarray, ppi: float, shape: tuple[int, int]) -> np.ndarray:
    """(N, 2) pixel (col, row) of an (H, W) impression -> (N, 2) platen coordinates in mm: x
    right, y up, origin at the image centre (``x = (col - (W - 1) / 2) * pitch``,
    ``y = ((H - 1) / 2 - row) * pitch``), the platen frame of core.phantom.contact."""
    pitch = 25.4 / float(ppi)
    xy = np.asarray(xy_px, float).reshape(-1, 2)
    h, w = shape
    return np.stack([(xy[:, 0] - 0.5 * (w - 1)) * pitch, (0.5 * (h - 1) - xy[:, 1]) * pitch], axis=1)


def project(pose: Pose, points: np.ndarray) -> np.ndarray:
    """Eq. pose_contact: (N, 3) cloud points -> (N, 2) platen mm."""
    return pose.apply(points)[:, :2]


def solve_minimal(p3: np.ndarray, q2: np.ndarray):
    """Scaled orthographic poses from triples of 2D-3D pairs, vectorised over triples.

    Method (weak-perspective three-point solution, Huttenlocher and Ullman 1990): in an
    orthonormal basis (e1, e2, n) of the triangle's plane, the 2x3 projection ``M = k R[:2]``
    restricted to the plane is the 2x2 map L fixed by the two edge vectors; its third column m
    must make ``M M^T = k^2 I``, so ``k^2`` is the largest eigenvalue of ``L L^T`` and
    ``m = +-sqrt(l_max - l_min) v_min``. The two signs are the two tilts a triangle cannot tell
    apart; both are returned.

    Parameters
    ----------
    p3 : (S, 3, 3) float, S triples of 3D points, mm.
    q2 : (S, 3, 2) float, their 2D positions, mm.

    Returns
    -------
    rotations : (2S, 3, 3) proper rotations; scales : (2S,); translations : (2S, 2) mm;
    ok : (2S,) bool, False for degenerate (collinear, zero-size) triples.
    """
    p3 = np.asarray(p3, float)
    q2 = np.asarray(q2, float)
    a1, a2 = p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0]
    b = np.stack([q2[:, 1] - q2[:, 0], q2[:, 2] - q2[:, 0]], axis=2)          # (S, 2, 2)
    l1 = np.linalg.norm(a1, axis=1)
    nrm = np.cross(a1, a2)
    area2 = np.linalg.norm(nrm, axis=1)
    # a triangle thinner than 1 % of its longest side squared is degenerate
    ok = area2 > 0.01 * np.maximum(l1, np.linalg.norm(a2, axis=1)) ** 2
    e1 = a1 / np.maximum(l1, 1e-12)[:, None]
    n = nrm / np.maximum(area2, 1e-12)[:, None]
    e2 = np.cross(n, e1)
    a2e1, a2e2 = np.einsum("si,si->s", a2, e1), np.einsum("si,si->s", a2, e2)
    safe_l1 = np.where(ok, l1, 1.0)
    safe_e2 = np.where(ok, a2e2, 1.0)
    # inverse of the upper-triangular [[l1, a2e1], [0, a2e2]]
    inv = np.zeros((len(p3), 2, 2))
    inv[:, 0, 0] = 1.0 / safe_l1
    inv[:, 1, 1] = 1.0 / safe_e2
    inv[:, 0, 1] = -a2e1 / (safe_l1 * safe_e2)
    lmap = b @ inv                                                            # (S, 2, 2)
    evals, evecs = np.linalg.eigh(lmap @ lmap.transpose(0, 2, 1))
    k = np.sqrt(np.maximum(evals[:, 1], 0.0))
    ok &= k > 1e-6
    ks = np.where(ok, k, 1.0)
    mag = np.sqrt(np.maximum(evals[:, 1] - evals[:, 0], 0.0))
    rots, trans = [], []
    for sign in (1.0, -1.0):
        m = sign * mag[:, None] * evecs[:, :, 0]                             # (S, 2)
        mw = (lmap[:, :, 0, None] * e1[:, None, :] + lmap[:, :, 1, None] * e2[:, None, :]
              + m[:, :, None] * n[:, None, :])                                 # (S, 2, 3)
        r1, r2 = mw[:, 0] / ks[:, None], mw[:, 1] / ks[:, None]
        rot = np.stack([r1, r2, np.cross(r1, r2)], axis=1)
        rots.append(rot)
        trans.append(q2[:, 0] - ks[:, None] * np.einsum("sij,sj->si", rot[:, :2], p3[:, 0]))
    return (np.concatenate(rots), np.concatenate([ks, ks]), np.concatenate(trans),
            np.concatenate([ok, ok]))


def _triples(n: int, rng: np.random.Generator, max_samples: int = MAX_SAMPLES) -> np.ndarray:
    """(S, 3) index triples: all of them when few enough, else ``max_samples`` random distinct ones."""
    total = n * (n - 1) * (n - 2) // 6
    if total <= max_samples:
        return np.array(list(itertools.combinations(range(n), 3)), np.int64).reshape(-1, 3)
    # sorted random triples; duplicates within a triple redrawn by rejection (vectorised)
    out = rng.integers(0, n, (2 * max_samples, 3))
    out = out[(out[:, 0] != out[:, 1]) & (out[:, 0] != out[:, 2]) & (out[:, 1] != out[:, 2])]
    return out[:max_samples]


def ransac_pose(points: np.ndarray, targets: np.ndarray, tol_mm: float,
                rng: np.random.Generator, max_samples: int = MAX_SAMPLES) -> PoseFit | None:
    """RANSAC over minimal triples (:func:`solve_minimal`), all hypotheses scored at once.

    A hypothesis scores its number of pairs within ``tol_mm`` (ties broken by the smaller sum
    of errors).

    Parameters
    ----------
    points : (N, 3) cloud points, mm. targets : (N, 2) platen mm.
    tol_mm : inlier tolerance, mm.

    Returns
    -------
    PoseFit of the best hypothesis (no refinement), or None with fewer than 3 pairs or no
    non-degenerate triple.
    """
    points = np.asarray(points, float)
    targets = np.asarray(targets, float)
    if len(points) != len(targets):
        raise InputError(f"{len(points)} 3D points for {len(targets)} 2D points")
    if len(points) < 3:
        return None
    idx = _triples(len(points), rng, max_samples)
    rot, k, t, ok = solve_minimal(points[idx], targets[idx])
    if not ok.any():
        return None
    pred = k[:, None, None] * np.einsum("sij,nj->sni", rot[:, :2], points) + t[:, None, :]
    err = np.linalg.norm(pred - targets[None], axis=2)                        # (2S, N)
    inl = err < tol_mm
    score = inl.sum(axis=1) - 1e-3 * np.where(inl, err, tol_mm).sum(axis=1) / tol_mm
    score = np.where(ok, score, -np.inf)
    best = int(np.argmax(score))
    pose = Pose(_orthonormal(rot[best]), np.array([t[best, 0], t[best, 1], 0.0]), float(k[best]))
    e = err[best]
    m = inl[best]
    return PoseFit(pose, m, e, float(e[m].mean()) if m.any() else float("nan"), float("nan"), 0)


def _orthonormal(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def refine_pose(points: np.ndarray, targets: np.ndarray, start: Pose, tol_mm: float, *,
                boundary: np.ndarray | None = None, boundary_sigma_mm: float = 0.05,
                target_sigma_mm: float = 0.25) -> PoseFit:
    """Robust least squares of eq. contact_obj (plus the contact-boundary term) from ``start``.

    Parameters: the rotation vector of R (3), log k (1), t (2) and, with a boundary, the height
    h of the contact plane (1). Residuals: the 2D errors of all pairs divided by
    ``target_sigma_mm``, and for each boundary point b its height above the platen
    ``(R b)_z - h`` divided by ``boundary_sigma_mm``; ``soft_l1`` loss (scale 1 in these
    units), so outliers of either kind count little.

    Parameters
    ----------
    points : (N, 3) cloud points, mm; targets : (N, 2) platen mm.
    start : Pose to start from (a RANSAC hypothesis).
    tol_mm : inlier tolerance for the returned fit, mm.
    boundary : (B, 3) cloud points on the boundary of the contact region, or None.

    Returns
    -------
    PoseFit.
    """
    points = np.asarray(points, float)
    targets = np.asarray(targets, float)
    has_b = boundary is not None and len(boundary) >= 6
    bnd = np.asarray(boundary, float) if has_b else np.zeros((0, 3))
    rv0 = Rotation.from_matrix(start.rotation).as_rotvec()
    x0 = np.concatenate([rv0, [np.log(start.scale)], start.translation[:2]])
    if has_b:
        x0 = np.append(x0, float(np.median(bnd @ start.rotation[2])))

    def residuals(x):
        rot = Rotation.from_rotvec(x[:3]).as_matrix()
        pred = np.exp(x[3]) * points @ rot[:2].T + x[4:6]
        r2 = ((pred - targets) / target_sigma_mm).ravel()
        if not has_b:
            return r2
        return np.concatenate([r2, (bnd @ rot[2] - x[6]) / boundary_sigma_mm])

    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=200)
    x = sol.x
    rot = Rotation.from_rotvec(x[:3]).as_matrix()
    pose = Pose(rot, np.array([x[4], x[5], 0.0]), float(np.exp(x[3])))
    err = np.linalg.norm(project(pose, points) - targets, axis=1)
    inl = err < tol_mm
    brms, nb = float("nan"), 0
    if has_b:
        h = bnd @ rot[2] - x[6]
        keep = np.abs(h) < 3.0 * boundary_sigma_mm
        nb = int(keep.sum())
        brms = float(np.sqrt(np.mean(h[keep] ** 2))) if nb else float("nan")
    return PoseFit(pose, inl, err, float(err[inl].mean()) if inl.any() else float("nan"), brms, nb)


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation ``a b^T`` (degrees): the geodesic distance between two rotations."""
    c = (np.trace(np.asarray(a) @ np.asarray(b).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
