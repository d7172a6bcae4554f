"""Pictures of docs/pipeline/registration.md: the pose-estimation example, the score scatter and
the gain histogram, the deformation fields; from an evaluation's saved images and one re-run.

Usage (from the repository root)::

    nice -n 10 .venv/bin/fpstation eval contact --seed 1 --n 20 --save-images /tmp/contact --json
    .venv/bin/python benchmarks/contact_figures.py /tmp/contact --out docs/pipeline/img --seed 1 --frame 11
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.finger import FingerKind  # noqa: E402
from core.image import FingerImage, ImageModality  # noqa: E402
from core.register.contact import as_contact_print, register_contact  # noqa: E402
from core.register.deformation import draw_field  # noqa: E402
from station.evaluation import KIND_CYCLE  # noqa: E402
from station.evaluation.contact import build_case, pose_aware_score  # noqa: E402

FONT = cv2.FONT_HERSHEY_SIMPLEX


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    cv2.putText(out, text, (10, 30), FONT, 0.9, (255, 255, 255), 5, cv2.LINE_AA)
    cv2.putText(out, text, (10, 30), FONT, 0.9, (0, 0, 0), 2, cv2.LINE_AA)
    return out


def _crop_rows(img: np.ndarray, mask: np.ndarray, pad: int = 20) -> tuple[slice, slice]:
    rows, cols = np.nonzero(mask)
    return (slice(max(rows.min() - pad, 0), rows.max() + pad),
            slice(max(cols.min() - pad, 0), cols.max() + pad))


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    s = height / img.shape[0]
    return cv2.resize(img, (int(round(img.shape[1] * s)), height), interpolation=cv2.INTER_AREA)


def pose_example(case, frame: int, reg, out: Path) -> None:
    """Contact frame | generic unwrapping (raw 3D pose) | pose-aware image (estimated pose)."""
    imp = case.sequence.frames[frame]
    rs, cs = _crop_rows(imp, case.sequence.masks[frame], 40)
    gen = as_contact_print(case.gallery.generic.unwrapped.image)
    gm = case.gallery.generic.unwrapped.image.mask
    grs, gcs = _crop_rows(gen, gm, 10)
    pa = reg.contact_image()[rs, cs]
    h = 420
    r, p, y = reg.pose.euler_deg
    tr, tp, ty = case.sequence.poses[frame].euler_deg
    tiles = [_label(_fit(imp[rs, cs], h), "contact 2D"),
             _label(_fit(gen[grs, gcs], h), "raw 3D pose"),
             _label(_fit(pa, h), "estimated pose")]
    gap = np.full((h, 10, 3), 255, np.uint8)
    strip = np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], axis=1)
    note = np.full((40, strip.shape[1], 3), 255, np.uint8)
    cv2.putText(note, f"true roll/pitch/yaw {tr:.1f} / {tp:.1f} / {ty:.1f} deg; estimated "
                      f"{r:.1f} / {p:.1f} / {y:.1f}; score {reg.score_generic:.3f} -> "
                      f"{reg.score_pose_aware:.3f}", (10, 27), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(out / "registration-pose-example.png"), np.concatenate([strip, note], axis=0))


def deformation_pictures(case, frame: int, reg, out: Path) -> None:
    imp = case.sequence.frames[frame]
    rs, cs = _crop_rows(imp, case.sequence.masks[frame], 30)
    left = draw_field(imp, reg.deformation_generic)[rs, cs]
    right = draw_field(imp, reg.deformation_pose_aware)[rs, cs]
    left = _label(left, f"generic {reg.deformation_generic.mean_mm:.3f} mm")
    right = _label(right, f"pose-aware {reg.deformation_pose_aware.mean_mm:.3f} mm")
    gap = np.full((left.shape[0], 10, 3), 255, np.uint8)
    cv2.imwrite(str(out / "registration-deformation.png"), np.concatenate([left, gap, right], axis=1))


def scatter_and_histogram(index: list[dict], out: Path, title: str) -> None:
    g = np.array([e["score_generic"] for e in index])
    p = np.array([e["score_pose_aware"] if e["registered"] else e["score_generic"] for e in index])
    size, m = 460, 60
    top = float(max(g.max(), p.max()) * 1.05)
    img = np.full((size + 2 * m, size + 2 * m, 3), 255, np.uint8)

    def px(v):
        return (m + v / top * size).astype(int)

    cv2.rectangle(img, (m, m), (m + size, m + size), (0, 0, 0), 1)
    cv2.line(img, (m, m + size), (m + size, m), (150, 150, 150), 1, cv2.LINE_AA)
    for t in np.arange(0, top, 0.1):                 # ticks every 0.1
        x = int(px(np.array(t)))
        cv2.line(img, (x, m + size), (x, m + size + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{t:.1f}", (x - 12, m + size + 20), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        y = m + size - (x - m)
        cv2.line(img, (m - 5, y), (m, y), (0, 0, 0), 1)
        cv2.putText(img, f"{t:.1f}", (m - 35, y + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for a, b in zip(px(g), px(p)):
        cv2.circle(img, (int(a), int(m + size - (b - m))), 3, (200, 80, 20), -1, cv2.LINE_AA)
    cv2.putText(img, "generic score", (m + size // 2 - 50, m + size + 45), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "pose-aware score", (5, m - 20), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (m + 120, m - 20), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(out / "registration-scatter.png"), img)

    gain = p - g
    edges = np.linspace(min(-0.1, gain.min()), max(0.4, gain.max()), 26)
    counts, _ = np.histogram(gain, edges)
    w, h = 520, 300
    hist = np.full((h + 2 * m, w + 2 * m, 3), 255, np.uint8)
    bw = w / len(counts)
    for k, c in enumerate(counts):
        x0 = int(m + k * bw)
        y0 = int(m + h - c / max(counts.max(), 1) * h)
        colour = (40, 160, 40) if edges[k] >= 0 else (40, 40, 200)
        cv2.rectangle(hist, (x0 + 1, y0), (int(x0 + bw) - 1, m + h), colour, -1)
    zero = int(m + (0 - edges[0]) / (edges[-1] - edges[0]) * w)
    cv2.line(hist, (zero, m), (zero, m + h), (0, 0, 0), 1)
    for t in np.arange(np.ceil(edges[0] * 10) / 10, edges[-1], 0.1):
        x = int(m + (t - edges[0]) / (edges[-1] - edges[0]) * w)
        cv2.putText(hist, f"{t:.1f}", (x - 12, m + h + 20), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(hist, "score gain (pose-aware - generic)", (m + 120, m + h + 45), FONT, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(hist, f"genuine pairs: {len(gain)}, max bin {counts.max()}", (m, m - 20), FONT, 0.5,
                (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(out / "registration-gain.png"), hist)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("images", type=Path, help="folder of `fpstation eval contact --save-images`")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=1, help="phantom of the examples")
    ap.add_argument("--frame", type=int, default=None, help="its frame (default: second chosen)")
    ap.add_argument("--title", default="20 phantoms x 8 frames, fpstation matcher")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    index = json.loads((args.images / "index.json").read_text())["pairs"]
    scatter_and_histogram(index, args.out, args.title)
    kind = KIND_CYCLE[(args.seed - 1) % len(KIND_CYCLE)]
    case = build_case(args.seed, FingerKind(kind), SimpleNamespace(
        spacing=None, realistic=False, frames=None, contact_model="arclength", cloud="truth-fused"))
    frame = int(case.frames[1]) if args.frame is None else args.frame
    reg = register_contact(case.gallery, FingerImage(case.sequence.frames[frame], ppi=500,
                                                     modality=ImageModality.CONTACT))
    pose_example(case, frame, reg, args.out)
    deformation_pictures(case, frame, reg, args.out)
    print(f"seed {args.seed} frame {frame}: registered {reg.registered}, "
          f"score {reg.score_generic:.3f} -> {pose_aware_score(reg):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
