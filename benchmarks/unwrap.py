"""Benchmark of the visualisation + unwrapping stages against a literal per-point Algorithm 1.

Runs, on one phantom scan in one process, the paper's Algorithm 1 point by point (radius query,
mean, SVD) and the project's implementation; prints each stage's time, the speed ratio and the
correlation of the two depth fields. ``--json`` prints one JSON object.

Usage: ``python benchmarks/unwrap.py [--seed S] [--kind K] [--spacing MM] [--reference-points N]``;
``--figures docs/pipeline/img`` writes the documentation figures instead.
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

from station.evaluation._literal_depth import literal_local_depth  # noqa: E402 (the reference)


def run(seed: int = 1, kind: str = "index", spacing_mm: float = 0.027, side: str = "scan-left",
        radius_mm: float = 0.15, ppi: float = 500.0, reference_points: int = 20000,
        repeats: int = 3, threads: int = 1) -> dict:
    """Measure one phantom scan; see the module docstring. Times are CPU seconds
    (``time.process_time``: the machine is shared, wall time would measure the neighbours) and
    wall seconds; the best of ``repeats`` runs is kept for the project's implementation. OpenCV
    runs on ``threads`` threads (1 by default: single-threaded, like the reference)."""
    import cv2

    from core.unwrap import unwrap
    from core.visualize import local_depth, visualize
    from station.evaluation.unwrap import phantom_scans

    _, _, scans = phantom_scans(seed, kind, spacing_mm, sides=(side,))
    scan = scans[0]
    previous_threads = cv2.getNumThreads()
    cv2.setNumThreads(threads)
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
    cv2.setNumThreads(previous_threads)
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
        "opencv_threads": threads,
    }


def write_figures(out_dir: str | Path, seed: int = 1, kind: str = "index", scale: float = 0.5) -> dict:
    """Write the documentation figures: for a frontal scan (roll 0) and a side scan (the phantom's
    left view) of one phantom, the orthographic visualisation and the unwrapped image side by side
    (``unwrap-frontal.png``, ``unwrap-side.png``), resized by ``scale`` (0.5: 250 ppi)."""
    import cv2

    from core.phantom.scan import simulate_scan
    from core.pose import Pose
    from core.views import generic_view
    from station.evaluation.unwrap import phantom_scans

    surface, _, scans = phantom_scans(seed, kind, 0.033, sides=("scan-left",))
    frontal = simulate_scan(surface, np.random.default_rng(seed), name="scan-left", spacing_mm=0.033,
                            pose=Pose.from_euler_deg(0.0, 3.0, 0.0, translation=(0.0, 0.0, -100.0)))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    info = {}
    for label, scan in (("frontal", frontal), ("side", scans[0])):
        r = generic_view(scan.cloud)
        a, b = r.view.image.pixels, r.unwrapped.image.pixels
        h = max(a.shape[0], b.shape[0])
        gap = np.full((h, 12), 255, np.uint8)
        pad = lambda im: np.vstack([im, np.zeros((h - im.shape[0], im.shape[1]), np.uint8)])  # noqa: E731
        both = np.hstack([pad(a), gap, pad(b)])
        both = cv2.resize(both, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        path = out_dir / f"unwrap-{label}.png"
        cv2.imwrite(str(path), both, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        info[label] = {"points": len(scan.cloud), "roll_deg": scan.pose.euler_deg[0],
                       "view_px": list(a.shape), "unwrapped_px": list(b.shape),
                       "view_width_mm": float(r.view.mask.any(axis=0).sum() * r.view.pitch_mm),
                       "unwrapped_width_mm": float(r.unwrapped.image.mask.any(axis=0).sum()
                                                   * r.unwrapped.pitch_mm),
                       "file": str(path), "bytes": path.stat().st_size}
    return info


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
    p.add_argument("--threads", type=int, default=1, help="OpenCV threads for our implementation (1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--figures", metavar="DIR", help="write the documentation figures to DIR and stop")
    args = p.parse_args(argv)
    if args.figures:
        print(json.dumps(write_figures(args.figures, args.seed, args.kind), indent=1))
        return 0
    res = run(args.seed, args.kind, args.spacing, args.scan, args.radius, args.ppi,
              args.reference_points, args.repeats, args.threads)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:<24} {v:.4g}" if isinstance(v, float) else f"{k:<24} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
