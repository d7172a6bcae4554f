"""Pictures of contactless registration for docs/pipeline/registration.md and docs/phantom.md.

    .venv/bin/python benchmarks/contactless_pictures.py --out docs/pipeline/img [--seeds 1-5]

Writes ``registration-reprojection.jpg`` (true minutiae green, reprojected red, the 3D finger's
outline magenta, on one phantom photo), ``registration-errors.png`` (histogram of the true 3D
minutiae's reprojection errors in ridge periods over the seeds' photos, default and hard),
``registration-bridge.jpg`` (raw preprocessed photo, bridged image, a contact frame of the same
finger) and, with ``--phantom-out``, ``photo-hard.jpg`` (a hard phantom photo).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.finger import FingerKind  # noqa: E402
from core.register.contactless import register_photo  # noqa: E402
from core.register.drawing import draw_reprojection  # noqa: E402
from core.register.finger3d import prepare_reference  # noqa: E402
from station.evaluation import KIND_CYCLE  # noqa: E402
from station.evaluation.contactless import phantom_finger, true_minutia_errors  # noqa: E402


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def histogram(values: dict, path: Path, top: float = 1.5, bins: int = 30) -> None:
    """A histogram picture (cv2 only): one outline per series, x in ridge periods."""
    w, h, m = 720, 360, 50
    img = np.full((h, w, 3), 255, np.uint8)
    edges = np.linspace(0, top, bins + 1)
    colours = [(40, 120, 220), (220, 80, 40)]
    counts = {k: np.histogram(np.clip(v, 0, top - 1e-9), edges)[0] / max(len(v), 1) for k, v in values.items()}
    ymax = max(c.max() for c in counts.values()) * 1.1
    cv2.line(img, (m, h - m), (w - 10, h - m), (0, 0, 0), 1)
    cv2.line(img, (m, h - m), (m, 10), (0, 0, 0), 1)
    for x in np.arange(0, top + 1e-9, 0.25):
        px = int(m + x / top * (w - m - 10))
        cv2.line(img, (px, h - m), (px, h - m + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{x:.2f}", (px - 14, h - m + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, "reprojection error of the true 3D minutiae (ridge periods)", (m + 60, h - 10),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    for k, (name, c) in enumerate(counts.items()):
        pts = []
        for i, v in enumerate(c):
            x0 = int(m + edges[i] / top * (w - m - 10))
            x1 = int(m + edges[i + 1] / top * (w - m - 10))
            y = int(h - m - v / ymax * (h - m - 20))
            pts += [(x0, y), (x1, y)]
        cv2.polylines(img, [np.array(pts, np.int32)], False, colours[k % 2], 2)
        med = float(np.median(values[name]))
        cv2.putText(img, f"{name}: {len(values[name])} minutiae, median {med:.2f}", (m + 250, 30 + 18 * k),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, colours[k % 2], 1)
    cv2.imwrite(str(path), img)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--phantom-out", type=Path, default=None)
    ap.add_argument("--seeds", default="1-5")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    errors = {"default": [], "hard": []}
    for k, seed in enumerate(_seeds(args.seeds)):
        kind = FingerKind(KIND_CYCLE[k % len(KIND_CYCLE)])
        for hard in (False, True):
            data = phantom_finger(seed, kind, hard=hard, contact=(k == 0 and not hard))
            ref = prepare_reference(data["cloud"])
            for ph in data["photos"]:
                if args.phantom_out is not None and k == 0 and hard and ph.name == "photo-frontal":
                    args.phantom_out.mkdir(parents=True, exist_ok=True)
                    small = cv2.resize(ph.rgb, (600, 800), interpolation=cv2.INTER_AREA)
                    cv2.imwrite(str(args.phantom_out / "photo-hard.jpg"), cv2.cvtColor(small, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, 85])
                reg = register_photo(ph.rgb, ref)
                if not reg.registered:
                    continue
                errors["hard" if hard else "default"] += list(true_minutia_errors(reg, ph, data["surface"])[1])
                if k == 0 and not hard and ph.name == "photo-left":
                    vis = np.asarray(ph.minutiae_visible, bool)
                    pic = draw_reprojection(ph.rgb, reg, ref, true_px=ph.minutiae_px[vis])
                    ys, xs = np.nonzero(reg.preprocessed.finger_mask)
                    crop = pic[max(0, ys.min() - 40):ys.max() + 40, max(0, xs.min() - 40):xs.max() + 40]
                    cv2.imwrite(str(args.out / "registration-reprojection.jpg"),
                                cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
                    raw = reg.preprocessed.image.pixels
                    bridged = reg.bridged.image.pixels
                    contact = data["contact"][len(data["contact"]) // 2]
                    hh = 480
                    row = [cv2.resize(x, (int(x.shape[1] * hh / x.shape[0]), hh), interpolation=cv2.INTER_AREA)
                           for x in (raw, bridged, contact)]
                    gap = np.full((hh, 12), 255, np.uint8)
                    cv2.imwrite(str(args.out / "registration-bridge.jpg"),
                                np.hstack([row[0], gap, row[1], gap, row[2]]), [cv2.IMWRITE_JPEG_QUALITY, 85])
        print(f"[pictures] seed {seed} done", file=sys.stderr)
    histogram({k: np.asarray(v) for k, v in errors.items() if v}, args.out / "registration-errors.png")
    for k, v in errors.items():
        if v:
            print(f"{k}: {len(v)} true minutiae, median {np.median(v):.3f}, 90th percentile "
                  f"{np.percentile(v, 90):.3f} ridge periods")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
