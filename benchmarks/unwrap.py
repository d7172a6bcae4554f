"""Benchmark of the visualisation + unwrapping stages against a literal per-point Algorithm 1.

Runs, on one phantom scan in one process, the paper's Algorithm 1 point by point (radius query,
mean, SVD) and the project's implementation; prints each stage's time, the speed ratio and the
correlation of the two depth fields. ``--json`` prints one JSON object.

Usage: ``python benchmarks/unwrap.py [--seed S] [--kind K] [--spacing MM] [--reference-points N]``
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

if __package__ in (None, ""):  # run as a script from anywhere in the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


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


def run(seed: int = 1, kind: str = "index", spacing_mm: float = 0.027, side: str = "scan-left",
        radius_mm: float = 0.15, ppi: float = 500.0, reference_points: int = 20000,
        repeats: int = 3) -> dict:
    """Measure one phantom scan; see the module docstring. Times are CPU seconds
    (``time.process_time``: the machine is shared, wall time would measure the neighbours) and
    wall seconds; the best of ``repeats`` runs is kept for the project's implementation."""
    from core.unwrap import unwrap
    from core.visualize import local_depth, visualize
    from station.evaluation.unwrap import phantom_scans

    _, _, scans = phantom_scans(seed, kind, spacing_mm, sides=(side,))
    scan = scans[0]
    pts = scan.cloud.points
    n = len(pts)
    ours = []
    for _ in range(max(1, repeats)):
        c0, w0 = time.process_time(), time.perf_counter()
        ld = local_depth(scan.cloud, radius_mm)
        c1, w1 = time.process_time(), time.perf_counter()
        vis = visualize(scan.cloud, radius_mm, ppi, depth=ld)
        c2, w2 = time.process_time(), time.perf_counter()
        unwrap(vis)
        c3, w3 = time.process_time(), time.perf_counter()
        ours.append((c1 - c0, c2 - c1, c3 - c2, w3 - w0))
    best = min(ours, key=lambda t: sum(t[:3]))
    ours_cpu = sum(best[:3])
    m = min(reference_points, n)
    index = np.random.default_rng(seed).choice(n, m, replace=False)
    c0, w0 = time.process_time(), time.perf_counter()
    tree = cKDTree(pts)
    ref = literal_local_depth(pts, radius_mm, index, tree)
    ref_cpu, ref_wall = time.process_time() - c0, time.perf_counter() - w0
    ref_cpu_full = ref_cpu * n / m
    return {
        "seed": seed, "kind": kind, "scan": side, "points": n,
        "image_px": list(vis.image.shape),
        "reference_points": m,
        "reference_extrapolated": m < n,
        "seconds_reference_cpu": ref_cpu_full,
        "seconds_reference_wall": ref_wall * n / m,
        "seconds_depth_cpu": best[0],
        "seconds_raster_cpu": best[1],
        "seconds_unwrap_cpu": best[2],
        "seconds_ours_cpu": ours_cpu,
        "seconds_ours_wall": best[3],
        "speed_ratio": ref_cpu_full / ours_cpu,
        "depth_corr_reference": float(np.corrcoef(ref, ld.depth[index])[0, 1]),
        "depth_method": ld.method,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--kind", default="index")
    p.add_argument("--scan", default="scan-left", choices=["scan-left", "scan-right"])
    p.add_argument("--spacing", type=float, default=0.027,
                   help="scanner grid pitch in mm (0.027 gives 400-500k points; default)")
    p.add_argument("--radius", type=float, default=0.15)
    p.add_argument("--ppi", type=float, default=500.0)
    p.add_argument("--reference-points", type=int, default=20000,
                   help="points computed by the literal reference (time extrapolated to all)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    res = run(args.seed, args.kind, args.spacing, args.scan, args.radius, args.ppi,
              args.reference_points, args.repeats)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:<24} {v:.4g}" if isinstance(v, float) else f"{k:<24} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
