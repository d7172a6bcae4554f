#!/usr/bin/env python3
"""Render the pictures of docs/phantom.md from a phantom session written by ``fpstation phantom``.

Usage: ``.venv/bin/python tools/phantom_pictures.py SESSION_DIR --out docs/img/phantom``
(the docs use ``fpstation phantom --seed 1 --kind index --out /tmp/phantom-1``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from core.io.image_io import read_image, read_image_array
from core.io.pointcloud_io import read_point_cloud
from core.session import read_session


def render_scan(points: np.ndarray, pixel_mm: float = 0.04) -> np.ndarray:
    """Hill-shaded orthographic depth image of a scan, seen along -z (the scanner's view)."""
    xy = points[:, :2]
    lo = xy.min(axis=0)
    col = ((xy[:, 0] - lo[0]) / pixel_mm).astype(int)
    row = ((xy[:, 1].max() - xy[:, 1]) / pixel_mm).astype(int)
    depth = np.full((row.max() + 1, col.max() + 1), -np.inf)
    np.maximum.at(depth, (row, col), points[:, 2])
    mask = np.isfinite(depth)
    filled = np.where(mask, depth, np.nanmin(np.where(mask, depth, np.nan)))
    filled = cv2.inpaint(filled.astype(np.float32), (~mask).astype(np.uint8), 2, cv2.INPAINT_NS) \
        if (~mask).any() else filled.astype(np.float32)
    gy, gx = np.gradient(cv2.GaussianBlur(filled, (0, 0), 0.7), pixel_mm)
    light = np.array([-0.5, 0.5, 0.7]) / np.linalg.norm([-0.5, 0.5, 0.7])
    shade = (-gx * light[0] + gy * light[1] + light[2]) / np.sqrt(gx**2 + gy**2 + 1)
    img = np.clip(shade * 255, 0, 255).astype(np.uint8)
    img[~cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)).astype(bool)] = 255
    return img


def crop_to_print(grey: np.ndarray, margin: int = 16) -> tuple[slice, slice]:
    """Bounding box of the dark (ridge) pixels of a contact frame, with a margin."""
    rows, cols = np.nonzero(grey < 128)
    if len(rows) == 0:
        return slice(None), slice(None)
    return (slice(max(rows.min() - margin, 0), rows.max() + margin),
            slice(max(cols.min() - margin, 0), cols.max() + margin))


def draw_minutiae(grey: np.ndarray, px: np.ndarray, keep: np.ndarray) -> np.ndarray:
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    for x, y in np.asarray(px)[np.asarray(keep, bool)]:
        cv2.circle(out, (int(round(x)), int(round(y))), 6, (0, 0, 255), 2)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("session", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/img/phantom"))
    args = ap.parse_args()
    session = read_session(args.session)
    truth = json.loads(session.truth_path("truth.json").read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    position = session.fingers[0].position

    for scan in session.captures(modality="scan-3d"):
        img = render_scan(read_point_cloud(session.path_of(scan)).points)
        cv2.imwrite(str(args.out / f"{scan.step}.png"), img)

    photo = session.captures(step="photo-left")[0]
    rgb, _ = read_image_array(session.path_of(photo))
    t = next(p for p in truth["photos"] if p["step"] == "photo-left")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    for (x, y), vis in zip(t["minutiae_px"], t["minutiae_visible"]):
        if vis:
            cv2.circle(bgr, (int(round(x)), int(round(y))), 7, (0, 0, 255), 2)
    cv2.imwrite(str(args.out / "photo-left.jpg"), cv2.resize(bgr, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA),
                [cv2.IMWRITE_JPEG_QUALITY, 85])

    sampled = session.sampled_frames(position)
    tiles = [cv2.resize(read_image(session.path_of(c)).pixels, None, fx=0.3, fy=0.3,
                        interpolation=cv2.INTER_AREA) for c in sampled]
    cv2.imwrite(str(args.out / "contact-sampled.png"), np.vstack([np.hstack(tiles[:4]), np.hstack(tiles[4:])]))
    mid = sampled[len(sampled) // 2]
    frame_truth = truth["contact"]["frames"][mid.frame_index]
    frame = read_image(session.path_of(mid)).pixels
    box = crop_to_print(frame)
    cv2.imwrite(str(args.out / "contact-frame-minutiae.png"),
                draw_minutiae(frame, frame_truth["minutiae_px"], frame_truth["minutiae_inside"])[box])

    pattern = np.load(session.truth_path("pattern.npz"))["ridges_u8"]
    cv2.imwrite(str(args.out / "pattern.png"), cv2.resize(255 - pattern, None, fx=0.5, fy=0.5,
                                                          interpolation=cv2.INTER_AREA))
    print(f"wrote {len(list(args.out.glob('*.*')))} pictures to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
