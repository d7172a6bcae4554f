#!/usr/bin/env python3
"""Compare cv2.fitEllipseAMS and cv2.fitEllipseDirect on phantom cross-sections (partial arcs).

Usage: ``.venv/bin/python benchmarks/pose_ellipse_fits.py [--n 6] [--spacing 0.033] [--json]``

Slices the phantom scans in the true finger frame (the true axis, so only the fit is measured),
one scan (about half a section) and the two scans fused (about two thirds), on elliptic and
realistic phantoms. Against the truth per slice: the major axis' orientation (the true one is x),
the centre (the true one is on the axis; for realistic sections the bent centre line), the semi-axes
(elliptic phantoms: a(y), b(y)), fits that fail, CPU microseconds per fit (``time.process_time``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.phantom import simulate as sim  # noqa: E402
from core.phantom.realistic import RealisticShape  # noqa: E402
from core.phantom.scan import simulate_scan  # noqa: E402
from core.posenorm.ellipse import fit_section_ellipse  # noqa: E402

KINDS = ("index", "little", "thumb")
SLICE_MM = 0.7


def _slices(points: np.ndarray, shape, band=(0.1, 0.8)):
    """(y, 2D points (x, z)) of slices of the band between the base and the apex."""
    lo = shape.y_base + band[0] * shape.length_mm
    hi = shape.y_base + band[1] * shape.length_mm
    for y0 in np.arange(lo, hi - SLICE_MM, SLICE_MM):
        sel = (points[:, 1] >= y0) & (points[:, 1] < y0 + SLICE_MM)
        if np.count_nonzero(sel) >= 40:
            q = points[sel][:, [0, 2]]
            if len(q) > 4000:
                q = q[np.linspace(0, len(q) - 1, 4000).astype(int)]
            yield y0 + 0.5 * SLICE_MM, q


def measure(n: int, spacing: float) -> dict:
    out = {}
    for model in ("ellipse", "realistic"):
        stats = {(view, m): {"angle": [], "centre": [], "axes": [], "failed": 0, "cpu_us": []}
                 for view in ("single", "fused") for m in ("ams", "direct")}
        for k in range(n):
            seed, kind = 1 + k, KINDS[k % len(KINDS)]
            surface, rngs = sim.phantom_surface(seed, kind, shape_model=model)
            scans = [simulate_scan(surface, rngs[name], name=name, spacing_mm=spacing)
                     for name in ("scan-left", "scan-right")]
            clouds = [s.pose.inverse().apply(s.cloud.points) for s in scans]
            shape = surface.shape
            for view, pts in (("single", clouds[k % 2]), ("fused", np.vstack(clouds))):
                for y, q in _slices(pts, shape):
                    if isinstance(shape, RealisticShape):
                        cx, cz, _, _ = shape.centre_and_slope(np.array([y]))
                        centre, axes = np.array([cx[0], cz[0]]), None
                    else:
                        a = float(shape.half_width(y))
                        centre, axes = np.zeros(2), (a, shape.thickness_ratio * a)
                    for method in ("ams", "direct"):
                        st = stats[(view, method)]
                        c0 = time.process_time()
                        e = fit_section_ellipse(q, method)
                        st["cpu_us"].append(1e6 * (time.process_time() - c0))
                        if e is None:
                            st["failed"] += 1
                            continue
                        st["angle"].append(np.degrees(abs(np.angle(np.exp(2j * e.angle))) / 2))
                        st["centre"].append(float(np.linalg.norm(e.centre - centre)))
                        if axes is not None:
                            st["axes"].append(max(abs(e.major / axes[0] - 1), abs(e.minor / axes[1] - 1)))
        for (view, method), s in stats.items():
            out[f"{model}.{view}.{method}"] = {
                "slices": len(s["angle"]) + s["failed"], "failed": s["failed"],
                "angle_err_deg_median": float(np.median(s["angle"])),
                "angle_err_deg_p95": float(np.percentile(s["angle"], 95)),
                "centre_err_mm_median": float(np.median(s["centre"])),
                "centre_err_mm_p95": float(np.percentile(s["centre"], 95)),
                "axes_rel_err_median": float(np.median(s["axes"])) if s["axes"] else None,
                "cpu_us_per_fit_median": float(np.median(s["cpu_us"])),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=6, help="phantoms per shape model (kinds index, little, thumb)")
    ap.add_argument("--spacing", type=float, default=0.033, help="scan grid pitch, mm (0.033: full profile)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = measure(args.n, args.spacing)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{'case':28s} {'slices':>6s} {'fail':>4s} {'angle med':>9s} {'p95':>6s} {'centre med':>10s} "
          f"{'p95':>6s} {'axes rel':>8s} {'us/fit':>6s}")
    for case, r in res.items():
        axes = "-" if r["axes_rel_err_median"] is None else f"{r['axes_rel_err_median']:.4f}"
        print(f"{case:28s} {r['slices']:6d} {r['failed']:4d} {r['angle_err_deg_median']:9.2f} "
              f"{r['angle_err_deg_p95']:6.2f} {r['centre_err_mm_median']:10.3f} {r['centre_err_mm_p95']:6.3f} "
              f"{axes:>8s} {r['cpu_us_per_fit_median']:6.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
