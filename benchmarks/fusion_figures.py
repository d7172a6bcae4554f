"""The pictures of docs/pipeline/fusion.md: one phantom pair fused, its report pictures written small.

    .venv/bin/python benchmarks/fusion_figures.py --seed 1 --kind index --out docs/pipeline/img
    .venv/bin/python benchmarks/fusion_figures.py --seed 1 --kind index --hard --out docs/pipeline/img

Writes ``fusion[-hard]-*.png`` (penalty, sides, unwrapped scans and fused finger, histogram) at half
size where they are large, and prints the pair's figures as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.fusion import fuse  # noqa: E402
from station.evaluation.fusion import pair_conditions, phantom_pair, rms_to_truth  # noqa: E402
from station.fusion_report import write_report  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--kind", default="index")
    ap.add_argument("--hard", action="store_true",
                    help="hard scan conditions of pair number seed - 1 of `eval fusion --seed 1 --hard`")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    weak, conds = pair_conditions(args.seed - 1, args.hard, "mixed", None)
    _, (left, right) = phantom_pair(args.seed, args.kind, 0.033, weak, conds)
    result = fuse(left.cloud, right.cloud)
    tmp = args.out / "_fusion_report"
    summary = result.summary()
    written = write_report(result, tmp, summary)
    prefix = "fusion-hard" if args.hard else "fusion"
    args.out.mkdir(parents=True, exist_ok=True)
    for path in written:
        if path.suffix != ".png":
            continue
        img = cv2.imread(str(path))
        if img.shape[1] > 400:
            img = cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(args.out / f"{prefix}-{path.name}"), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        path.unlink()
    for path in tmp.iterdir():
        path.unlink()
    tmp.rmdir()
    summary["rms_to_truth_mm"] = rms_to_truth(result.transform, left, right) if result.ok else None
    summary["weak_relief"], summary["noise_mm"] = weak, [left.noise_mm, right.noise_mm]
    json.dump({k: v for k, v in summary.items() if k != "transform"}, sys.stdout, default=float)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
