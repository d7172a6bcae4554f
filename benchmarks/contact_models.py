"""How far the elastic contact model is from the arc-length one: contact area and shape, and
where the same skin lands on the platen (true minutiae), on the same fingers, poses and noise.

Usage (from the repository root)::

    nice -n 10 .venv/bin/python benchmarks/contact_models.py --seed 1 --n 5 --frames 16
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import core.phantom.contact as contact  # noqa: E402
from core.phantom.simulate import phantom_surface  # noqa: E402
from core.register.align2d import procrustes_2d  # noqa: E402
from station.evaluation import KIND_CYCLE  # noqa: E402

PITCH = 25.4 / 500


def _shape(mask: np.ndarray) -> float:
    """Elongation of a region: sqrt of the ratio of its second moments (>= 1)."""
    rows, cols = np.nonzero(mask)
    ev = np.linalg.eigvalsh(np.cov(np.stack([cols, rows])))
    return float(np.sqrt(ev[1] / max(ev[0], 1e-9)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    slips = []
    original = contact.press

    def spy(*a, **k):
        sol = original(*a, **k)
        slips.append(float(sol.slipping[sol.contact].mean()) if sol.contact.any() else 0.0)
        return sol

    contact.press = spy
    rows = []
    for k in range(args.n):
        seed = args.seed + k
        kind = KIND_CYCLE[k % len(KIND_CYCLE)]
        surface, rngs = phantom_surface(seed, kind)
        state = rngs["contact"].bit_generator.state
        arc = contact.simulate_rolling(surface, rngs["contact"], n_frames=args.frames)
        rngs["contact"].bit_generator.state = state      # the same poses, distortion and noise
        ela = contact.simulate_rolling(surface, rngs["contact"], n_frames=args.frames,
                                       contact_model="elastic")
        for i in arc.sampled:
            both = arc.minutiae_inside[i] & ela.minutiae_inside[i]
            a, b = arc.minutiae_px[i][both], ela.minutiae_px[i][both]
            rot, t = procrustes_2d(a, b)
            d = np.linalg.norm(a @ rot.T + t - b, axis=1) * PITCH
            overlap = (arc.masks[i] & ela.masks[i]).sum() / (arc.masks[i] | ela.masks[i]).sum()
            rows.append({"seed": seed, "frame": int(i), "area_arc": float(arc.area_mm2[i]),
                         "area_elastic": float(ela.area_mm2[i]), "iou": float(overlap),
                         "elong_arc": _shape(arc.masks[i]), "elong_elastic": _shape(ela.masks[i]),
                         "minutiae": int(both.sum()), "shift_mean_mm": float(d.mean()),
                         "shift_max_mm": float(d.max())})
        print(f"[models] {k + 1}/{args.n}: seed {seed} {kind.value}", file=sys.stderr, flush=True)
    contact.press = original
    med = {key: float(np.median([r[key] for r in rows])) for key in rows[0] if key not in ("seed", "frame")}
    out = {"frames": len(rows), "median": med,
           "shift_mean_mm_range": [min(r["shift_mean_mm"] for r in rows), max(r["shift_mean_mm"] for r in rows)],
           "shift_max_mm_max": max(r["shift_max_mm"] for r in rows),
           "slipping_fraction_median": float(np.median(slips)) if slips else None}
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for key, v in out.items():
            print(f"{key:28} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
