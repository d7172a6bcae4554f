"""Draw extracted minutiae on finger images (for docs/pipeline/minutiae.md and for inspection).

Endings red, bifurcations green, a tick along each direction; optional skeleton panel and truth.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.image import FingerImage, ImageModality  # noqa: E402
from core.io.image_io import read_image  # noqa: E402
from core.minutia import MinutiaType, direction_vector  # noqa: E402
from core.minutiae import get_extractor  # noqa: E402


def draw(pixels: np.ndarray, minutiae, scale: int = 2, truth=None) -> np.ndarray:
    """BGR picture of ``pixels`` magnified ``scale`` times with the minutiae drawn.

    Parameters
    ----------
    pixels : (H, W) uint8; minutiae : list of Minutia; truth : optional (M, 3) x, y, direction
        drawn as blue squares.

    Returns
    -------
    (scale H, scale W, 3) uint8.
    """
    vis = cv2.resize(cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR), None, fx=scale, fy=scale,
                     interpolation=cv2.INTER_LINEAR)
    if truth is not None:
        for x, y, d in truth:
            p = (int(scale * x), int(scale * y))
            cv2.rectangle(vis, (p[0] - 6, p[1] - 6), (p[0] + 6, p[1] + 6), (255, 120, 0), 1)
    for m in minutiae:
        colour = (0, 0, 230) if m.type == MinutiaType.ENDING else (0, 150, 0)
        v = direction_vector(m.direction)
        p = (int(scale * m.x), int(scale * m.y))
        q = (int(p[0] + 10 * scale * v[0]), int(p[1] + 10 * scale * v[1]))
        cv2.circle(vis, p, 3 * scale, colour, 1 + scale // 2)
        cv2.line(vis, p, q, colour, 1 + scale // 2)
    return vis


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("images", nargs="*", type=Path, help="finger images")
    ap.add_argument("--ppi", type=float, default=None, help="resolution when the file has none")
    ap.add_argument("--phantom", type=int, default=None, metavar="SEED",
                    help="draw a phantom ridge pattern (dark ridges) with its true minutiae")
    ap.add_argument("--skeleton", action="store_true", help="add the skeleton panel")
    ap.add_argument("--scale", type=int, default=2, help="magnification (2)")
    ap.add_argument("--modality", default="contact", choices=[m.value for m in ImageModality],
                    help="modality of the images (selects the extraction parameters; default contact)")
    ap.add_argument("--out", type=Path, required=True, help="PNG or JPEG to write")
    args = ap.parse_args(argv)
    ex = get_extractor()
    rows = []
    items = []
    if args.phantom is not None:
        from core.phantom.pattern import generate_ridge_pattern

        p = generate_ridge_pattern(args.phantom, u_range_mm=(-8, 8), w_range_mm=(0, 18),
                                   pixel_mm=25.4 / 500)
        px = np.clip(255 * (1 - p.ridges), 0, 255).astype(np.uint8)
        truth = np.stack([(p.minutiae.u_mm - p.origin_mm[0]) / p.pixel_mm,
                          (p.minutiae.w_mm - p.origin_mm[1]) / p.pixel_mm,
                          p.minutiae.direction], axis=1)
        items.append((FingerImage(px, 500.0, ImageModality.CONTACT), truth))
    for path in args.images:
        items.append((read_image(path, ppi=args.ppi, default_ppi=500.0,
                                 modality=ImageModality(args.modality)), None))
    for image, truth in items:
        r = ex.extract(image)
        panel = [draw(image.pixels, r.minutiae, scale=args.scale, truth=truth)]
        if args.skeleton:
            panel.append(draw(np.where(r.skeleton, 0, 255).astype(np.uint8), r.minutiae,
                              scale=args.scale))
        rows.append(np.hstack(panel))
        print(f"{len(r.minutiae)} minutiae, period {r.period:.1f} px", file=sys.stderr)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    cv2.imwrite(str(args.out), np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return 0


if __name__ == "__main__":
    sys.exit(main())
