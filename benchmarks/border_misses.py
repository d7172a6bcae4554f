"""Crops of the true minutiae near a phantom print's boundary that the extractor misses.

Shows why ``fpstation eval extract`` leaves a band along the boundary out of its main figures:
each tile is the FTIR frame around a missed true minutia (magenta) and the same crop with the
extractor's skeleton (green) and its background (blue).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from core.image import FingerImage, ImageModality  # noqa: E402
from core.minutia import minutiae_to_array  # noqa: E402
from core.minutiae import get_extractor  # noqa: E402
from core.phantom.simulate import FULL, simulate_finger  # noqa: E402

HALF = 30  # crop half side, pixels


def tiles_for_frame(frame: np.ndarray, true_mask: np.ndarray, true_xy: np.ndarray, result,
                    band: tuple[float, float], tol_px: float) -> list[np.ndarray]:
    """Two-panel tiles of the true minutiae in ``band`` (pixels from the boundary) not found."""
    dist = cv2.distanceTransform(np.pad(true_mask, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    found = minutiae_to_array(result.minutiae)
    tree = cKDTree(found[:, :2]) if len(found) else None
    h, w = frame.shape
    out = []
    for x, y in np.rint(true_xy).astype(int):
        if not (HALF <= x < w - HALF and HALF <= y < h - HALF):
            continue
        if not band[0] <= dist[y, x] < band[1]:
            continue
        if tree is not None and tree.query((x, y))[0] <= tol_px:
            continue
        sl = np.s_[y - HALF:y + HALF + 1, x - HALF:x + HALF + 1]
        grey = cv2.cvtColor(frame[sl], cv2.COLOR_GRAY2BGR)
        over = grey.copy()
        over[result.skeleton[sl]] = (0, 180, 0)
        bg = ~result.mask[sl]
        over[bg] = (0.5 * over[bg] + np.array([64, 0, 0])).astype(np.uint8)
        for img in (grey, over):
            cv2.circle(img, (HALF, HALF), 5, (255, 0, 255), 1)
        out.append(np.hstack([grey, over, np.zeros((2 * HALF + 1, 4, 3), np.uint8)]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1, help="phantom seed (1)")
    ap.add_argument("--kind", default="index", help="finger kind (index)")
    ap.add_argument("--band", type=float, nargs=2, default=(4.0, 12.0),
                    help="distance range from the contact boundary, pixels (4 12)")
    ap.add_argument("--tiles", type=int, default=12, help="how many tiles (12, three a row)")
    ap.add_argument("--out", type=Path, required=True, help="output image (.jpg or .png)")
    args = ap.parse_args()
    contact = simulate_finger(args.seed, args.kind, FULL).contact
    extractor = get_extractor("fpstation")
    tiles: list[np.ndarray] = []
    for i in contact.sampled:
        image = FingerImage(contact.frames[i], ppi=contact.ppi, modality=ImageModality.CONTACT)
        inside = np.asarray(contact.minutiae_inside[i], bool)
        tiles += tiles_for_frame(contact.frames[i], contact.masks[i],
                                 np.asarray(contact.minutiae_px[i])[inside],
                                 extractor.extract(image), tuple(args.band), 12.0)
        if len(tiles) >= args.tiles:
            break
    n = len(tiles) - len(tiles) % 3
    if n == 0:
        print("no missed true minutiae in that band", file=sys.stderr)
        return 1
    rows = [np.hstack(tiles[k:k + 3]) for k in range(0, min(n, args.tiles), 3)]
    picture = cv2.resize(np.vstack(rows), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(args.out), picture)
    print(f"{len(rows) * 3} tiles -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
