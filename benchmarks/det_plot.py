#!/usr/bin/env python3
"""Draw DET curves (FNMR against FMR, log-log) from the scores ``fvc_peer.py --scores-out`` wrote.

Usage: ``.venv/bin/python benchmarks/det_plot.py SCORES.json --set DB1_B --out docs/pipeline/img/det-db1_b.png``
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.minutiae.metrics import det_curve, eer  # noqa: E402

COLOURS = [(200, 60, 20), (20, 120, 220), (40, 170, 40), (150, 40, 160), (30, 30, 30)]
LO = 1e-4  # lowest rate on the axes


def to_px(rate: np.ndarray, lo: float, size: int, flip: bool) -> np.ndarray:
    v = (np.log10(np.clip(rate, lo, 1.0)) - np.log10(lo)) / -np.log10(lo)
    return (size * (1 - v) if flip else size * v).astype(np.int32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scores", type=Path)
    ap.add_argument("--set", default="DB1_B")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    curves = [c for c in json.loads(args.scores.read_text()) if c["set"] == args.set]
    w, h, m = 640, 520, 70
    img = np.full((h + 2 * m, w + 2 * m, 3), 255, np.uint8)
    for k in range(5):                                   # decades 1e-4 .. 1
        x = m + int(w * k / 4)
        y = m + int(h * k / 4)
        cv2.line(img, (x, m), (x, m + h), (225, 225, 225), 1)
        cv2.line(img, (m, y), (m + w, y), (225, 225, 225), 1)
        label = f"1e-{4 - k}" if k < 4 else "1"
        cv2.putText(img, label, (x - 18, m + h + 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        cv2.putText(img, f"1e-{k}" if k else "1", (m - 52, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1)
    cv2.rectangle(img, (m, m), (m + w, m + h), (0, 0, 0), 1)
    cv2.putText(img, "FMR (cross impostors)", (m + w // 2 - 90, m + h + 50), cv2.FONT_HERSHEY_SIMPLEX,
                0.55, (0, 0, 0), 1)
    cv2.putText(img, "FNMR", (8, m - 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    cv2.putText(img, f"FVC2002 {args.set}: DET", (m, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 2)
    for k, c in enumerate(curves):
        det = det_curve(c["genuine"], c["impostor_cross"])
        x = m + to_px(det.fmr, LO, w, flip=False)
        y = m + to_px(det.fnmr, LO, h, flip=True)
        colour = COLOURS[k % len(COLOURS)]
        cv2.polylines(img, [np.stack([x, y], axis=1)], False, colour, 2, cv2.LINE_AA)
        e = eer(c["genuine"], c["impostor_cross"])
        cv2.putText(img, f"{c['extractor']} + {c['matcher']}: EER {e:.4f}", (m + 12, m + 24 + 22 * k),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img)
    print(f"wrote {args.out} ({len(curves)} curves)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
