"""SFinGe-style 2D ridge pattern of a phantom finger in the skin plane (u across, w along, in mm).

Orientation field with cores and deltas, period map, ridges grown by iterated Gabor filtering, true minutiae.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import cached_property

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from core.errors import InputError
from core.minutia import MinutiaType
from core.minutiae.detect import crossing_number
from core.phantom.orientation import orientation_field, smooth_random_field

__all__ = [
    "PatternClass",
    "CLASS_FREQUENCIES",
    "RidgeMinutiae",
    "RidgePattern",
    "draw_pattern_class",
    "generate_ridge_pattern",
    "extract_minutiae",
]


class PatternClass(str, Enum):
    """Henry classes of a ridge pattern; values are used in files."""

    ARCH = "arch"
    TENTED_ARCH = "tented-arch"
    LEFT_LOOP = "left-loop"
    RIGHT_LOOP = "right-loop"
    WHORL = "whorl"


#: Natural frequencies of the classes (as used by SFinGe, from NIST statistics).
CLASS_FREQUENCIES: dict[PatternClass, float] = {
    PatternClass.ARCH: 0.037,
    PatternClass.TENTED_ARCH: 0.029,
    PatternClass.LEFT_LOOP: 0.338,
    PatternClass.RIGHT_LOOP: 0.317,
    PatternClass.WHORL: 0.279,
}

_TILE = 96                # tile side (growth pixels) of the per-tile Gabor filtering
_N_ORI_BINS = 16          # orientation bins of the Gabor bank (interpolated between neighbours)
_N_ITER = 12              # Gabor growth iterations at minutia_density <= 2
_GROWTH_GAIN = 3.0        # amplification before clipping at each iteration
_SIGMA_PERIODS = 0.38     # Gabor envelope sigma in ridge periods at minutia_density = 1
_MARGIN_MM = 1.5          # growth domain extends this far beyond the output domain
_BORDER_MM = 0.6          # true minutiae closer than this to the domain border are dropped
_EXTRACT_PIXEL_MM = 0.05  # minutiae are extracted on a grid at least this fine
_SEEDS_PER_MM2 = 3.0      # density of random +-1 seeds in the initial image
_HEAL_SIGMA_PERIODS = 0.6  # Gabor sigma (periods) used to regrow the discs around spurious pairs
_HEAL_RADIUS_PERIODS = 0.6  # disc radius beyond half the pair's distance, in periods
_HEAL_ITER = 5            # regrowth iterations of those discs
_HEAL_ROUNDS = 1          # detect-and-heal rounds
_SIDE_ARCS = (0.8, 1.8)   # range of the side-arc slope of patterns with deltas
_SADDLE_PUSH = 0.3        # strength of the push away from the threshold at necks and gaps
_BLUR_PERIODS = 0.2       # Gaussian blur (sigma, in periods) of the grown binary-like pattern
_PROFILE_GAIN = 1.5       # ridges = 0.5 + 0.5 tanh(gain * r), r of unit local amplitude


@dataclass(frozen=True, eq=False)
class RidgeMinutiae:
    """True minutiae of a ridge pattern; arrays of length M.

    Attributes
    ----------
    u_mm, w_mm : (M,) float64 position in the skin plane, mm. The position is the ridge skeleton's
        end point (ending) or branch point (bifurcation), ISO/IEC 19794-2:2011 6.4.4/6.4.5.
    direction : (M,) float64 radians in [0, 2 pi), core.minutia convention in the (col=u, row=w)
        image: counter-clockwise from +u as displayed, unit vector (cos d, -sin d) in (u, w).
        Ending: along its ridge, pointing from the tip into the ridge body (the bisector of the
        valley fork, ISO/IEC 19794-2:2011 6.5.2). Bifurcation: along the valley between the two
        branches, pointing away from the stem (bisector of the branches, 6.5.3).
    type : (M,) int64 MinutiaType codes (1 ending, 2 bifurcation).
    """

    u_mm: np.ndarray
    w_mm: np.ndarray
    direction: np.ndarray
    type: np.ndarray

    def __len__(self) -> int:
        return int(self.u_mm.shape[0])


@dataclass(frozen=True, eq=False)
class RidgePattern:
    """A ridge pattern on a regular grid of the skin plane.

    Attributes
    ----------
    ridges : (H, W) float32 in [0, 1], smooth (about sinusoidal) ridge profile, 1 = ridge crest,
        0 = valley bottom. Column j is at u = origin_mm[0] + j * pixel_mm, row i at
        w = origin_mm[1] + i * pixel_mm (tip at the top).
    pixel_mm : grid pitch in mm.
    origin_mm : (u, w) of the centre of pixel [0, 0], mm.
    orientation : (H, W) float32 ridge orientation in [0, pi), radians counter-clockwise from +u
        as displayed (w down).
    period_mm : (H, W) float32 local ridge period, mm.
    pattern_class : the pattern's class.
    singular_points : tuple of (kind, u_mm, w_mm), kind "core" or "delta" (may lie outside the grid).
    minutiae : the true minutiae.
    """

    ridges: np.ndarray
    pixel_mm: float
    origin_mm: tuple[float, float]
    orientation: np.ndarray
    period_mm: np.ndarray
    pattern_class: PatternClass
    singular_points: tuple
    minutiae: RidgeMinutiae

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the grid."""
        return self.ridges.shape  # type: ignore[return-value]

    @property
    def u_range_mm(self) -> tuple[float, float]:
        """(first, last) pixel-centre u, mm."""
        return (self.origin_mm[0], self.origin_mm[0] + (self.ridges.shape[1] - 1) * self.pixel_mm)

    @property
    def w_range_mm(self) -> tuple[float, float]:
        """(first, last) pixel-centre w, mm."""
        return (self.origin_mm[1], self.origin_mm[1] + (self.ridges.shape[0] - 1) * self.pixel_mm)

    def _coords(self, u_mm, w_mm):
        u = np.asarray(u_mm, dtype=float)
        w = np.asarray(w_mm, dtype=float)
        try:
            u, w = np.broadcast_arrays(u, w)
        except ValueError as exc:
            raise InputError(f"u_mm and w_mm must broadcast together; got {u.shape} and {w.shape}") from exc
        col = (u - self.origin_mm[0]) / self.pixel_mm
        row = (w - self.origin_mm[1]) / self.pixel_mm
        h, wd = self.ridges.shape
        eps = 1e-6  # pixels: the last pixel centre computed in floating point is inside
        inside = (col >= -eps) & (col <= wd - 1 + eps) & (row >= -eps) & (row <= h - 1 + eps)  # NaN -> out
        return np.clip(col, 0, wd - 1), np.clip(row, 0, h - 1), inside

    @staticmethod
    def _bilinear(arr: np.ndarray, col: np.ndarray, row: np.ndarray, inside: np.ndarray, outside: float):
        c = np.where(inside, col, 0.0).ravel()
        r = np.where(inside, row, 0.0).ravel()
        vals = ndimage.map_coordinates(arr, [r, c], order=1, mode="nearest").reshape(col.shape)
        return np.where(inside, vals, outside)

    def sample(self, u_mm, w_mm) -> np.ndarray:
        """Bilinear ridge profile at skin-plane points.

        Parameters
        ----------
        u_mm, w_mm : arrays of any (broadcastable) shape, mm.

        Returns
        -------
        values : float64 array of the broadcast shape, in [0, 1]; 0.5 (mid-level) outside the grid.
        """
        col, row, inside = self._coords(u_mm, w_mm)
        return self._bilinear(self.ridges, col, row, inside, 0.5)

    @cached_property
    def _gradients(self) -> tuple[np.ndarray, np.ndarray]:
        gw, gu = np.gradient(self.ridges.astype(np.float64), self.pixel_mm)
        return gu.astype(np.float32), gw.astype(np.float32)

    def sample_gradient(self, u_mm, w_mm) -> tuple[np.ndarray, np.ndarray]:
        """Gradient of the ridge profile (central differences, sampled bilinearly).

        Parameters
        ----------
        u_mm, w_mm : arrays of any (broadcastable) shape, mm.

        Returns
        -------
        d_du, d_dw : float64 arrays of the broadcast shape, per mm; 0 outside the grid.
        """
        col, row, inside = self._coords(u_mm, w_mm)
        gu, gw = self._gradients
        return (self._bilinear(gu, col, row, inside, 0.0), self._bilinear(gw, col, row, inside, 0.0))


# ----------------------------------------------------------------------------------------------
# class, singular points, orientation and period maps


@dataclass(frozen=True)
class _Layout:
    pattern_class: PatternClass
    centre: tuple[float, float]
    cores: tuple
    deltas: tuple
    arch_height: float
    tip_curvature: float
    perturbation_rad: float
    period_noise_amp: float
    side_arcs: float
    side_level_mm: float


def draw_pattern_class(rng: np.random.Generator | int) -> PatternClass:
    """Draw a pattern class with its natural frequency (:data:`CLASS_FREQUENCIES`).

    Consumes exactly one uniform number of ``rng``.
    """
    gen = _as_rng(rng)
    classes = list(CLASS_FREQUENCIES)
    p = np.array([CLASS_FREQUENCIES[c] for c in classes])
    i = int(np.searchsorted(np.cumsum(p) / p.sum(), gen.random(), side="right"))
    return classes[min(i, len(classes) - 1)]


def _choose_layout(rng: np.random.Generator, pattern_class: PatternClass | None,
                   core_mm: tuple[float, float] | None, u_range, w_range) -> _Layout:
    drawn = draw_pattern_class(rng)  # always consumed, so the rest does not depend on the choice
    try:
        pattern_class = drawn if pattern_class is None else PatternClass(pattern_class)
    except ValueError as exc:
        raise InputError(f"unknown pattern class {pattern_class!r}; use one of "
                         f"{[c.value for c in PatternClass]}") from exc
    jitter = rng.normal(0.0, 0.5, 2)
    if core_mm is None:
        uc = 0.5 * (u_range[0] + u_range[1]) + jitter[0]
        wc = w_range[0] + 0.4 * (w_range[1] - w_range[0]) + jitter[1]
    else:
        uc, wc = float(core_mm[0]), float(core_mm[1])
    r = rng.uniform(0.0, 1.0, 6)
    cores: tuple = ()
    deltas: tuple = ()
    arch_height = 0.15 + 0.25 * r[0]
    if pattern_class == PatternClass.ARCH:
        arch_height = 0.9 + 0.8 * r[0]
    elif pattern_class == PatternClass.TENTED_ARCH:
        cores = ((uc, wc),)
        deltas = ((uc + 0.6 * (r[1] - 0.5), wc + 2.5 + 1.5 * r[2]),)
    elif pattern_class in (PatternClass.LEFT_LOOP, PatternClass.RIGHT_LOOP):
        # the loop opens away from its delta: a left loop (ridges enter and leave on the left of
        # the image) has its delta on the right (+u)
        side = 1.0 if pattern_class == PatternClass.LEFT_LOOP else -1.0
        cores = ((uc, wc),)
        deltas = ((uc + side * (4.0 + 3.0 * r[1]), wc + 4.5 + 3.0 * r[2]),)
    else:  # whorl: two cores close together, a delta on each side below
        a = np.pi * (0.25 + 0.5 * r[3])
        s = 0.4 + 1.2 * r[4] ** 2  # half the core separation: spirals (close) to plain whorls
        cores = ((uc + s * np.cos(a), wc - s * np.sin(a)), (uc - s * np.cos(a), wc + s * np.sin(a)))
        deltas = ((uc - 5.0 - 2.5 * r[1], wc + 5.0 + 2.5 * r[2]),
                  (uc + 5.0 + 2.5 * r[5], wc + 5.0 + 2.5 * r[2] + 1.5 * (r[1] - 0.5)))
    tip_curvature = 0.25 + 0.35 * rng.random()
    perturbation_rad = 0.12 + 0.10 * rng.random()
    side = rng.random()
    if deltas:
        side_arcs = _SIDE_ARCS[0] + (_SIDE_ARCS[1] - _SIDE_ARCS[0]) * side
        if pattern_class == PatternClass.TENTED_ARCH:
            side_arcs *= 0.5
        side_level = float(np.mean([d[1] for d in deltas])) - 0.5
    else:
        side_arcs = 0.3 * side
        side_level = wc + 4.0
    return _Layout(pattern_class, (uc, wc), cores, deltas, arch_height, tip_curvature,
                   perturbation_rad, 0.12, side_arcs, side_level)


def _orientation_on(layout: _Layout, u: np.ndarray, w: np.ndarray, fields_seed: int) -> np.ndarray:
    """(len(w), len(u)) ridge orientation on the grid of axes u (columns) and w (rows), mm."""
    u, w = np.asarray(u, float)[None, :], np.asarray(w, float)[:, None]
    pert = smooth_random_field(np.random.default_rng(fields_seed), u, w)
    theta = orientation_field(u, w, cores=layout.cores, deltas=layout.deltas, centre_mm=layout.centre,
                              arch_height=layout.arch_height, tip_curvature=layout.tip_curvature,
                              perturbation=pert, perturbation_rad=layout.perturbation_rad,
                              side_arcs=layout.side_arcs, side_level_mm=layout.side_level_mm)
    return np.ascontiguousarray(np.broadcast_to(theta, (w.shape[0], u.shape[1])))


def _period_on(layout: _Layout, u: np.ndarray, w: np.ndarray, fields_seed: int, period_range_mm,
               half_width_mm: float) -> np.ndarray:
    """(len(w), len(u)) local ridge period (mm) on the grid of axes u, w: larger toward the base
    and at the sides, plus smooth noise."""
    u, w = np.asarray(u, float)[None, :], np.asarray(w, float)[:, None]
    pmin, pmax = period_range_mm
    uc, wc = layout.centre
    noise = smooth_random_field(np.random.default_rng(fields_seed + 1), u, w, n_waves=6,
                                wavelength_mm=(8.0, 25.0))
    t = (0.38 + 0.18 * np.tanh((w - wc) / 8.0)
         + 0.28 * np.minimum(((u - uc) / half_width_mm) ** 2, 1.0)
         + layout.period_noise_amp * noise)
    t = 0.05 + 0.9 * np.clip(t, 0.0, 1.0)
    return np.ascontiguousarray(np.broadcast_to(pmin + (pmax - pmin) * t, (w.shape[0], u.shape[1])))


# ----------------------------------------------------------------------------------------------
# ridge growth


def _growth_parameters(minutia_density: float) -> tuple[float, int]:
    """Gabor envelope sigma (periods) and iteration count for a relative minutia density.

    A less selective (shorter) filter leaves more ridge endings and bifurcations where growth
    fronts meet; beyond the shortest usable filter, fewer iterations leave more of them.
    """
    sigma = float(np.clip(_SIGMA_PERIODS * minutia_density ** -0.4, 0.28, 0.75))
    excess = max(1.0, minutia_density / 2.0)
    n_iter = int(np.clip(round(_N_ITER / np.sqrt(excess)), 7, _N_ITER))
    return sigma, n_iter


def _gabor_bank(periods_px: tuple[float, float], sigma_periods: float) -> list[list[tuple[np.ndarray, ...]]]:
    """Separable complex Gabor kernels: bank[j][k] = (ax_re, ay_re, ax_im, ay_im), unit gain.

    Isotropic envelope, carrier perpendicular to the ridge orientation k * pi / N: the kernel
    ``g(x) g(y) cos(a x + b y)`` equals ``Re(gx e^{iax}) Re(gy e^{iby}) - Im(..) Im(..)``.
    """
    bank = []
    for p in periods_px:
        sigma = sigma_periods * p
        half = int(np.ceil(2.5 * sigma))
        x = np.arange(-half, half + 1, dtype=np.float64)
        g = np.exp(-0.5 * (x / sigma) ** 2)
        row = []
        for k in range(_N_ORI_BINS):
            th = k * np.pi / _N_ORI_BINS
            # ridge direction (cos th, -sin th) in (col, row); normal (sin th, cos th)
            a = 2.0 * np.pi * np.sin(th) / p
            b = 2.0 * np.pi * np.cos(th) / p
            axr, axi = g * np.cos(a * x), g * np.sin(a * x)
            ayr, ayi = g * np.cos(b * x), g * np.sin(b * x)
            kern = np.outer(ayr, axr) - np.outer(ayi, axi)
            carrier = np.cos(a * x[None, :] + b * x[:, None])
            # unit response to a matched unit sinusoid (the DC leak of this envelope is < 1 %)
            scale = 1.0 / np.sqrt(float(np.sum(kern * carrier)))
            row.append(tuple((v * scale).astype(np.float32) for v in (axr, ayr, axi, ayi)))
        bank.append(row)
    return bank


def _grow(seed_img: np.ndarray, theta: np.ndarray, t_period: np.ndarray, bank, n_iter: int,
          update: np.ndarray | None = None) -> np.ndarray:
    """Iterated oriented Gabor filtering (SFinGe): filter, amplify, clip to [-1, 1].

    Parameters
    ----------
    seed_img : (H, W) float32 initial image.
    theta : (H, W) ridge orientation in [0, pi).
    t_period : (H, W) in [0, 1], blend between the two period bins.
    bank : :func:`_gabor_bank` of the two period bins (short, long).
    n_iter : number of filter-and-clip iterations.
    update : optional (H, W) bool; only these pixels change (the others are boundary values).

    Returns
    -------
    img : (H, W) float32 in [-1, 1], the grown binary-like pattern (+1 on ridges).
    """
    h, w = theta.shape
    pos = theta * (_N_ORI_BINS / np.pi)
    k0 = np.floor(pos).astype(np.int64) % _N_ORI_BINS
    f = (pos - np.floor(pos)).astype(np.float32)
    k1 = (k0 + 1) % _N_ORI_BINS
    tp = t_period.astype(np.float32)
    sel = np.ones(theta.shape, bool) if update is None else np.asarray(update, bool)
    half = max(len(bank[j][0][0]) for j in range(2)) // 2
    # tiles: each holds a few orientation bins (orientation is smooth), so each bin's filters run
    # only on the tiles that use it (plus a margin of the kernel's half-width: exact results)
    jobs = []
    for r0 in range(0, h, _TILE):
        for c0 in range(0, w, _TILE):
            r1, c1 = min(h, r0 + _TILE), min(w, c0 + _TILE)
            tsel = sel[r0:r1, c0:c1]
            if not tsel.any():
                continue
            tk0, tk1, tf, ttp = k0[r0:r1, c0:c1], k1[r0:r1, c0:c1], f[r0:r1, c0:c1], tp[r0:r1, c0:c1]
            pr0, pr1, pc0, pc1 = max(0, r0 - half), min(h, r1 + half), max(0, c0 - half), min(w, c1 + half)
            bins = []
            for k in np.unique(np.concatenate([tk0[tsel], tk1[tsel]])):
                wk = np.where(tk0 == k, 1.0 - tf, 0.0) + np.where(tk1 == k, tf, 0.0)
                idx = np.flatnonzero((wk > 0) & tsel)
                bins.append((int(k), idx, wk.ravel()[idx].astype(np.float32), ttp.ravel()[idx]))
            jobs.append(((r0, r1, c0, c1), (pr0, pr1, pc0, pc1), np.flatnonzero(tsel), bins))
    img = np.array(seed_img, dtype=np.float32)
    new = img.copy()
    for _ in range(n_iter):
        for (r0, r1, c0, c1), (pr0, pr1, pc0, pc1), upd, bins in jobs:
            src = img[pr0:pr1, pc0:pc1]
            acc = np.zeros((r1 - r0) * (c1 - c0), np.float32)
            for k, idx, wk, tk in bins:
                resp = []
                for j in range(2):
                    axr, ayr, axi, ayi = bank[j][k]
                    r = (cv2.sepFilter2D(src, cv2.CV_32F, axr, ayr, borderType=cv2.BORDER_REFLECT)
                         - cv2.sepFilter2D(src, cv2.CV_32F, axi, ayi, borderType=cv2.BORDER_REFLECT))
                    resp.append(r[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0].ravel()[idx])
                acc[idx] += wk * (resp[0] + tk * (resp[1] - resp[0]))
            tile = new[r0:r1, c0:c1].reshape(-1).copy()
            tile[upd] = np.clip(_GROWTH_GAIN * acc[upd], -1.0, 1.0)
            new[r0:r1, c0:c1] = tile.reshape(r1 - r0, c1 - c0)
        img, new = new, img
        new[...] = img
    return img


def _heal(grown: np.ndarray, theta: np.ndarray, t_period: np.ndarray, periods_px: tuple[float, float],
          col: np.ndarray, row: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Regrow discs of a grown pattern from their surroundings (selective Gabor filter).

    Parameters
    ----------
    grown : (H, W) float32 grown pattern in [-1, 1] (not modified).
    theta, t_period : (H, W) orientation and period blend of the growth grid.
    periods_px : (short, long) periods, pixels of the growth grid.
    col, row, radius : (P,) disc centres and radii, pixels of the growth grid.

    Returns
    -------
    healed : (H, W) float32 copy of ``grown`` with each disc regrown.
    """
    bank = _gabor_bank(periods_px, _HEAL_SIGMA_PERIODS)
    half = max(len(bank[0][0][0]), len(bank[1][0][0])) // 2
    out = grown.copy()
    h, w = grown.shape
    for c, r, rad in zip(col, row, radius):  # one small crop per spurious pair
        m = int(np.ceil(rad)) + 2 * half + 1
        r0, r1 = max(0, int(r) - m), min(h, int(r) + m + 1)
        c0, c1 = max(0, int(c) - m), min(w, int(c) + m + 1)
        yy, xx = np.mgrid[r0:r1, c0:c1]
        disc = (xx - c) ** 2 + (yy - r) ** 2 <= rad ** 2
        crop = out[r0:r1, c0:c1].copy()
        crop[disc] = 0.0
        out[r0:r1, c0:c1] = _grow(crop, theta[r0:r1, c0:c1], t_period[r0:r1, c0:c1], bank,
                                  _HEAL_ITER, update=disc)
    return out


def _firm_saddles(r: np.ndarray, period_px: float, push: float) -> np.ndarray:
    """Push the ridge field away from 0 at its saddles (thin necks and gaps), keeping its sign.

    ``r * (1 + push * s / sqrt(r^2 + 0.1^2))`` with ``s`` a smooth indicator of places where both
    ``r`` and its gradient are small. The factor is positive and smooth, so the ridge/valley
    topology ({r > 0}) is unchanged, but a neck or a gap no longer sits at the threshold.

    Parameters
    ----------
    r : (H, W) float32 ridge field of about unit amplitude.
    period_px : mean ridge period, pixels.
    push : strength (0 = no change).
    """
    gy, gx = np.gradient(r)
    grad = np.hypot(gx, gy) * period_px / (2.0 * np.pi)  # about 1 at a sinusoid's zero crossing
    weak = np.exp(-(r / 0.3) ** 2 - (grad / 0.35) ** 2).astype(np.float32)
    s = np.clip(2.0 * cv2.GaussianBlur(weak, (0, 0), period_px / 8.0), 0.0, 1.0)
    return (r * (1.0 + push * s / np.sqrt(r * r + 0.01))).astype(np.float32)


def _spurious_pairs(col, row, direction, typ, *, per) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of minutiae that are artefacts of a clean pattern rather than two real minutiae.

    A pair closer than half a period (any types), or closer than 0.9 period and involving a
    bifurcation (spur, bridge, small lake) or two endings with opposite directions (a break or a
    dot), all distances in units of the local period.

    Returns
    -------
    pairs : (P, 2) int64 indices of the spurious pairs.
    dist : (P,) float64 their distance, pixels.
    """
    if col.size < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    pairs = cKDTree(np.stack([col, row], axis=1)).query_pairs(r=0.9 * float(np.max(per)),
                                                               output_type="ndarray")
    if pairs.size == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.hypot(col[i] - col[j], row[i] - row[j])
    pij = 0.5 * (per[i] + per[j])
    close = d < 0.5 * pij
    with_bif = (typ[i] == MinutiaType.BIFURCATION) | (typ[j] == MinutiaType.BIFURCATION)
    dd = np.abs(np.mod(direction[i] - direction[j] + np.pi, 2 * np.pi) - np.pi)
    brk = (typ[i] == MinutiaType.ENDING) & (typ[j] == MinutiaType.ENDING) & (dd > 2.0)
    bad = close | ((d < 0.9 * pij) & (with_bif | brk))
    return pairs[bad].astype(np.int64), d[bad]


def _normalise_amplitude(resp: np.ndarray, period_px: float) -> np.ndarray:
    """Divide a band-limited ridge response by its local RMS amplitude (about unit sinusoid)."""
    sig = max(1.0, period_px)
    ms = cv2.GaussianBlur(resp * resp, (0, 0), sig, borderType=cv2.BORDER_REFLECT)
    return resp / np.sqrt(2.0 * ms + 1e-6)


# ----------------------------------------------------------------------------------------------
# minutiae


def extract_minutiae(binary: np.ndarray, orientation: np.ndarray, period_px: np.ndarray, *,
                     border_px: float, thinning: int = cv2.ximgproc.THINNING_ZHANGSUEN,
                     clean: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Minutiae of a binary ridge image: thinning, crossing number, removal of spurious ones.

    Parameters
    ----------
    binary : (H, W) bool, True on ridges.
    orientation : (H, W) ridge orientation in [0, pi) (core.minutia angle convention).
    period_px : (H, W) local ridge period in pixels.
    border_px : minutiae closer than this to the image border are dropped.
    thinning : cv2.ximgproc thinning type.
    clean : drop pairs closer than half a period, and spurs, bridges and breaks shorter than
        0.9 period (both minutiae of each such pair).

    Returns
    -------
    col, row : (M,) float64 pixel coordinates.
    direction : (M,) float64 radians in [0, 2 pi), convention of :class:`RidgeMinutiae`.
    type : (M,) int64 MinutiaType codes.
    """
    b = np.ascontiguousarray(binary, dtype=np.uint8) * 255
    skel = (cv2.ximgproc.thinning(b, thinningType=thinning) > 0)
    cn = crossing_number(skel)  # the extractor's own (core.minutiae.detect): one definition
    h, w = skel.shape
    cols, rows, types = [], [], []
    for code, val in ((MinutiaType.ENDING, 1), (MinutiaType.BIFURCATION, 3)):
        lab, n = ndimage.label(cn == val, structure=np.ones((3, 3)))
        if n == 0:
            continue
        rr, cc = np.nonzero(lab)  # centroid of each cluster of candidate pixels
        ll = lab[rr, cc]
        cnt = np.bincount(ll, minlength=n + 1)[1:]
        rows.append(np.bincount(ll, weights=rr, minlength=n + 1)[1:] / cnt)
        cols.append(np.bincount(ll, weights=cc, minlength=n + 1)[1:] / cnt)
        types.append(np.full(n, int(code), np.int64))
    if not cols:
        z = np.zeros(0)
        return z, z, z, np.zeros(0, np.int64)
    col = np.concatenate(cols)
    row = np.concatenate(rows)
    typ = np.concatenate(types)
    keep = (col >= border_px) & (col <= w - 1 - border_px) & (row >= border_px) & (row <= h - 1 - border_px)
    col, row, typ = col[keep], row[keep], typ[keep]
    ri = np.clip(np.round(row).astype(np.int64), 0, h - 1)
    ci = np.clip(np.round(col).astype(np.int64), 0, w - 1)
    th = orientation[ri, ci].astype(np.float64)
    per = period_px[ri, ci].astype(np.float64)
    # direction sign: skeleton pixels within 0.6 period lie mostly on the ridge body (ending) or
    # on the two branches (bifurcation); their mean offset along the ridge axis gives the sign
    rad = int(np.ceil(0.6 * float(np.max(per)) if per.size else 1))
    dy, dx = np.mgrid[-rad:rad + 1, -rad:rad + 1]
    spad = np.pad(skel, rad)
    patches = spad[ri[:, None, None] + rad + dy[None], ci[:, None, None] + rad + dx[None]]
    disc = (dx ** 2 + dy ** 2)[None] <= (0.6 * per[:, None, None]) ** 2
    disc &= (dx ** 2 + dy ** 2)[None] >= 4
    m = patches & disc
    ax = np.cos(th)[:, None, None]
    ay = -np.sin(th)[:, None, None]
    s = np.sum(m * (dx[None] * ax + dy[None] * ay), axis=(1, 2))
    direction = np.mod(np.where(s >= 0, th, th + np.pi), 2.0 * np.pi)
    if clean:
        pairs, _ = _spurious_pairs(col, row, direction, typ, per=per)
        drop = np.zeros(col.size, bool)
        drop[pairs.ravel()] = True
        col, row, typ, direction = col[~drop], row[~drop], typ[~drop], direction[~drop]
    return col, row, direction, typ


# ----------------------------------------------------------------------------------------------
# the generator


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"rng must be a numpy Generator or an int seed, got {type(rng).__name__}")


def _check_range(name: str, r, *, allow_equal: bool = False) -> tuple[float, float]:
    try:
        a, b = float(r[0]), float(r[1])
    except (TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{name} must be a (min, max) pair of numbers, got {r!r}") from exc
    if not (np.isfinite(a) and np.isfinite(b) and (b > a or (allow_equal and b == a))):
        raise InputError(f"{name} must be finite with min {'<=' if allow_equal else '<'} max, got {r!r}")
    return a, b


def generate_ridge_pattern(rng: np.random.Generator | int, *, u_range_mm: tuple[float, float],
                           w_range_mm: tuple[float, float], core_mm: tuple[float, float] | None = None,
                           pattern_class: PatternClass | None = None,
                           period_range_mm: tuple[float, float] = (0.42, 0.52), pixel_mm: float = 0.05,
                           minutia_density: float = 1.0) -> RidgePattern:
    """Generate a phantom ridge pattern with its true minutiae, deterministic by seed.

    1. Orientation: Sherlock-Monro zero-pole model of the class's cores and deltas (placed
       relative to ``core_mm``), plus single-valued terms (arch bow, fingertip arcs, marginal
       side arcs above the deltas, a smooth random perturbation) that leave the Poincare index
       unchanged. Period: a smooth map inside ``period_range_mm``, larger toward the base and at
       the sides.
    2. Ridges are grown SFinGe-style (Cappelli et al.): random +-1 seeds are filtered
       iteratively by a bank of Gabor filters (16 orientations interpolated, two periods
       blended per pixel) tuned to the local orientation and period, amplified and clipped
       after each pass. The growth runs on an internal grid of pitch ``period_range_mm[0] / 6``
       (independent of ``pixel_mm``) extending 1.5 mm beyond the domain.
    3. Breaks, dots, short spurs, bridges and small lakes (pairs of minutiae closer than about
       a period) are healed by regrowing a disc around them with a more selective filter; thin
       necks and gaps are pushed away from the threshold without changing the topology.
    4. The grown binary-like pattern is blurred (sigma 0.2 period), normalised to unit local
       amplitude, resampled (bicubic) to the output grid and mapped through
       ``0.5 + 0.5 tanh(1.5 r)``: a smooth, nearly sinusoidal profile (over 90 % of its energy
       in the fundamental band, about 1 % at the third harmonic), strictly inside (0, 1).
    5. True minutiae: :func:`extract_minutiae` of ``ridges > 0.5`` (on a grid of at most
       0.05 mm), not within 0.6 mm of the border.

    Parameters
    ----------
    rng : numpy Generator or int seed.
    u_range_mm : (min, max) across the finger, mm (column axis; pixel centres from min in steps of
        ``pixel_mm``, ``round((max - min) / pixel_mm)`` columns).
    w_range_mm : (min, max) along the finger from the tip, mm (row axis).
    core_mm : (u, w) of the (upper) core, or of the arch's summit; default: the middle of the u
        range and 40 % of the w range from the tip, jittered by 0.5 mm.
    pattern_class : class, or None to draw it with :data:`CLASS_FREQUENCIES`.
    period_range_mm : (min, max) ridge period, mm (min == max gives a constant period).
    pixel_mm : output grid pitch, mm (at most half the shortest period).
    minutia_density : relative minutia density, > 0; 1 gives about 0.2-0.35 minutiae per mm^2
        (0.25-0.29 over a whole 34 x 44 mm skin domain); 2 gives about 0.45, 4 about 0.5 and it
        saturates near 0.55; 0.5 gives about 0.21, 0.25 about 0.17 (the floor). Less selective
        Gabor filters and more seeds leave more minutiae, and beyond 2 also fewer iterations.

    Returns
    -------
    RidgePattern

    Raises
    ------
    InputError
        On malformed ranges, a non-positive pixel size or density, or a grid too small or too large.
    """
    gen = _as_rng(rng)
    u0, u1 = _check_range("u_range_mm", u_range_mm)
    w0, w1 = _check_range("w_range_mm", w_range_mm)
    pmin, pmax = _check_range("period_range_mm", period_range_mm, allow_equal=True)
    if pmin <= 0:
        raise InputError(f"period_range_mm must be positive, got {period_range_mm!r}")
    if not (np.isfinite(pixel_mm) and pixel_mm > 0):
        raise InputError(f"pixel_mm must be a positive number, got {pixel_mm!r}")
    if not (np.isfinite(minutia_density) and minutia_density > 0):
        raise InputError(f"minutia_density must be a positive number, got {minutia_density!r}")
    if pixel_mm > 0.5 * pmin:
        raise InputError(f"pixel_mm={pixel_mm} cannot resolve ridges of period {pmin} mm (need <= {0.5 * pmin})")
    width = int(round((u1 - u0) / pixel_mm))
    height = int(round((w1 - w0) / pixel_mm))
    if width < 8 or height < 8:
        raise InputError(f"the domain is only {width} x {height} pixels; make it larger or pixel_mm smaller")
    if width * height > 40_000_000:
        raise InputError(f"the domain is {width} x {height} pixels, too large")

    layout = _choose_layout(gen, pattern_class, core_mm, (u0, u1), (w0, w1))
    fields_seed = int(gen.integers(0, 2 ** 31 - 1))
    half_width = max(4.0, 0.5 * (u1 - u0))

    # growth grid
    g = pmin / 6.0
    gu0, gw0 = u0 - _MARGIN_MM, w0 - _MARGIN_MM
    # (from the ranges only, so that the pattern does not depend on pixel_mm)
    gw_n = int(np.ceil((u1 + _MARGIN_MM - gu0) / g)) + 1
    gh_n = int(np.ceil((w1 + _MARGIN_MM - gw0) / g)) + 1
    gu = gu0 + g * np.arange(gw_n)
    gwv = gw0 + g * np.arange(gh_n)
    theta_g = _orientation_on(layout, gu, gwv, fields_seed)
    per_g = _period_on(layout, gu, gwv, fields_seed, (pmin, pmax), half_width)
    t_g = (per_g - pmin) / (pmax - pmin) if pmax > pmin else np.zeros_like(per_g)

    area_mm2 = (gu[-1] - gu[0]) * (gwv[-1] - gwv[0])
    n_seeds = max(1, int(round(_SEEDS_PER_MM2 * minutia_density * area_mm2)))
    seed_img = np.zeros((gh_n, gw_n), np.float32)
    sr = gen.integers(0, gh_n, n_seeds)
    sc = gen.integers(0, gw_n, n_seeds)
    seed_img[sr, sc] = gen.choice(np.array([-1.0, 1.0], np.float32), n_seeds)
    sigma_periods, n_iter = _growth_parameters(minutia_density)
    bank = _gabor_bank((pmin / g, pmax / g), sigma_periods)
    grown = _grow(seed_img, theta_g, t_g, bank, n_iter)

    # output grid, and the grid the true minutiae are extracted on (at most 0.05 mm)
    cols = u0 + pixel_mm * np.arange(width)
    rows = w0 + pixel_mm * np.arange(height)
    U, W = np.meshgrid(cols, rows)
    orientation = _orientation_on(layout, cols, rows, fields_seed).astype(np.float32)
    orientation[orientation >= np.float32(np.pi)] = 0.0  # float32 rounding of values just below pi
    period = _period_on(layout, cols, rows, fields_seed, (pmin, pmax), half_width).astype(np.float32)
    if pixel_mm <= _EXTRACT_PIXEL_MM * 1.0001:
        ex_px, EU, EW, ex_ori, ex_per = pixel_mm, U, W, orientation, period / pixel_mm
    else:
        ex_px = _EXTRACT_PIXEL_MM
        ecols = u0 + ex_px * np.arange(int(np.floor((width - 1) * pixel_mm / ex_px)) + 1)
        erows = w0 + ex_px * np.arange(int(np.floor((height - 1) * pixel_mm / ex_px)) + 1)
        EU, EW = np.meshgrid(ecols, erows)
        ex_ori = _orientation_on(layout, ecols, erows, fields_seed)
        ex_per = _period_on(layout, ecols, erows, fields_seed, (pmin, pmax), half_width) / ex_px

    def resample(field: np.ndarray, UU: np.ndarray, WW: np.ndarray) -> np.ndarray:
        return cv2.remap(field, ((UU - gu0) / g).astype(np.float32), ((WW - gw0) / g).astype(np.float32),
                         interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)

    def profile(grown_img: np.ndarray) -> np.ndarray:
        smooth = cv2.GaussianBlur(grown_img, (0, 0), _BLUR_PERIODS * pmin / g)
        r = _normalise_amplitude(smooth, 0.5 * (pmin + pmax) / g).astype(np.float32)
        if _SADDLE_PUSH:
            r = _firm_saddles(r, 0.5 * (pmin + pmax) / g, _SADDLE_PUSH)
        return r

    border_px = _BORDER_MM / ex_px
    r_g = profile(grown)
    for _ in range(_HEAL_ROUNDS):
        raw = extract_minutiae(resample(r_g, EU, EW) > 0, ex_ori, ex_per, border_px=0.5 * border_px,
                               clean=False)
        if raw[0].size < 2:
            break
        pairs, dist = _spurious_pairs(*raw, per=ex_per[np.round(raw[1]).astype(int), np.round(raw[0]).astype(int)])
        if pairs.shape[0] == 0:
            break
        # heal breaks, dots, spurs, bridges and small lakes: regrow a disc around each pair from
        # its surroundings with a more selective filter, which continues the ridges through it
        centre_u = u0 + ex_px * 0.5 * (raw[0][pairs[:, 0]] + raw[0][pairs[:, 1]])
        centre_w = w0 + ex_px * 0.5 * (raw[1][pairs[:, 0]] + raw[1][pairs[:, 1]])
        radius = 0.5 * dist * ex_px / g + _HEAL_RADIUS_PERIODS * pmax / g
        grown = _heal(grown, theta_g, t_g, (pmin / g, pmax / g), (centre_u - gu0) / g,
                      (centre_w - gw0) / g, radius)
        r_g = profile(grown)
    r_ex = resample(r_g, EU, EW)
    r_out = r_ex if ex_px == pixel_mm else resample(r_g, U, W)
    ridges = (0.5 + 0.5 * np.tanh(_PROFILE_GAIN * r_out)).astype(np.float32)
    mc, mr, md, mt = extract_minutiae(r_ex > 0, ex_ori, ex_per, border_px=border_px)
    minutiae = RidgeMinutiae(u_mm=u0 + ex_px * mc, w_mm=w0 + ex_px * mr,
                             direction=md.astype(np.float64), type=mt.astype(np.int64))
    sps = tuple([("core", float(a), float(b)) for a, b in layout.cores]
                + [("delta", float(a), float(b)) for a, b in layout.deltas])
    return RidgePattern(ridges=ridges, pixel_mm=float(pixel_mm), origin_mm=(u0, w0),
                        orientation=orientation, period_mm=period, pattern_class=layout.pattern_class,
                        singular_points=sps, minutiae=minutiae)
