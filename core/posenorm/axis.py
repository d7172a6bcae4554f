"""The finger's long axis: a provisional direction from surface normals, then a robust 3D line.

The line goes through the centres of the fitted cross-section ellipses (paper: "Pose Normalization").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.open3d_loader import o3d

__all__ = ["ProvisionalAxis", "AxisLine", "provisional_axis", "fit_axis_line", "NORMAL_NEIGHBOURS",
           "NORMAL_SAMPLE"]

#: Points used for the provisional axis (a deterministic stride subsample).
NORMAL_SAMPLE = 6000
#: Neighbours per normal estimate (about 1.2 mm on a 6000-point finger: wider than a ridge period).
NORMAL_NEIGHBOURS = 30


@dataclass(frozen=True)
class ProvisionalAxis:
    """A first guess of the long axis and how elongated the cloud is.

    Attributes
    ----------
    direction : (3,) unit vector (sign arbitrary).
    centroid : (3,) mean of the points, mm.
    normal_eigenvalues : (3,) ascending eigenvalues of the normals' scatter matrix (sum 1). On a
        tube the smallest (along the axis) is far below the middle one; on a sphere all are 1/3.
    """

    direction: np.ndarray
    centroid: np.ndarray
    normal_eigenvalues: np.ndarray

    @property
    def elongation(self) -> float:
        """1 - lambda_0 / lambda_1: near 1 for a tube, near 0 for a sphere."""
        lam = self.normal_eigenvalues
        return float(1.0 - lam[0] / max(lam[1], 1e-12))


@dataclass(frozen=True)
class AxisLine:
    """A robust 3D line through section centres.

    Attributes
    ----------
    point : (3,) a point on the line (weighted mean of the inlier centres), mm.
    direction : (3,) unit direction.
    residuals : (n, 3) centre minus its foot point on the line, mm.
    weights : (n,) final robust weights in [0, 1] (0: rejected centre).
    position : (n,) coordinate of each centre along the line, mm.
    """

    point: np.ndarray
    direction: np.ndarray
    residuals: np.ndarray
    weights: np.ndarray
    position: np.ndarray


def provisional_axis(points: np.ndarray, *, sample: int = NORMAL_SAMPLE,
                     neighbours: int = NORMAL_NEIGHBOURS) -> ProvisionalAxis:
    """The direction most perpendicular to the surface normals (the axis of a tube).

    A finger's sides have normals perpendicular to its axis, so the axis is the eigenvector of the
    smallest eigenvalue of ``sum n n^T``. Unlike the largest principal axis of the points (the
    paper's PCA), this does not depend on the finger being longer than it is wide: a scanned
    thumb is about as wide (20-23 mm) as the scanned part is long.

    Parameters
    ----------
    points : (N, 3) mm.
    sample : at most this many points (stride subsample, so the choice does not depend on the pose).
    neighbours : neighbours per normal (Open3D KNN).

    Returns
    -------
    ProvisionalAxis
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > sample:
        pts = pts[np.linspace(0, len(pts) - 1, sample).astype(np.int64)]
    if len(pts) < neighbours + 1:
        raise InputError(f"{len(pts)} points are too few to estimate surface normals; "
                         f"a finger scan has thousands")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    normals = np.asarray(cloud.normals)
    scatter = normals.T @ normals / len(normals)
    lam, vec = np.linalg.eigh(scatter)
    return ProvisionalAxis(vec[:, 0].copy(), pts.mean(axis=0), lam / lam.sum())


def fit_axis_line(centres: np.ndarray, weights: np.ndarray, *, iterations: int = 5,
                  floor_mm: float = 0.02) -> AxisLine:
    """Weighted total-least-squares 3D line with Tukey biweights (robust to stray centres).

    Parameters
    ----------
    centres : (n, 3) section centres, mm; n >= 3.
    weights : (n,) prior weights >= 0 (e.g. points per section).
    iterations : reweighting steps.
    floor_mm : lower bound of the robust scale (clean phantoms have near-zero residuals).

    Returns
    -------
    AxisLine
    """
    c = np.asarray(centres, dtype=np.float64)
    prior = np.asarray(weights, dtype=np.float64)
    if len(c) < 3:
        raise InputError(f"a line through {len(c)} section centres is not determined; need 3")
    w = prior.copy()
    for _ in range(iterations + 1):
        point, direction = _weighted_line(c, w)
        res = _residuals(c, point, direction)
        dist = np.linalg.norm(res, axis=1)
        live = w > 0
        scale = max(1.4826 * float(np.median(dist[live])), floor_mm) if live.any() else floor_mm
        u = dist / (4.685 * scale)
        w = prior * np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
        if np.count_nonzero(w) < 3:
            w = prior.copy()
            break
    point, direction = _weighted_line(c, w)
    res = _residuals(c, point, direction)
    return AxisLine(point, direction, res, w / max(prior.max(), 1e-12), (c - point) @ direction)


def _weighted_line(c: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    wsum = w.sum()
    point = (w[:, None] * c).sum(axis=0) / wsum
    d = c - point
    cov = (w[:, None] * d).T @ d / wsum
    _, vec = np.linalg.eigh(cov)
    return point, vec[:, -1].copy()


def _residuals(c: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    d = c - point
    return d - np.outer(d @ direction, direction)
