"""The paper's Algorithm 1 (local surface depth), literally, point by point: the reference that
``fpstation eval unwrap`` and ``benchmarks/unwrap.py`` measure core.visualize against.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def literal_local_depth(points: np.ndarray, radius_mm: float, index: np.ndarray,
                        tree: cKDTree | None = None) -> np.ndarray:
    """Algorithm 1 of the paper, literally, for the points ``index``: for each point p, the
    neighbourhood ``||x - p|| <= r`` by a KD-tree radius query, its mean c, the PCA normal n as the
    last right-singular vector of ``X - c``, and ``d = (p - c)^T n``.

    The sign of n is the project's (toward the viewer, +z: ridges positive), not Alg. 1's
    ``d >= 0`` rule (see core.visualize); magnitudes are Alg. 1's.

    Parameters
    ----------
    points : (N, 3) mm.
    radius_mm : r.
    index : (M,) int, the points to compute.
    tree : a cKDTree of ``points`` to reuse.

    Returns
    -------
    (M,) float64 depth, mm.
    """
    tree = cKDTree(points) if tree is None else tree
    out = np.empty(len(index))
    for k, i in enumerate(index):          # the literal reference: one point at a time
        nb = points[tree.query_ball_point(points[i], radius_mm)]
        c = nb.mean(axis=0)
        n = np.linalg.svd(nb - c, full_matrices=False)[2][-1]
        if n[2] < 0:
            n = -n
        out[k] = (points[i] - c) @ n
    return out

