"""Geometry-only global registration, the fallback when minutiae are too few or inconsistent.

Open3D FPFH features on voxel-downsampled scans, matched by RANSAC (or fast global registration);
the result seeds the same ICP refinement as the minutia fit.
"""
from __future__ import annotations

import numpy as np

from core.fusion.coarse import RigidFit, pose_from_matrix, quiet_open3d
from core.open3d_loader import o3d

_REG = o3d.pipelines.registration

#: Voxel size of the downsampled clouds, mm: the finger's shape (curvature over a few mm), not
#: its ridges, is what FPFH can describe.
DEFAULT_VOXEL_MM = 0.8
#: Feature radius in voxels and RANSAC inlier distance in voxels.
_FEATURE_RADIUS_VOXELS = 5.0
_INLIER_VOXELS = 1.5


def _downsample(points: np.ndarray, normals: np.ndarray, voxel_mm: float):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    down = pc.voxel_down_sample(voxel_mm)
    down.normalize_normals()
    return down


def fpfh_features(cloud, voxel_mm: float):
    """Open3D FPFH features (33 bins per point) of a downsampled cloud with normals."""
    return _REG.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=_FEATURE_RADIUS_VOXELS * voxel_mm, max_nn=100))


def geometric_registration(source: np.ndarray, source_normals: np.ndarray, target: np.ndarray,
                           target_normals: np.ndarray, *, voxel_mm: float = DEFAULT_VOXEL_MM,
                           method: str = "ransac", seed: int = 0) -> RigidFit | None:
    """Rigid source -> target alignment from shape alone (FPFH + RANSAC or FGR, Open3D).

    Parameters
    ----------
    source, source_normals : (N, 3) right-scan points (mm) and unit normals.
    target, target_normals : (M, 3) left-scan points and normals.
    voxel_mm : downsampling voxel, mm.
    method : "ransac" (feature-matching RANSAC with edge-length and distance checks, mutual
        filter) or "fgr" (Open3D's fast global registration).
    seed : Open3D's random seed.

    Returns
    -------
    RigidFit with method "fpfh-ransac" or "fpfh-fgr" (``inliers`` are the feature matches kept by
    the final fit, ``residual_mm`` their RMS distance), or None when nothing consistent was found.
    """
    with quiet_open3d():
        return _geometric_registration(source, source_normals, target, target_normals, voxel_mm, method, seed)


def _geometric_registration(source, source_normals, target, target_normals, voxel_mm, method, seed):
    o3d.utility.random.seed(int(seed))
    src = _downsample(source, source_normals, voxel_mm)
    tgt = _downsample(target, target_normals, voxel_mm)
    if len(src.points) < 10 or len(tgt.points) < 10:
        return None
    fs, ft = fpfh_features(src, voxel_mm), fpfh_features(tgt, voxel_mm)
    dist = _INLIER_VOXELS * voxel_mm
    if method == "fgr":
        result = _REG.registration_fgr_based_on_feature_matching(
            src, tgt, fs, ft, _REG.FastGlobalRegistrationOption(maximum_correspondence_distance=dist))
        name = "fpfh-fgr"
    else:
        result = _REG.registration_ransac_based_on_feature_matching(
            src, tgt, fs, ft, True, dist, _REG.TransformationEstimationPointToPoint(False), 3,
            [_REG.CorrespondenceCheckerBasedOnEdgeLength(0.9), _REG.CorrespondenceCheckerBasedOnDistance(dist)],
            _REG.RANSACConvergenceCriteria(100000, 0.999))
        name = "fpfh-ransac"
    m = np.asarray(result.transformation)
    n_inl = len(result.correspondence_set)
    if n_inl < 3 or not np.all(np.isfinite(m)):
        return None
    return RigidFit(pose_from_matrix(m), np.ones(n_inl, bool), float(result.inlier_rmse), name)
