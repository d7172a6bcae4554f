"""Coarse rigid registration from 3D correspondences (paper: "Coarse Rigid Registration", eqs. Rt to R_svd).

Weighted Kabsch (SciPy's ``Rotation.align_vectors`` on the centred sets) inside Open3D's RANSAC
over correspondences, then a refit on the inliers; inliers and residual are reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import PipelineError
from core.fusion.correspondences import Correspondences
from core.open3d_loader import o3d
from core.pose import Pose

_REG = o3d.pipelines.registration

#: Correspondences needed for a fit: three points fix a rigid motion, RANSAC needs a few more.
MIN_CORRESPONDENCES = 4


@dataclass(frozen=True, eq=False)
class RigidFit:
    """A rigid transform estimated from correspondences.

    Attributes
    ----------
    pose : Pose, source (right scan) frame -> target (left scan) frame.
    inliers : (K,) bool, correspondences within the inlier threshold after the fit.
    residual_mm : RMS distance of the inlier pairs after the fit, mm.
    method : "minutiae" (minutia correspondences) or "fpfh-ransac" (geometry only, the fallback).
    """

    pose: Pose
    inliers: np.ndarray
    residual_mm: float
    method: str

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> Pose:
    """Weighted least-squares rigid motion ``target ~ R source + t`` (eqs. Rt, t and R_only).

    ``t = q_bar - R p_bar`` with weighted centroids; R minimises the weighted squared distances of
    the centred sets, which SciPy's ``Rotation.align_vectors`` solves (the SVD of H with the
    determinant correction, eq. R_svd).

    Parameters
    ----------
    source, target : (K, 3) mm, K >= 3 non-collinear pairs.
    weights : (K,) non-negative, or None for equal weights (the paper's choice).

    Returns
    -------
    Pose (rigid), source -> target.
    """
    p = np.asarray(source, float)
    q = np.asarray(target, float)
    if len(p) < 3 or p.shape != q.shape:
        raise PipelineError(f"a rigid fit needs at least 3 point pairs, got {len(p)}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    pb = w @ p
    qb = w @ q
    rot, _ = Rotation.align_vectors(q - qb, p - pb, weights=w)
    r = rot.as_matrix()
    return Pose(r, qb - r @ pb)


def _distances(pose: Pose, source: np.ndarray, target: np.ndarray) -> np.ndarray:
    return np.linalg.norm(pose.apply(source) - target, axis=1)


def coarse_rigid_fit(corr: Correspondences, *, threshold_mm: float = 0.2, seed: int = 0,
                     max_iterations: int = 20000) -> RigidFit | None:
    """Rigid motion from minutia correspondences: RANSAC (Open3D, 3-point samples, edge-length
    pre-check) with inliers within ``threshold_mm``, then Kabsch refits on the inliers.

    Parameters
    ----------
    corr : Correspondences (source = right scan, target = left scan).
    threshold_mm : inlier distance, mm (minutia positions on the 3D surface agree within about a
        ridge half-period, 0.05-0.1 mm, when matched correctly).
    seed : Open3D's random seed (the result is reproducible).
    max_iterations : RANSAC iterations (it stops earlier at 99.99 % confidence).

    Returns
    -------
    RigidFit (method "minutiae"), or None when there are fewer than
    :data:`MIN_CORRESPONDENCES` pairs or no consistent triple.
    """
    if len(corr) < MIN_CORRESPONDENCES:
        return None
    src, tgt = corr.source, corr.target
    o3d.utility.random.seed(int(seed))
    pcs = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    pct = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
    idx = np.arange(len(src), dtype=np.int32)
    with quiet_open3d():
        result = _REG.registration_ransac_based_on_correspondence(
            pcs, pct, o3d.utility.Vector2iVector(np.stack([idx, idx], axis=1)), threshold_mm,
            _REG.TransformationEstimationPointToPoint(False), 3,
            [_REG.CorrespondenceCheckerBasedOnEdgeLength(0.9)],
            _REG.RANSACConvergenceCriteria(max_iterations, 0.9999))
    m = np.asarray(result.transformation)
    if not np.all(np.isfinite(m)) or np.allclose(m, np.eye(4)) and result.fitness == 0:
        return None
    pose = pose_from_matrix(m)
    inliers = _distances(pose, src, tgt) < threshold_mm
    for _ in range(3):                            # refit on the inliers until they are stable
        if inliers.sum() < 3:
            return None
        pose = kabsch(src[inliers], tgt[inliers])
        new = _distances(pose, src, tgt) < threshold_mm
        if np.array_equal(new, inliers):
            break
        inliers = new
    if inliers.sum() < 3:
        return None
    d = _distances(pose, src[inliers], tgt[inliers])
    return RigidFit(pose, inliers, float(np.sqrt(np.mean(d ** 2))), "minutiae")


def quiet_open3d():
    """Context manager: Open3D prints only errors (its warnings go to stdout, where they would
    corrupt a command's JSON output)."""
    return o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error)


def pose_from_matrix(m: np.ndarray) -> Pose:
    """The rigid Pose of a 4x4 homogeneous matrix (e.g. Open3D's), its rotation made exactly
    orthonormal (Open3D's float arithmetic leaves ~1e-9)."""
    m = np.asarray(m, float)
    return Pose(Rotation.from_matrix(m[:3, :3]).as_matrix(), m[:3, 3])
