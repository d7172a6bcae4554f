"""A capture or result image drawn in the terminal with textual-image (Sixel, Kitty graphics or
coloured half cells), with a caption; grey (H, W) uint8 arrays in, nothing rendered by hand."""
from __future__ import annotations

from typing import Any

import numpy as np
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Label

from station.tui.widgets.redraw import update_static

__all__ = ["Preview", "image_class", "scan_depth_preview"]


def image_class(kind: str):
    """The textual-image widget class for a preview kind (None for ``none``)."""
    if kind == "none":
        return None
    from textual_image.widget import HalfcellImage, UnicodeImage
    if kind == "halfcell":
        return HalfcellImage
    if kind == "unicode":
        return UnicodeImage
    from textual_image.widget import Image
    return Image


def to_pil(array: np.ndarray):
    """A grey (H, W) uint8 array (or RGB (H, W, 3)) as a PIL image."""
    from PIL import Image as PILImage
    a = np.asarray(array)
    if a.dtype != np.uint8:
        lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
        a = np.zeros(a.shape, np.uint8) if hi <= lo else \
            ((np.nan_to_num(a, nan=lo) - lo) * (255.0 / (hi - lo))).astype(np.uint8)
    return PILImage.fromarray(a)


def scan_depth_preview(ply: bytes, size: int = 160) -> np.ndarray | None:
    """A small grey top view of a 3D scan (height as brightness), for the capture screen.

    Points are binned on the x-y plane (mean z per bin, numpy only); returns a (H, W) uint8
    image at most ``size`` pixels on its long side, or None for an empty cloud.
    """
    from core.io.pointcloud_io import parse_point_cloud

    points = parse_point_cloud(ply, "ply").points
    if len(points) == 0:
        return None
    xy, z = points[:, :2], points[:, 2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = float(max(hi - lo)) or 1.0
    shape = np.maximum(1, np.ceil((hi - lo) / span * (size - 1)).astype(int) + 1)
    ij = np.minimum(((xy - lo) / span * (size - 1)).astype(int), shape - 1)
    flat = ij[:, 1] * shape[0] + ij[:, 0]
    total = np.bincount(flat, weights=z, minlength=int(shape[0] * shape[1]))
    count = np.bincount(flat, minlength=int(shape[0] * shape[1]))
    depth = np.full(total.shape, np.nan)
    depth[count > 0] = total[count > 0] / count[count > 0]
    depth = depth.reshape(shape[1], shape[0])[::-1]
    zlo, zhi = np.nanmin(depth), np.nanmax(depth)
    out = np.zeros(depth.shape, np.uint8)
    seen = ~np.isnan(depth)
    out[seen] = (40 + 215 * (depth[seen] - zlo) / max(zhi - zlo, 1e-9)).astype(np.uint8)
    return out


class Preview(Vertical):
    """A titled image slot: :meth:`show` an array (or None) with a caption."""

    DEFAULT_CSS = """
    Preview { height: auto; width: 1fr; }
    Preview > .preview-title { text-style: bold; }
    Preview > .preview-image { width: 100%; height: 14; }
    Preview > .preview-caption { color: $text-muted; }
    """

    def __init__(self, kind: str, title: str, *, id: str | None = None,
                 classes: str | None = None):
        super().__init__(id=id, classes=classes)
        self.kind = kind
        self.title = title
        self._shown: Any = None

    def compose(self) -> ComposeResult:
        yield Label(self.title, classes="preview-title")
        cls = image_class(self.kind)
        if cls is not None:
            yield cls(None, classes="preview-image")
        yield Label("no image yet", classes="preview-caption")

    def show(self, array: Any, caption: str = "") -> None:
        """Draw ``array`` ((H, W) uint8; None clears) and set the caption."""
        if array is self._shown:
            update_static(self.query_one(".preview-caption", Label), caption or "")
            return
        self._shown = array
        images = self.query(".preview-image")
        if images:
            images.first().image = None if array is None else to_pil(array)
        text = caption or ("no image yet" if array is None else "")
        if array is not None and self.kind == "none":
            text = (text + " " if text else "") + f"({array.shape[1]}x{array.shape[0]} px, " \
                "previews are off)"
        update_static(self.query_one(".preview-caption", Label), text)
