"""Rigid refinement of the coarse fit: Open3D point-to-plane ICP with a robust kernel, on the overlap only.

The paper refines the coarse alignment by standard rigid registration; here the points of both
scans near each other after the coarse fit are subsampled and aligned with Tukey-weighted ICP.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from core.errors import PipelineError
from core.fusion.coarse import pose_from_matrix, quiet_open3d
from core.open3d_loader import o3d
from core.fusion import transforms
from core.pose import Pose

_REG = o3d.pipelines.registration

#: ICP stages: (largest correspondence distance, Tukey kernel width), mm. The first stage
#: absorbs the coarse fit's error (a ridge half-period at most), the second fits the relief.
DEFAULT_STAGES = ((0.25, 0.12), (0.1, 0.05))


@dataclass(frozen=True, eq=False)
class Refinement:
    """Result of the ICP refinement.

    Attributes
    ----------
    pose : Pose, source (right) frame -> target (left) frame.
    fitness : fraction of the overlap samples of the source with a target point within the last
        stage's correspondence distance.
    inlier_rmse_mm : RMS point-to-plane distance of those correspondences (the distance along the
        target's normal, which does not count the offset between two samplings of one surface), mm.
    source_points, target_points : numbers of overlap samples used.
    """

    pose: Pose
    fitness: float
    inlier_rmse_mm: float
    source_points: int
    target_points: int


def _o3d_cloud(points: np.ndarray, normals: np.ndarray | None = None):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    return pc


def subsample(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of about ``max_points`` of ``n`` points, uniformly at random, sorted (deterministic)."""
    if n <= max_points:
        return np.arange(n)
    keep = np.random.default_rng(seed).random(n) < max_points / n
    return np.flatnonzero(keep)


def overlap_samples(source: np.ndarray, target: np.ndarray, init: Pose, *, overlap_mm: float,
                    max_source: int, max_target: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Subsamples of both clouds in their overlap after ``init``.

    A source point is in the overlap when a target sample lies within ``overlap_mm`` of it after
    ``init``; a target sample when an overlapping source sample lies within ``overlap_mm``.

    Returns
    -------
    (source indices, target indices) into the full clouds.
    """
    si = subsample(len(source), 4 * max_source, seed)
    ti = subsample(len(target), max_target, seed + 1)
    moved = transforms.apply(init, source[si])
    d, _ = cKDTree(target[ti]).query(moved, distance_upper_bound=overlap_mm, workers=1)
    s_ov = si[np.isfinite(d)]
    if len(s_ov) == 0:
        return s_ov, ti[:0]
    s_ov = s_ov[subsample(len(s_ov), max_source, seed + 2)]
    d2, _ = cKDTree(transforms.apply(init, source[s_ov])).query(target[ti], distance_upper_bound=overlap_mm,
                                                     workers=1)
    return s_ov, ti[np.isfinite(d2)]


def refine_icp(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray, init: Pose, *,
               stages=DEFAULT_STAGES, overlap_mm: float = 0.4, max_source: int = 20000,
               max_target: int = 60000, iterations: int = 30, seed: int = 0) -> Refinement:
    """Point-to-plane ICP (Open3D) with a Tukey kernel, on the overlap of the two scans.

    Parameters
    ----------
    source : (N, 3) right-scan points, its frame, mm.
    target, target_normals : (M, 3) left-scan points (mm) and their unit normals.
    init : Pose, the coarse fit (source -> target).
    stages : sequence of (max correspondence distance, Tukey width), mm.
    overlap_mm : distance after ``init`` within which points count as overlapping, mm.
    max_source, max_target : sizes of the overlap subsamples.
    iterations : ICP iterations per stage.
    seed : subsampling seed.

    Returns
    -------
    Refinement

    Raises
    ------
    PipelineError : the clouds do not overlap after ``init``.
    """
    si, ti = overlap_samples(source, target, init, overlap_mm=overlap_mm, max_source=max_source,
                             max_target=max_target, seed=seed)
    if len(si) < 50 or len(ti) < 50:
        raise PipelineError(f"the scans do not overlap after the coarse fit ({len(si)} source and "
                            f"{len(ti)} target points within {overlap_mm} mm)")
    src = _o3d_cloud(source[si])
    tgt = _o3d_cloud(target[ti], target_normals[ti])
    current = init.matrix()
    result = None
    for max_dist, width in stages:
        with quiet_open3d():
            result = _REG.registration_icp(
                src, tgt, float(max_dist), current,
                _REG.TransformationEstimationPointToPlane(_REG.TukeyLoss(k=float(width))),
                _REG.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7,
                                            max_iteration=int(iterations)))
        current = np.asarray(result.transformation)
    pose = pose_from_matrix(current)
    fitness, rmse = point_to_plane_residual(transforms.apply(pose, source[si]), target[ti], target_normals[ti],
                                            float(stages[-1][0]))
    return Refinement(pose, fitness, rmse, len(si), len(ti))


def point_to_plane_residual(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray,
                            max_dist_mm: float) -> tuple[float, float]:
    """Fraction of ``source`` points with a target point within ``max_dist_mm`` and the RMS of
    their distances along the target normal, mm (NaN when none)."""
    d, j = cKDTree(target).query(source, distance_upper_bound=max_dist_mm, workers=1)
    ok = np.isfinite(d)
    if not ok.any():
        return 0.0, float("nan")
    off = np.einsum("ij,ij->i", source[ok] - target[j[ok]], target_normals[j[ok]])
    return float(ok.mean()), float(np.sqrt(np.mean(off ** 2)))
