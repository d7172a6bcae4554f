"""Coarse alignment of a photo with the 3D finger without minutiae: their ridge-flow fields.

For photos with few reliable minutiae (blur, faint ridges, creases): the preprocessed photo's
orientation field is matched to the unwrapped 3D image's by a rotation search with FFT
cross-correlation over translations, giving a 2D similarity and pseudo 2D-3D pairs to start a
camera from (the dense ridge alignment then refines it).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft

from core.minutiae.orientation import orientation_field
from core.minutiae.photo import PreprocessedPhoto, normalise_contrast
from core.register.finger3d import Reference3D

#: Fields are compared at this fraction of the 500 ppi resolution (ridge flow is smooth).
FIELD_SCALE = 0.25


@dataclass(frozen=True)
class FlowAlignment:
    """A 2D similarity from the preprocessed photo to the unwrapped 3D image.

    Attributes
    ----------
    angle_rad : rotation (image angle, y down) of the photo onto the 3D image.
    scale : scale (the preprocessing normalised it to about 1).
    shift_px : (2,) translation (unwrapped pixels): ``q = s R(angle) p + shift``.
    score : normalised correlation of the two flow fields at the best alignment (0-1).
    second : the best score at a rotation more than 20 degrees away (how unique the peak is).
    """

    angle_rad: float
    scale: float
    shift_px: np.ndarray
    score: float
    second: float

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) preprocessed-photo pixels -> (N, 2) unwrapped pixels."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        rot = np.array([[c, -s], [s, c]]) * self.scale
        return np.asarray(xy, float) @ rot.T + self.shift_px


def flow_field(ridges: np.ndarray, mask: np.ndarray, period_px: float) -> np.ndarray:
    """The doubled-angle ridge-flow field ``coherence * exp(2i theta)`` (complex64), 0 outside
    ``mask``, reduced to :data:`FIELD_SCALE` (area average)."""
    theta, coh = orientation_field(ridges.astype(np.float32), 1.0, 1.2 * period_px)
    z = np.where(mask, coh * np.exp(2j * theta), 0).astype(np.complex64)
    h, w = mask.shape
    size = (max(1, int(round(w * FIELD_SCALE))), max(1, int(round(h * FIELD_SCALE))))
    re = cv2.resize(z.real.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    im = cv2.resize(z.imag.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    return (re + 1j * im).astype(np.complex64)


def _rotate_field(z: np.ndarray, angle: float, out_shape: tuple[int, int]) -> np.ndarray:
    """Rotate a doubled-angle field about its centre by ``angle`` (image angle) into a canvas
    of ``out_shape`` (centred), turning its values by ``2 angle``."""
    h, w = z.shape
    oh, ow = out_shape
    m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), -np.degrees(angle), 1.0)
    m[:, 2] += [(ow - w) / 2.0, (oh - h) / 2.0]
    re = cv2.warpAffine(z.real.astype(np.float32), m, (ow, oh), flags=cv2.INTER_LINEAR)
    im = cv2.warpAffine(z.imag.astype(np.float32), m, (ow, oh), flags=cv2.INTER_LINEAR)
    return (re + 1j * im) * np.exp(2j * angle)


def align_flow(pre: PreprocessedPhoto, reference: Reference3D, *,
               angles_deg: np.ndarray = np.arange(-60.0, 60.1, 3.0), min_overlap: float = 0.3) -> FlowAlignment | None:
    """Best 2D similarity between the photo's and the 3D image's ridge flow.

    For every rotation the photo's field is rotated (values too) and cross-correlated with the
    3D field over all translations at once (FFT); the score is the real part of the complex
    correlation over the overlap's energy, counted where the overlap holds at least
    ``min_overlap`` of the photo's field.

    Returns
    -------
    FlowAlignment, or None when the photo has no ridge flow.
    """
    if pre.image is None:
        return None
    img = pre.image
    ridges_p = normalise_contrast(255.0 - img.pixels.astype(np.float32), img.foreground, reference.period_px)
    zp = flow_field(ridges_p, img.foreground, reference.period_px)
    zu = flow_field(reference.ridges, reference.mask, reference.period_px)
    ep = float(np.sum(np.abs(zp) ** 2))
    if ep < 1e-6:
        return None
    side = int(np.ceil(np.hypot(*zp.shape)))
    ch, cw = side, side
    H, W = zu.shape[0] + ch, zu.shape[1] + cw
    fu = scipy.fft.fft2(zu, s=(H, W), workers=1)
    fu_e = scipy.fft.fft2(np.abs(zu) ** 2, s=(H, W), workers=1)
    best = (-np.inf, 0.0, np.zeros(2))
    per_angle = []
    for a in np.radians(angles_deg):
        zr = _rotate_field(zp, a, (ch, cw))
        fp = scipy.fft.fft2(zr, s=(H, W), workers=1)
        # corr[t] = sum_x zr(x) conj(zu(x + t)) ; energy of zu under the rotated photo's support
        corr = scipy.fft.ifft2(np.conj(fu) * fp, workers=1)
        support = (np.abs(zr) > 1e-3).astype(np.float32)
        energy = scipy.fft.ifft2(np.conj(fu_e) * scipy.fft.fft2(support, s=(H, W), workers=1), workers=1).real
        ep_r = float(np.sum(np.abs(zr) ** 2))
        score = np.conj(corr).real / np.sqrt(np.maximum(energy, 1e-6) * ep_r)
        cover = energy / max(float(np.max(energy)), 1e-6)
        score = np.where(cover >= min_overlap, score, -np.inf)
        k = int(np.argmax(score))
        per_angle.append(float(score.flat[k]))
        if score.flat[k] > best[0]:
            ty, tx = np.unravel_index(k, score.shape)
            best = (float(score.flat[k]), float(a), np.array([tx, ty], float))
    score, angle, t = best
    if not np.isfinite(score):
        return None
    # the shift is circular on the padded canvas: bring it into (-W/2, W/2]
    t = np.where(t > np.array([W, H]) / 2, t - np.array([W, H]), t)
    # field coordinates: the canvas point x' = R (p - c_p) + c_canvas lies on the 3D field at x' - t
    s = 1.0 / FIELD_SCALE
    c, si = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -si], [si, c]])
    hp, wp = zp.shape
    centre_p = np.array([wp / 2.0, hp / 2.0])
    canvas_centre = np.array([cw / 2.0, ch / 2.0])
    # field coords: zu position = canvas position - t ; canvas position = rot (p - centre_p) + canvas_centre
    shift_field = canvas_centre - t - rot @ centre_p
    angles = np.radians(angles_deg)
    far = np.abs(angles - angle) > np.radians(20)
    second = float(np.max(np.array(per_angle)[far])) if far.any() else 0.0
    # to full-resolution pixels (pixel centres: x_full = (x_field + 0.5) * s - 0.5)
    shift_full = rot @ np.full(2, 0.5 - 0.5 * s) + s * shift_field + 0.5 * s - 0.5
    return FlowAlignment(angle, 1.0, shift_full, score, second)


def pseudo_pairs(alignment: FlowAlignment, pre: PreprocessedPhoto, reference: Reference3D,
                 step_px: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """2D-3D pairs implied by a flow alignment: a grid over the photo's finger mapped into the
    unwrapped image and read from its position map. Returns (uv (K, 2) photo pixels, xyz (K, 3))."""
    mask = pre.image.foreground
    rr, cc = np.mgrid[step_px // 2:mask.shape[0]:step_px, step_px // 2:mask.shape[1]:step_px]
    rr, cc = rr.ravel(), cc.ravel()
    keep = mask[rr, cc]
    p = np.stack([cc[keep], rr[keep]], axis=1).astype(float)
    q = alignment.apply(p)
    h, w = reference.mask.shape
    qi = np.rint(q).astype(np.int64)
    inside = (qi[:, 0] >= 0) & (qi[:, 0] < w) & (qi[:, 1] >= 0) & (qi[:, 1] < h)
    qi, p = qi[inside], p[inside]
    ok = reference.mask[qi[:, 1], qi[:, 0]]
    xyz = reference.position_map[qi[ok, 1], qi[ok, 0]].astype(np.float64)
    return pre.to_photo(p[ok]), xyz

