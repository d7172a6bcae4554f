"""Measure parameter sets of the extractor's CONTACTLESS modality on phantom photos.

Each photo is preprocessed (core.minutiae.photo, scale from the phantom's true ridge period so
that the 3D side plays no part), its minutiae extracted with each candidate set, and compared
with the photo's true minutiae (visible ones, carried into the preprocessed image): precision
and recall within 12 px and 30 degrees, one to one, away from a 5 px band along the border (as
``fpstation eval extract``). Default and hard photos.

    .venv/bin/python benchmarks/contactless_params.py --seeds 1-5 [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.finger import FingerKind  # noqa: E402
from core.minutia import minutiae_to_array  # noqa: E402
from core.minutiae.extractor import CONTACT, CONTACTLESS, FpstationExtractor  # noqa: E402
from core.minutiae.photo import preprocess_photo  # noqa: E402
from core.phantom.photo import HARD_PHOTOS, PHOTO_VIEWS, simulate_photo  # noqa: E402
from core.phantom.simulate import phantom_surface  # noqa: E402
from station.evaluation import KIND_CYCLE  # noqa: E402
from station.evaluation.extract import count_matches, inside_band  # noqa: E402

CANDIDATES = {
    "current": CONTACTLESS,
    "contact-like": replace(CONTACT, use_image_mask=True),
    "coherence-0.3": replace(CONTACTLESS, min_coherence=0.3),
    "orient-12": replace(CONTACTLESS, orient_sigma=12.0),
    "gabor-long": replace(CONTACTLESS, gabor_along=0.9),
    "border-6": replace(CONTACTLESS, border=6.0),
    "orient-12-coh-0.3": replace(CONTACTLESS, orient_sigma=12.0, min_coherence=0.3),
    "orient-12-long-coh-0.3": replace(CONTACTLESS, orient_sigma=12.0, gabor_along=0.9, min_coherence=0.3),
}


def _seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="1-5")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    totals = {(name, hard): [0, 0, 0] for name in CANDIDATES for hard in (False, True)}
    t0 = time.perf_counter()
    for k, seed in enumerate(_seeds(args.seeds)):
        kind = KIND_CYCLE[k % len(KIND_CYCLE)]
        for hard in (False, True):
            surface, rngs = phantom_surface(seed, FingerKind(kind))
            target = 500.0 / 25.4 * float(np.median(surface.pattern.period_mm))
            for name in PHOTO_VIEWS:
                ph = simulate_photo(surface, rngs[name], name=name, conditions=HARD_PHOTOS if hard else None)
                pre = preprocess_photo(ph.rgb, target_period_px=target)
                if pre.image is None:
                    continue
                img = pre.image
                vis = np.asarray(ph.minutiae_visible, bool)
                true_xy = pre.from_photo(ph.minutiae_px[vis])
                true_dir = np.asarray(ph.minutiae_direction)[vis]
                h, w = img.shape
                inside = ((true_xy[:, 0] >= 0) & (true_xy[:, 0] < w) & (true_xy[:, 1] >= 0) & (true_xy[:, 1] < h))
                true_xy, true_dir = true_xy[inside], true_dir[inside]
                keep_t = inside_band(img.foreground, true_xy, 5.0)
                for cand, params in CANDIDATES.items():
                    found = minutiae_to_array(FpstationExtractor(params, keep_maps=False).extract(img).minutiae)
                    keep_f = inside_band(img.foreground, found[:, :2], 5.0) if len(found) else np.zeros(0, bool)
                    tp = count_matches(found[keep_f], true_xy[keep_t], true_dir[keep_t], 12.0, np.radians(30))
                    tot = totals[(cand, hard)]
                    tot[0] += tp
                    tot[1] += int(keep_f.sum())
                    tot[2] += int(keep_t.sum())
        print(f"[contactless_params] seed {seed} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    rows = []
    for (cand, hard), (tp, found, true) in totals.items():
        p = tp / found if found else float("nan")
        r = tp / true if true else float("nan")
        rows.append({"set": cand, "photos": "hard" if hard else "default", "precision": p, "recall": r,
                     "f1": 2 * p * r / (p + r) if p + r else 0.0, "found": found, "true": true, "matched": tp})
    if args.json:
        json.dump(rows, sys.stdout)
        print()
    else:
        for row in rows:
            print(f"{row['set']:24s} {row['photos']:8s} precision {row['precision']:.3f} recall {row['recall']:.3f} "
                  f"f1 {row['f1']:.3f} ({row['matched']}/{row['found']} found, {row['true']} true)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
