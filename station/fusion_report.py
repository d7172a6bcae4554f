"""Pictures of a fusion for ``fpstation fuse --report DIR`` and docs/pipeline/fusion.md (OpenCV drawing).

The seam penalties L_dis, L_cen and L with the seam (the paper's penalty figure), the side map,
the unwrapped scans and the rolled image of the fused finger, and the depth-discrepancy histogram.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from core.atomic import atomic_write_bytes
from core.fusion import FusionResult, transforms
from core.fusion.mosaic import SIDE_LEFT, SIDE_RIGHT
from core.fusion.rolled import RolledImage, rolled_unwrap

#: Files a report folder holds.
REPORT_FILES = ("penalty.png", "sides.png", "unwrapped-left.png", "unwrapped-right.png",
                "unwrapped-fused.png", "discrepancy-histogram.png", "report.json")

_BG = (40, 40, 40)
_RED = (40, 40, 230)          # BGR
_WHITE = (255, 255, 255)
_LEFT = (200, 120, 40)
_RIGHT = (40, 150, 230)


def _png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"could not encode {path.name}")
    atomic_write_bytes(path, buf.tobytes())


def _titled(image: np.ndarray, title: str, subtitle: str = "") -> np.ndarray:
    """A BGR panel with a title band above it."""
    band = np.full((44 if subtitle else 26, image.shape[1], 3), _BG, np.uint8)
    cv2.putText(band, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, _WHITE, 1, cv2.LINE_AA)
    if subtitle:
        cv2.putText(band, subtitle, (6, 37), cv2.FONT_HERSHEY_SIMPLEX, 0.42, _WHITE, 1, cv2.LINE_AA)
    return np.vstack([band, image])


def _hstack(panels: list[np.ndarray], gap: int = 8) -> np.ndarray:
    h = max(p.shape[0] for p in panels)
    out = []
    for i, p in enumerate(panels):
        pad = np.full((h - p.shape[0], p.shape[1], 3), _BG, np.uint8)
        out.append(np.vstack([p, pad]))
        if i < len(panels) - 1:
            out.append(np.full((h, gap, 3), _BG, np.uint8))
    return np.hstack(out)


def colour_map(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) values -> BGR viridis image, NaN/inf as the background colour."""
    ok = np.isfinite(values)
    scaled = np.clip((np.where(ok, values, lo) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    img = cv2.applyColorMap(np.rint(scaled * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img[~ok] = _BG
    return img


def _draw_seam(img: np.ndarray, seam, endpoints, scale: int) -> np.ndarray:
    out = img.copy()
    if seam is not None and len(seam):
        pts = (seam[:, ::-1] * scale + scale // 2).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], False, _RED, max(1, scale // 2), cv2.LINE_AA)
    if endpoints is not None:
        for r, c in endpoints:
            cv2.circle(out, (int(c * scale + scale // 2), int(r * scale + scale // 2)), 3 * scale, _RED, -1)
    return out


def penalty_figure(result: FusionResult, scale: int = 2) -> np.ndarray:
    """L_dis, L_cen and L over the overlap, each with the seam and its endpoints (BGR)."""
    mos = result.diagnostics.mosaic
    pen = mos.penalty
    up = lambda im: cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)  # noqa: E731
    hi_dis = float(np.nanpercentile(pen.l_dis, 99)) if np.isfinite(pen.l_dis).any() else 1.0
    total = np.where(np.isfinite(pen.total), pen.total, np.nan)
    hi_tot = float(np.nanpercentile(total, 99)) if np.isfinite(total).any() else 1.0
    panels = [
        _titled(_draw_seam(up(colour_map(pen.l_dis, 0.0, hi_dis)), mos.seam, mos.endpoints, scale),
                "L_dis", f"0 - {hi_dis:.3f} mm"),
        _titled(_draw_seam(up(colour_map(pen.l_cen, 0.0, 1.0)), mos.seam, mos.endpoints, scale),
                "L_cen", "0 - 1"),
        _titled(_draw_seam(up(colour_map(total, 0.0, hi_tot)), mos.seam, mos.endpoints, scale),
                f"L = L_dis + {pen.lam:g} L_cen", f"0 - {hi_tot:.3f} mm"),
    ]
    return _hstack(panels)


def sides_figure(result: FusionResult, scale: int = 2) -> np.ndarray:
    """The side map of the mosaic: left scan, right scan, blending band, seam (BGR)."""
    mos = result.diagnostics.mosaic
    img = np.full(mos.side.shape + (3,), _BG, np.uint8)
    img[mos.side == SIDE_LEFT] = _LEFT
    img[mos.side == SIDE_RIGHT] = _RIGHT
    img[mos.band] = (img[mos.band] * 0.5 + 127).astype(np.uint8)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = _draw_seam(img, mos.seam, mos.endpoints, scale)
    note = "seam and blending band" if mos.seam is not None else f"no seam: {mos.skipped}"
    return _titled(img, "left scan (blue) | right scan (orange)", note)


def _grey(image, marks=None) -> np.ndarray:
    """A FingerImage as BGR, background dark, optional (x, y) marks in green."""
    img = cv2.cvtColor(image.pixels, cv2.COLOR_GRAY2BGR)
    img[~image.foreground] = _BG
    for x, y in (marks if marks is not None else []):
        cv2.circle(img, (int(round(x)), int(round(y))), 6, (60, 200, 60), 1, cv2.LINE_AA)
    return img


def histogram_figure(result: FusionResult, bins: int = 40, size=(520, 300)) -> np.ndarray:
    """Histogram of the per-pixel absolute depth discrepancy in the overlap (BGR)."""
    disc = result.diagnostics.discrepancy
    vals = np.abs(disc.per_pixel[np.isfinite(disc.per_pixel)])
    w, h = size
    img = np.full((h, w, 3), 250, np.uint8)
    left, bottom, top, right = 50, h - 40, 30, w - 15
    hi = float(np.percentile(vals, 99.5)) if len(vals) else 1.0
    hi = max(hi, 1e-3)
    counts, edges = np.histogram(np.minimum(vals, hi), bins=bins, range=(0.0, hi))
    cmax = max(int(counts.max()), 1) if len(counts) else 1
    bw = (right - left) / bins
    for i, c in enumerate(counts):
        x0 = int(left + i * bw)
        y0 = int(bottom - (bottom - top) * c / cmax)
        cv2.rectangle(img, (x0, y0), (int(x0 + bw) - 1, bottom), (180, 120, 60), -1)
    cv2.line(img, (left, bottom), (right, bottom), (0, 0, 0), 1)
    cv2.line(img, (left, bottom), (left, top), (0, 0, 0), 1)
    for t in np.linspace(0.0, hi, 5):
        x = int(left + (right - left) * t / hi)
        cv2.line(img, (x, bottom), (x, bottom + 4), (0, 0, 0), 1)
        cv2.putText(img, f"{t:.3f}", (x - 18, bottom + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    mean = disc.mean_abs_mm
    if np.isfinite(mean):
        xm = int(left + (right - left) * min(mean, hi) / hi)
        cv2.line(img, (xm, bottom), (xm, top), (40, 40, 220), 1)
    cv2.putText(img, f"|depth discrepancy| (mm), {disc.pixels} overlap pixels, mean {mean:.4f} mm",
                (left, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "pixels", (4, top + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def fused_rolled(result: FusionResult) -> RolledImage:
    """The rolled-equivalent image of the fused cloud (about its axis, seen from the mosaic view)."""
    f = result.fused
    return rolled_unwrap(f.points, f.normals, f.attributes["depth"].astype(float), result.diagnostics.mosaic_pose)


def write_report(result: FusionResult, folder: Path, summary: dict) -> list[Path]:
    """Write the report pictures (those the result allows) and ``report.json`` into ``folder``.

    Returns
    -------
    The paths written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    d = result.diagnostics
    written = []

    def put(name: str, image: np.ndarray) -> None:
        _png(folder / name, image)
        written.append(folder / name)

    corr = d.correspondences
    inlier_pairs = None
    if corr is not None and result.transform is not None and len(corr):
        dist = np.linalg.norm(transforms.apply(result.transform, corr.source) - corr.target, axis=1)
        inlier_pairs = corr.pairs[dist < 0.2]
    for side, feats, col in (("left", d.left, 0), ("right", d.right, 1)):
        if feats is None:
            continue
        marks = None
        if inlier_pairs is not None:
            marks = [(feats.minutiae[i].x, feats.minutiae[i].y) for i in inlier_pairs[:, col]]
        put(f"unwrapped-{side}.png", _titled(_grey(feats.rendering.unwrapped.image, marks),
                                             f"{side} scan, unwrapped",
                                             "circles: minutiae paired with the other scan"
                                             if marks else ""))
    if result.ok:
        if d.mosaic.penalty is not None:
            put("penalty.png", penalty_figure(result))
        put("sides.png", sides_figure(result))
        rolled = fused_rolled(result)
        put("unwrapped-fused.png", _titled(_grey(rolled.image), "fused finger, rolled-equivalent image",
                                           f"{rolled.area_mm2:.0f} mm^2"))
        summary = {**summary, "area_fused_mm2": rolled.area_mm2}
        if d.discrepancy is not None and d.discrepancy.pixels:
            put("discrepancy-histogram.png", histogram_figure(result))
    path = folder / "report.json"
    atomic_write_bytes(path, (json.dumps(summary, indent=1, default=float) + "\n").encode())
    written.append(path)
    return written
