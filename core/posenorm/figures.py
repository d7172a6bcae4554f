"""Pictures of pose normalisation: fitted ellipses over their slices, centres with the axis, error boxes.

The paper's ellipse figure (``fpstation pose --report``) and error box plots (``fpstation eval pose --figures``).
"""
from __future__ import annotations

import cv2
import numpy as np

from core.posenorm.ellipse import ellipse_points
from core.posenorm.normalise import PoseNormalisation

__all__ = ["ellipse_figure", "axis_figure", "error_box_plots"]

_WHITE = (255, 255, 255)
_GREY = (170, 170, 170)
_DARK = (40, 40, 40)
_BLUE = (30, 110, 200)      # RGB (cv2 draws channel values as given)
_RED = (210, 40, 40)
_GREEN = (60, 160, 60)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


class _Panel:
    """Data coordinates (mm or degrees) to pixels of one rectangular panel, equal or free aspect."""

    def __init__(self, img: np.ndarray, box: tuple[int, int, int, int], xlim, ylim, *, equal: bool) -> None:
        self.img = img
        x0, y0, w, h = box
        (xa, xb), (ya, yb) = xlim, ylim
        sx, sy = w / max(xb - xa, 1e-9), h / max(yb - ya, 1e-9)
        if equal:
            sx = sy = min(sx, sy)
        self.sx, self.sy = sx, sy
        self.ox = x0 + 0.5 * (w - sx * (xb - xa)) - sx * xa
        self.oy = y0 + 0.5 * (h + sy * (yb - ya)) + sy * ya
        self.box = box

    def px(self, x, y) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        return np.stack([self.ox + self.sx * x, self.oy - self.sy * y], axis=-1).astype(np.int32)

    def points(self, x, y, colour, radius: int = 1) -> None:
        p = self.px(x, y)
        h, w = self.img.shape[:2]
        p = p[(p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)]
        if radius <= 1:
            self.img[p[:, 1], p[:, 0]] = colour
            return
        # discs of the radius at every point at once: the points' pixels dilated by a disc
        spots = np.zeros((h, w), np.uint8)
        spots[p[:, 1], p[:, 0]] = 1
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        self.img[cv2.dilate(spots, disc) > 0] = colour

    def line(self, x, y, colour, thickness: int = 2) -> None:
        cv2.polylines(self.img, [self.px(x, y).reshape(-1, 1, 2)], False, colour, thickness, cv2.LINE_AA)

    def frame(self, title: str) -> None:
        x0, y0, w, h = self.box
        cv2.rectangle(self.img, (x0, y0), (x0 + w, y0 + h), _GREY, 1)
        cv2.putText(self.img, title, (x0 + 6, y0 + 18), _FONT, 0.5, _DARK, 1, cv2.LINE_AA)


def _canvas(h: int, w: int) -> np.ndarray:
    return np.full((h, w, 3), 255, np.uint8)


def _band_slices(result: PoseNormalisation, count: int) -> list[int]:
    band = np.flatnonzero(result.sections.in_band)
    if len(band) <= count:
        return band.tolist()
    return band[np.linspace(0, len(band) - 1, count).round().astype(int)].tolist()


def ellipse_figure(points: np.ndarray, result: PoseNormalisation, *, count: int = 4,
                   panel_px: int = 300, max_points: int = 3000, columns: int | None = None) -> np.ndarray:
    """Fitted ellipses (red) over their slices' points (blue) for ``count`` slices of the band.

    Each panel is one slice in the finger frame's x-z plane (mm, equal aspect, the pad up),
    labelled with its position along the slicing axis and the ellipse's semi-axes; the cross
    marks the ellipse centre. Panels are laid out ``columns`` per row (default: one row).

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    fits = result.sections
    idx, q = fits.slice_coordinates(points)
    # slice-plane coordinates -> the finger frame's (x, z): pad up, as the sensor sees it
    rot = result.pose.rotation
    to_xz = fits.basis @ np.column_stack([rot[:, 0], rot[:, 2]])
    chosen = _band_slices(result, count)
    cols = max(1, min(columns or len(chosen), len(chosen)))
    rows = -(-len(chosen) // cols)
    img = _canvas(rows * (panel_px + 10), cols * (panel_px + 10) + 10)
    for k, i in enumerate(chosen):
        ell = fits.ellipses[i]
        qi = q[idx == i]
        if len(qi) > max_points:
            qi = qi[np.linspace(0, len(qi) - 1, max_points).astype(int)]
        qi = qi @ to_xz
        outline = ellipse_points(ell) @ to_xz
        centre = ell.centre @ to_xz
        lo = np.minimum(outline.min(axis=0), qi.min(axis=0)) - 1.0
        hi = np.maximum(outline.max(axis=0), qi.max(axis=0)) + 1.0
        box = (10 + (k % cols) * (panel_px + 10), 5 + (k // cols) * (panel_px + 10), panel_px, panel_px)
        panel = _Panel(img, box, (lo[0], hi[0]), (lo[1], hi[1]), equal=True)
        closed = np.vstack([outline, outline[:1]])
        panel.line(closed[:, 0], closed[:, 1], _RED, 1)
        panel.points(qi[:, 0], qi[:, 1], _BLUE, 2)
        c = panel.px(*centre)
        cv2.drawMarker(img, (int(c[0]), int(c[1])), _RED, cv2.MARKER_CROSS, 12, 2)
        panel.frame(f"t = {fits.mid[i]:.1f} mm: a {ell.major:.2f}, b {ell.minor:.2f} mm")
        x0, y0, w, h = panel.box
        cv2.putText(img, "pad +z up, +x right", (x0 + 6, y0 + h - 8), _FONT, 0.4, _GREY, 1, cv2.LINE_AA)
    return img


def axis_figure(result: PoseNormalisation, *, panel_px: int = 320) -> np.ndarray:
    """Ellipse centres and the fitted axis in two principal views (the finger frame's y-x and y-z).

    Centres of the band (filled; grey: rejected by the robust fit) and outside it (open), with
    their offsets from the axis magnified x10 so that a bend or a stray centre shows.

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    fits = result.sections
    pose = result.pose
    ok = np.all(np.isfinite(fits.centres), axis=1)
    local = pose.inverse().apply(fits.centres[ok])
    in_band = fits.in_band[ok]
    weight = fits.line_weights[ok]
    img = _canvas(2 * panel_px + 20, panel_px + 20)
    y = local[:, 1]
    ylim = (float(y.min()) - 1.0, float(y.max()) + 1.0)
    for k, (col, name) in enumerate(((0, "x"), (2, "z"))):
        off = 10.0 * local[:, col]
        span = max(2.0, float(np.abs(off).max()) * 1.2)
        panel = _Panel(img, (10, 10 + k * (panel_px + 5), panel_px, panel_px), (-span, span), ylim, equal=False)
        panel.line([0.0, 0.0], list(ylim), _GREEN, 2)
        for sel, colour, r in ((in_band & (weight > 0), _RED, 4), (in_band & (weight <= 0), _GREY, 4)):
            panel.points(off[sel], y[sel], colour, r)
        for j in np.flatnonzero(~in_band):
            c = panel.px(off[j], y[j])
            cv2.circle(img, (int(c[0]), int(c[1])), 4, _DARK, 1, cv2.LINE_AA)
        panel.frame(f"centres: {name} offset x10 (mm)")
        for tick in np.linspace(ylim[0], ylim[1], 5)[1:-1]:
            p = panel.px(-span, tick)
            cv2.putText(img, f"y {tick:.0f}", (int(p[0]) + 4, int(p[1]) + 4), _FONT, 0.35, _DARK, 1, cv2.LINE_AA)
    return img


def error_box_plots(figs, *, title: str = "pose errors", width: int = 900, height: int = 420,
                    cap_deg: float | None = None) -> np.ndarray:
    """Box plots of the roll, pitch and yaw errors (degrees) per finger kind.

    ``figs`` are objects with ``kind`` and ``truth_err`` (|roll|, |pitch|, |yaw|), e.g.
    :class:`station.evaluation.pose.FingerFigures`. Boxes span the quartiles with the median
    line; whiskers go to the 5th and 95th percentiles; points beyond are drawn. The y axis
    reaches the largest 95th percentile (or ``cap_deg``); larger values are drawn at the top.

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    kinds = sorted({f.kind for f in figs})
    img = _canvas(height, width)
    cv2.putText(img, title, (12, 20), _FONT, 0.6, _DARK, 1, cv2.LINE_AA)
    if not kinds:
        return img
    err = {kd: np.array([f.truth_err for f in figs if f.kind == kd]) for kd in kinds}
    top = cap_deg or max(0.1, max(float(np.percentile(e, 95)) for e in err.values()) * 1.15)
    left, right, bottom, up = 60, width - 20, height - 60, 52
    panel = _Panel(img, (left, up, right - left, bottom - up), (0.0, 1.0), (0.0, top), equal=False)
    for tick in np.linspace(0.0, top, 6):
        p = panel.px(0.0, tick)
        cv2.line(img, (left, int(p[1])), (right, int(p[1])), (230, 230, 230), 1)
        cv2.putText(img, f"{tick:.2g}", (8, int(p[1]) + 4), _FONT, 0.4, _DARK, 1, cv2.LINE_AA)
    cv2.putText(img, "error (deg)", (8, up - 12), _FONT, 0.4, _DARK, 1, cv2.LINE_AA)
    colours = (_RED, _BLUE, _GREEN)
    groups = len(kinds)
    for g, kd in enumerate(kinds):
        for a in range(3):
            vals = np.clip(err[kd][:, a], 0.0, top)
            x = (g + (a + 1) / 4.0) / groups
            half = 0.35 / (4.0 * groups)
            q1, med, q3 = np.percentile(vals, [25, 50, 75])
            lo, hi = np.percentile(vals, [5, 95])
            c = colours[a]
            p1, p3 = panel.px(x - half, q1), panel.px(x + half, q3)
            cv2.rectangle(img, (int(p1[0]), int(p3[1])), (int(p3[0]), int(p1[1])), c, 2)
            pm = panel.px([x - half, x + half], [med, med])
            cv2.line(img, tuple(map(int, pm[0])), tuple(map(int, pm[1])), c, 3)
            for a0, a1 in ((lo, q1), (q3, hi)):
                pw = panel.px([x, x], [a0, a1])
                cv2.line(img, tuple(map(int, pw[0])), tuple(map(int, pw[1])), c, 1)
            out = vals[(vals < lo) | (vals > hi)]
            panel.points(np.full(len(out), x), out, c, 2)
        label = f"{kd} (n={len(err[kd])})"
        pl = panel.px((g + 0.5) / groups, 0.0)
        cv2.putText(img, label, (int(pl[0]) - 40, bottom + 22), _FONT, 0.5, _DARK, 1, cv2.LINE_AA)
    for a, name in enumerate(("roll", "pitch", "yaw")):
        cv2.putText(img, name, (left + 10 + 80 * a, height - 12), _FONT, 0.5, colours[a], 2, cv2.LINE_AA)
    return img
