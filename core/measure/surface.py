"""Sampling and relief measurements of a point cloud: point spacing and ridge relief height.

Both read only the points (no generator settings), so they check phantoms and real scans alike.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from core.errors import PointCloudError


def median_spacing_mm(points: np.ndarray, *, sample: int = 20000, seed: int = 0) -> float:
    """Median distance from a point to its nearest neighbour (mm), on a random subsample.

    Parameters
    ----------
    points : (N, 3) float, millimetres, N >= 2.
    sample : number of query points (all when N is smaller).
    """
    pts = np.asarray(points, float)
    if len(pts) < 2:
        raise PointCloudError("point spacing needs at least 2 points")
    rng = np.random.default_rng(seed)
    query = pts if len(pts) <= sample else pts[rng.choice(len(pts), sample, replace=False)]
    dist, _ = cKDTree(pts).query(query, k=2)
    return float(np.median(dist[:, 1]))


def relief_peak_to_valley_mm(points: np.ndarray, *, patch_radius_mm: float = 2.0,
                             n_patches: int = 12, seed: int = 0,
                             min_points: int = 200) -> float:
    """Ridge relief height of a scanned skin surface: median over patches of p95 - p5 residuals.

    In each patch (a ball of ``patch_radius_mm`` around a random point) a quadric surface is
    fitted in the patch's principal frame (the finger's curvature over a few mm is well
    described by it, the ridges are not); for a sinusoidal relief of peak-to-valley height A the
    5-95 percentile spread of the residuals is 0.988 A, which is divided out.

    Returns
    -------
    float, millimetres (NaN when no patch has ``min_points`` points).
    """
    pts = np.asarray(points, float)
    if len(pts) < min_points:
        raise PointCloudError(f"relief needs at least {min_points} points, the cloud has {len(pts)}")
    rng = np.random.default_rng(seed)
    tree = cKDTree(pts)
    centre = pts.mean(axis=0)
    # patches away from the cloud's border: centres drawn from the inner half of the points
    inner = np.argsort(np.linalg.norm(pts - centre, axis=1))[: max(len(pts) // 2, 1)]
    spreads = []
    for idx in rng.choice(inner, size=min(n_patches, len(inner)), replace=False):
        nb = pts[tree.query_ball_point(pts[idx], patch_radius_mm)]
        if len(nb) < min_points:
            continue
        local = nb - nb.mean(axis=0)
        _, _, vt = np.linalg.svd(local, full_matrices=False)
        x, y, z = (local @ vt.T).T
        design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
        coef, *_ = np.linalg.lstsq(design, z, rcond=None)
        resid = z - design @ coef
        p5, p95 = np.percentile(resid, [5, 95])
        spreads.append((p95 - p5) / 0.988)
    return float(np.median(spreads)) if spreads else float("nan")
