"""Nonparametric unwrapping by local arc-length integration (paper: "Nonparametric Unwrapping", Alg. 2).

Gradients of z(x, y), unfolding centre, u and v by arc length (eqs. u_int, v_int), inverse remap.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import PipelineError
from core.image import FingerImage, ImageModality
from core.visualize import Visualisation

# Choices the paper leaves open (also in docs/pipeline/unwrap.md):
# - z is smoothed (Gaussian, smooth_mm, inside the mask only) before differentiation so that the
#   arc length follows the finger's shape and not its ridges (ridge relief would add ~2 % of
#   spurious length); less smoothing across a nearby mask border keeps the flanks' slope;
# - the unfolding centre is the minimum of the gradient magnitude smoothed at centre_smooth_mm
#   inside the mask eroded by centre_margin_mm;
# - u is measured along image rows (x to the right) and v along image columns (downward), both in
#   millimetres and expressed in pixels of the same pitch, so the unwrapped image keeps the ppi;
# - the inverse map is built by two batched 1D inversions (u is strictly increasing along each
#   row, v along each output column), not by an iterative solve; a pixel whose source
#   neighbourhood leaves the mask is left out (no smearing across the border or into holes).

DEFAULT_SMOOTH_MM = 0.2
DEFAULT_CENTRE_SMOOTH_MM = 1.0
DEFAULT_CENTRE_MARGIN_MM = 1.0


@dataclass
class Unwrapping:
    """The unwrapped image and the maps between it and the visualisation.

    Attributes
    ----------
    image : FingerImage, modality UNWRAPPED_3D, same ppi as the visualisation, with mask,
        position_map (H', W', 3) mm and normal_map, NaN outside the mask.
    source_col, source_row : (H', W') float32, for each unwrapped pixel the fractional pixel of
        the visualisation it comes from; NaN outside the mask.
    u_mm, v_mm : (H, W) float64, arc-length coordinates (eqs. u_int, v_int) of each visualisation
        pixel, mm from the unfolding centre; NaN outside the mask.
    centre : (2,) int, (col, row) of the unfolding centre in the visualisation.
    offset_px : (2,) float, output pixel = ``(u_mm / pitch + centre_col + offset_px[0],
        v_mm / pitch + centre_row + offset_px[1])`` (eq. map_unwrap plus a shift into the frame).
    pitch_mm : float.
    """

    image: FingerImage
    source_col: np.ndarray
    source_row: np.ndarray
    u_mm: np.ndarray
    v_mm: np.ndarray
    centre: np.ndarray
    offset_px: np.ndarray
    pitch_mm: float

    def forward(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        """Map (M,) visualisation pixel coordinates to (M, 2) unwrapped (col, row), bilinearly."""
        from core.visualize import _bilinear

        u = _bilinear(np.nan_to_num(self.u_mm), np.asarray(col, float), np.asarray(row, float))
        v = _bilinear(np.nan_to_num(self.v_mm), np.asarray(col, float), np.asarray(row, float))
        return np.stack([u / self.pitch_mm + self.centre[0] + self.offset_px[0],
                         v / self.pitch_mm + self.centre[1] + self.offset_px[1]], axis=1)


def _smooth_in_mask(z_map: np.ndarray, mask: np.ndarray, sx_px: float, sy_px: float) -> np.ndarray:
    """Separable Gaussian normalised convolution of z over the mask (sigma in pixels per axis,
    0 = no smoothing along that axis); NaN-free output, 0 outside the mask."""
    m = mask & np.isfinite(z_map)
    # float32 is enough for the smoothing: z is taken relative to its mean inside the mask
    zref = float(np.mean(z_map[m])) if m.any() else 0.0
    z = np.where(m, z_map - zref, 0.0).astype(np.float32)
    w = m.astype(np.float32)

    def kern(s):
        if s <= 0:
            return np.ones((1, 1))
        r = max(1, int(np.ceil(3 * s)))
        x = np.arange(-r, r + 1)
        k = np.exp(-0.5 * (x / s) ** 2)
        return (k / k.sum())[:, None].astype(np.float32)

    kx, ky = kern(sx_px), kern(sy_px)
    zs = cv2.sepFilter2D(z, -1, kx, ky, borderType=cv2.BORDER_CONSTANT)
    ws = cv2.sepFilter2D(w, -1, kx, ky, borderType=cv2.BORDER_CONSTANT)
    return np.where(m, zs.astype(np.float64) / np.maximum(ws, 1e-6) + zref, 0.0)


def _axis_border_distance(mask: np.ndarray, axis: int) -> np.ndarray:
    """Distance (pixels) from each pixel to the nearest non-mask pixel along one image axis."""
    m = mask if axis == 1 else mask.T
    h, w = m.shape
    col = np.arange(w)[None, :].repeat(h, 0)
    padded_left = np.where(~m, col, -1)
    left = np.maximum.accumulate(padded_left, axis=1)
    padded_right = np.where(~m, col, w)
    right = np.minimum.accumulate(padded_right[:, ::-1], axis=1)[:, ::-1]
    d = np.minimum(col - left, right - col).astype(np.float64)
    return d if axis == 1 else d.T


def border_aware_gradients(z_map: np.ndarray, mask: np.ndarray, pitch_mm: float,
                           smooth_mm: float = DEFAULT_SMOOTH_MM, levels: int = 3):
    """Eq. (grad) on the smoothed depth map, with less smoothing across a nearby mask border.

    Smoothing inside the mask is one-sided at the border, which flattens the steep flanks of a
    finger and shortens their arc length. ``g_x`` is therefore computed from z smoothed by
    ``smooth_mm`` along y and by ``smooth_mm / 2^k`` along x (k = 0 .. levels-1), each pixel
    taking the largest x-scale whose 3-sigma support fits inside the mask along its row; ``g_y``
    likewise with the axes swapped. Ridge relief, which the smoothing removes, adds little
    arc length where the slope is steep, so the smaller scales near the border cost little.

    Parameters
    ----------
    z_map : (H, W) float, mm, NaN outside the mask.
    mask : (H, W) bool.
    pitch_mm : pixel size, mm.
    smooth_mm : the full smoothing scale (Gaussian sigma, mm).

    Returns
    -------
    g_x, g_y : (H, W) float64, dimensionless; extended outside the mask by the nearest value.
    """
    from scipy.ndimage import distance_transform_edt

    s0 = smooth_mm / pitch_mm
    out = []
    for axis in (1, 0):                      # 1: g_x along rows, 0: g_y along columns
        dist = _axis_border_distance(mask, axis)
        g = np.zeros(mask.shape)
        assigned = np.zeros(mask.shape, bool)
        for k in range(levels):
            s = s0 / 2 ** k
            sx, sy = (s, s0) if axis == 1 else (s0, s)
            z = _smooth_in_mask(z_map, mask, sx, sy)
            d = np.gradient(z, pitch_mm, axis=axis)
            take = ~assigned & ((dist >= 3.0 * s) | (k == levels - 1))
            g[take] = d[take]
            assigned |= take
        out.append(g)
    gx, gy = out
    # one-sided differences at the border read the 0 outside the mask: take them from inside
    inner = mask.copy()
    inner[:, 1:-1] &= mask[:, :-2] & mask[:, 2:]
    inner[1:-1, :] &= mask[:-2, :] & mask[2:, :]
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    if inner.any():
        _, (iy, ix) = distance_transform_edt(~inner, return_indices=True)
        gx, gy = gx[iy, ix], gy[iy, ix]
    return gx, gy


def unfolding_centre(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, pitch_mm: float,
                     smooth_mm: float = DEFAULT_CENTRE_SMOOTH_MM,
                     margin_mm: float = DEFAULT_CENTRE_MARGIN_MM) -> np.ndarray:
    """The unfolding centre ``(c_x, c_y)``: the pixel of smallest (smoothed) gradient magnitude
    inside the mask (Alg. 2, line 1), away from the mask border by ``margin_mm`` when possible.

    Returns
    -------
    (2,) int64, (col, row).
    """
    mag = np.hypot(gx, gy).astype(np.float32)
    if smooth_mm > 0:
        # the smoothed magnitude is smooth: compute it at a quarter of the resolution
        f = 4 if min(mask.shape) >= 16 else 1
        hs, ws = -(-mask.shape[0] // f), -(-mask.shape[1] // f)
        pad = ((0, hs * f - mask.shape[0]), (0, ws * f - mask.shape[1]))
        mm = np.pad(mask, pad).reshape(hs, f, ws, f).mean(axis=(1, 3)).astype(np.float32)
        ms = np.pad(np.where(mask, mag, 0), pad).reshape(hs, f, ws, f).mean(axis=(1, 3)).astype(np.float32)
        sigma = smooth_mm / pitch_mm / f
        wgt = cv2.GaussianBlur(mm, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        small = cv2.GaussianBlur(ms, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT) / np.maximum(wgt, 1e-12)
        mag = cv2.resize(small, (ws * f, hs * f), interpolation=cv2.INTER_LINEAR)
        mag = mag[:mask.shape[0], :mask.shape[1]]
    inner = mask
    r = int(round(margin_mm / pitch_mm))
    if r > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        eroded = cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        if eroded.any():
            inner = eroded
    idx = int(np.argmin(np.where(inner, mag, np.inf)))
    row, col = np.unravel_index(idx, mask.shape)
    return np.array([col, row], dtype=np.int64)


def arc_length_coordinates(gx: np.ndarray, gy: np.ndarray, centre: np.ndarray,
                           pitch_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (u_int) and (v_int): cumulative arc length from the centre along rows and columns.

    ``u(x, y) = integral_{c_x}^{x} sqrt(1 + g_x^2) dxi`` (trapezoid rule, per row) and
    ``v(x, y) = integral_{c_y}^{y} sqrt(1 + g_y^2) deta`` (per column), in mm.

    Parameters
    ----------
    gx, gy : (H, W) float64, dimensionless gradients.
    centre : (2,) (col, row).
    pitch_mm : pixel size, mm.

    Returns
    -------
    u, v : (H, W) float64, mm; both strictly increasing (by at least one pitch per pixel) along
    their integration direction.
    """
    cx, cy = int(centre[0]), int(centre[1])
    sx = np.sqrt(1.0 + gx * gx)
    sy = np.sqrt(1.0 + gy * gy)
    h, w = gx.shape
    cu = np.zeros((h, w))
    cu[:, 1:] = np.cumsum(0.5 * (sx[:, 1:] + sx[:, :-1]), axis=1)
    cv_ = np.zeros((h, w))
    cv_[1:, :] = np.cumsum(0.5 * (sy[1:, :] + sy[:-1, :]), axis=0)
    u = (cu - cu[:, cx:cx + 1]) * pitch_mm
    v = (cv_ - cv_[cy:cy + 1, :]) * pitch_mm
    return u, v


def _invert_rows(f: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Batched inverse of strictly increasing rows: for each row i of ``f`` (R, L) and each
    target t (T,), the fractional index j with ``f[i, j] = t`` (linear), NaN outside the row's range.

    Vectorised with one ``searchsorted`` over all rows (each row is offset so that the
    concatenation is increasing).

    Returns
    -------
    (R, T) float64.
    """
    r, length = f.shape
    lo = min(float(f[:, 0].min()), float(targets.min()))
    hi = max(float(f[:, -1].max()), float(targets.max()))
    span = (hi - lo) + 10.0
    offs = np.arange(r, dtype=np.float64)[:, None] * span
    g = (f - lo + offs).ravel()
    q = (targets[None, :] - lo + offs).ravel()
    pos = np.searchsorted(g, q, side="right")
    row_start = (np.arange(r) * length).repeat(len(targets))
    j = pos - row_start
    ok = (j >= 1) & (j <= length - 1)
    jj = np.clip(j, 1, length - 1)
    a = g[row_start + jj - 1]
    b = g[row_start + jj]
    frac = (q - a) / np.maximum(b - a, 1e-12)
    out = jj - 1 + frac
    # exact hit on the last sample counts as inside
    last = (j == length) & (q == g[row_start + length - 1])
    out = np.where(last, length - 1.0, out)
    ok |= last
    return np.where(ok, out, np.nan).reshape(r, len(targets))


def _interp_rows(values: np.ndarray, frac_index: np.ndarray) -> np.ndarray:
    """Linear interpolation of each row of ``values`` (R, L) at fractional indices (R, T)."""
    r, length = values.shape
    fi = np.nan_to_num(frac_index, nan=0.0)
    j0 = np.clip(np.floor(fi).astype(np.int64), 0, length - 2)
    t = fi - j0
    base = (np.arange(r) * length)[:, None]
    flat = values.ravel()
    out = flat[base + j0] * (1 - t) + flat[base + j0 + 1] * t
    return np.where(np.isfinite(frac_index), out, np.nan)


def unwrap(vis: Visualisation, *, smooth_mm: float = DEFAULT_SMOOTH_MM,
           centre_smooth_mm: float = DEFAULT_CENTRE_SMOOTH_MM,
           centre_margin_mm: float = DEFAULT_CENTRE_MARGIN_MM, margin_px: int = 4) -> Unwrapping:
    """Nonparametric unwrapping of a visualisation (Alg. 2; eqs. grad, u_int, v_int, map_unwrap).

    Parameters
    ----------
    vis : Visualisation (from :func:`core.visualize.visualize`).
    smooth_mm : smoothing of z before the gradients (mm).
    centre_smooth_mm, centre_margin_mm : see :func:`unfolding_centre`.
    margin_px : empty border around the unwrapped finger (pixels).

    Returns
    -------
    Unwrapping, whose image has the visualisation's ppi.

    Raises
    ------
    PipelineError
        The visualisation has an empty mask or is too small to unwrap.
    """
    mask = vis.mask
    pitch = vis.pitch_mm
    if mask is None or mask.sum() < 4 or min(mask.shape) < 3:
        raise PipelineError("the visualisation has no finger area to unwrap (empty mask)")
    gx, gy = border_aware_gradients(vis.z_map, mask, pitch, smooth_mm)
    centre = unfolding_centre(gx, gy, mask, pitch, centre_smooth_mm, centre_margin_mm)
    u, v = arc_length_coordinates(gx, gy, centre, pitch)
    # output coordinates (eq. map_unwrap), in pixels
    ucol = u / pitch + centre[0]
    vrow = v / pitch + centre[1]
    off = np.array([margin_px - ucol[mask].min(), margin_px - vrow[mask].min()])
    ucol += off[0]
    vrow += off[1]
    wo = int(np.ceil(ucol[mask].max())) + margin_px + 1
    ho = int(np.ceil(vrow[mask].max())) + margin_px + 1
    if wo * ho > 6e7:
        raise PipelineError(f"the unwrapped image would be {wo} x {ho} pixels: the depth map has "
                            "implausible slopes (check the cloud's units and noise)")
    h, w = mask.shape
    # pass 1: per source row, the source column reaching each output column
    xs = np.arange(wo, dtype=np.float64)
    col_of = _invert_rows(ucol, xs)                        # (h, wo)
    v_at = _interp_rows(vrow, col_of)                      # (h, wo): output row reached
    # pass 2: per output column, the source row reaching each output row
    vt = v_at.T.copy()                                      # (wo, h)
    finite = np.isfinite(vt)
    below = -(h + 10.0)
    # make rows strictly increasing over their finite span (monotone in practice; enforce it)
    vt_f = np.maximum.accumulate(np.where(finite, vt, below), axis=1)
    vt_f = vt_f + np.arange(h)[None, :] * 1e-7
    ys = np.arange(ho, dtype=np.float64)
    row_of = _invert_rows(vt_f, ys)                        # (wo, ho): fractional source row
    col_src = _interp_rows(col_of.T.copy(), row_of)        # (wo, ho): fractional source column
    # the two samples bracketing a fractional row must both be finite
    r0 = np.clip(np.floor(np.nan_to_num(row_of, nan=0)).astype(np.int64), 0, h - 2)
    rows_idx = np.arange(wo)[:, None]
    ok = np.isfinite(row_of) & finite[rows_idx, r0] & finite[rows_idx, r0 + 1]
    map_x = np.where(ok, col_src, -10.0).T.astype(np.float32)   # (ho, wo)
    map_y = np.where(ok, row_of, -10.0).T.astype(np.float32)
    img = vis.image
    pixels = cv2.remap(img.pixels, map_x, map_y, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mfrac = cv2.remap(mask.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    pos = cv2.remap(np.nan_to_num(img.position_map, nan=0.0), map_x, map_y, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    nrm = cv2.remap(np.nan_to_num(img.normal_map, nan=0.0), map_x, map_y, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out_mask = mfrac >= 0.999
    pixels = np.where(out_mask, pixels, 0).astype(np.uint8)
    pos[~out_mask] = np.nan
    nlen = np.sqrt(nrm[:, :, 0] ** 2 + nrm[:, :, 1] ** 2 + nrm[:, :, 2] ** 2)
    nrm = nrm / np.maximum(nlen, 1e-12)[:, :, None]
    nrm[~out_mask] = np.nan
    out = FingerImage(pixels, ppi=img.ppi, modality=ImageModality.UNWRAPPED_3D, mask=out_mask,
                      position_map=pos, normal_map=nrm)
    scol = np.where(out_mask, map_x, np.nan).astype(np.float32)
    srow = np.where(out_mask, map_y, np.nan).astype(np.float32)
    u_out = np.where(mask, u, np.nan)
    v_out = np.where(mask, v, np.nan)
    return Unwrapping(out, scol, srow, u_out, v_out, centre, off, pitch)
