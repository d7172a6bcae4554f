"""Orientation fields for phantom ridge patterns: singular points, Sherlock-Monro model, Poincare index.

Angles are radians counter-clockwise from +u as the (col=u, row=w) image is displayed (w down).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from core.errors import InputError

__all__ = [
    "smooth_random_field",
    "zero_pole_orientation",
    "orientation_field",
    "poincare_index_map",
    "find_singular_points",
]


def smooth_random_field(rng: np.random.Generator, u: np.ndarray, w: np.ndarray, *,
                        n_waves: int = 8, wavelength_mm: tuple[float, float] = (7.0, 22.0)) -> np.ndarray:
    """A smooth zero-mean random field of unit RMS: a sum of random plane waves.

    Parameters
    ----------
    rng : random generator (consumed: always draws ``4 * n_waves`` numbers).
    u, w : broadcastable arrays, coordinates in mm (a row of u and a column of w is fastest).
    n_waves : number of plane waves.
    wavelength_mm : (min, max) wavelength of the waves in mm.

    Returns
    -------
    field : float64 array of the broadcast shape, RMS about 1.
    """
    lam = rng.uniform(wavelength_mm[0], wavelength_mm[1], n_waves)
    ang = rng.uniform(0.0, np.pi, n_waves)
    phase = rng.uniform(0.0, 2.0 * np.pi, n_waves)
    amp = rng.normal(0.0, 1.0, n_waves)
    amp = amp / np.sqrt(np.sum(amp ** 2) / 2.0 + 1e-12)
    k = 2.0 * np.pi / lam
    u = np.asarray(u, float)
    w = np.asarray(w, float)
    c = amp * np.exp(1j * phase)
    if u.ndim == 2 and w.ndim == 2 and u.shape[0] == 1 and w.shape[1] == 1:
        # a grid: sum_i c_i e^{i kx_i u} e^{i kw_i w} is one (H, n) @ (n, W) product
        rows = np.exp(1j * np.outer(k * np.sin(ang), w[:, 0])).T            # (H, n)
        cols = c[:, None] * np.exp(1j * np.outer(k * np.cos(ang), u[0]))    # (n, W)
        return (rows @ cols).real
    out = np.zeros(np.broadcast(u, w).shape, complex)
    for i in range(n_waves):  # a handful of waves, each vectorised over the points
        out += c[i] * np.exp(1j * k[i] * (np.cos(ang[i]) * u + np.sin(ang[i]) * w))
    return out.real


def zero_pole_orientation(u: np.ndarray, w: np.ndarray, cores, deltas) -> np.ndarray:
    """Doubled orientation angle of the Sherlock-Monro zero-pole model (not wrapped).

    ``2 theta = sum arg(z - core) - sum arg(z - delta)`` with ``z = u - i w`` (so that angles are
    counter-clockwise as displayed). A core has Poincare index +1/2, a delta -1/2; far from the
    singular points with as many cores as deltas ridges become horizontal (across the finger).

    Parameters
    ----------
    u, w : arrays of one shape, coordinates in mm.
    cores, deltas : sequences of (u, w) in mm.

    Returns
    -------
    two_theta : float64 array of the shape of ``u``, radians (multi-valued branch, not wrapped).
    """
    z = np.asarray(u, float) - 1j * np.asarray(w, float)
    two_theta = np.zeros(z.shape)
    for cu, cw in cores:
        two_theta += np.angle(z - (cu - 1j * cw))
    for du, dw in deltas:
        two_theta -= np.angle(z - (du - 1j * dw))
    return two_theta


def orientation_field(u: np.ndarray, w: np.ndarray, *, cores, deltas, centre_mm: tuple[float, float],
                      arch_height: float, tip_curvature: float, perturbation: np.ndarray | None = None,
                      perturbation_rad: float = 0.0, half_width_mm: float = 8.0,
                      side_arcs: float = 0.0, side_level_mm: float | None = None,
                      shield_mm: float = 2.5) -> np.ndarray:
    """Ridge orientation of a phantom pattern: zero-pole model + arch bow + tip and side arcs + perturbation.

    The extra terms are continuous single-valued angles, so they do not change the Poincare
    index anywhere: the singular points remain exactly the model's cores and deltas.

    Parameters
    ----------
    u, w : arrays of one shape (mm).
    cores, deltas : sequences of (u, w) in mm.
    centre_mm : (u, w) of the pattern centre (the core, or the arch's summit).
    arch_height : dimensionless bow of the arch term (ridges bulge toward the tip around the centre).
    tip_curvature : slope (dimensionless) of the ridges at the sides near the fingertip: ridges there
        follow the tip's contour.
    perturbation : optional smooth field of the shape of ``u`` (RMS ~ 1), scaled by ``perturbation_rad``.
    half_width_mm : lateral scale of the arch and tip terms in mm.
    side_arcs : slope (dimensionless) of the marginal ridges at the sides of the pad above
        ``side_level_mm``: they follow the fingertip's contour down the sides (steep beside a
        loop or a whorl), and give way to the transverse ridges of the base below that level.
    side_level_mm : w (mm) of that transition, typically the deltas' level; default centre + 6 mm.
    shield_mm : the side-arc term fades within about this distance of each singular point, so
        the cores and deltas keep the zero-pole model's shape.

    Returns
    -------
    theta : float64 array, ridge orientation in [0, pi).
    """
    if len(cores) != len(deltas):
        raise InputError(f"a finger has as many cores as deltas here; got {len(cores)} and {len(deltas)}")
    uc, wc = centre_mm
    du = (np.asarray(u, float) - uc) / half_width_mm
    dw = (np.asarray(w, float) - wc)
    two_theta = zero_pole_orientation(u, w, cores, deltas)
    # arch bow: ridges w = w0 - h exp(-du^2/2), slope dy/dx (y up) = -h du exp(-du^2/2) / half_width
    bow = arch_height * np.exp(-0.5 * (dw / 6.0) ** 2)
    extra = np.arctan(-bow * du * np.exp(-0.5 * du ** 2))
    # fingertip arcs: above the centre ridges descend toward both sides (tip contour)
    tip = tip_curvature / (1.0 + np.exp(np.clip((dw + 6.0) / 3.0, -50.0, 50.0)))
    extra += np.arctan(-tip * np.tanh(du))
    if side_arcs:
        level = wc + 6.0 if side_level_mm is None else side_level_mm
        lift = 1.0 / (1.0 + np.exp(np.clip((np.asarray(w, float) - level) / 2.0, -50.0, 50.0)))
        shield = np.ones(np.broadcast(np.asarray(u, float), np.asarray(w, float)).shape)
        for su, sw in list(cores) + list(deltas):
            shield = shield * (1.0 - np.exp(-((np.asarray(u, float) - su) ** 2 + (np.asarray(w, float) - sw) ** 2)
                                            / (2.0 * shield_mm ** 2)))
        extra = extra + np.arctan(-side_arcs * lift * shield * np.tanh(du))
    if perturbation is not None and perturbation_rad:
        extra += perturbation_rad * perturbation
    return np.mod(0.5 * two_theta + extra, np.pi)


def poincare_index_map(orientation: np.ndarray, step: int = 4) -> np.ndarray:
    """Poincare index of an orientation field around each square of a sub-sampled grid.

    Parameters
    ----------
    orientation : (H, W) ridge orientation in radians (mod pi).
    step : sampling step in pixels; the index is taken around squares of side ``step``.

    Returns
    -------
    index : (H // step - 1, W // step - 1) float64, in units of turns: +0.5 core, -0.5 delta,
        0 elsewhere (approximately; round to halves).
    """
    th = np.asarray(orientation, float)[::step, ::step]
    if th.shape[0] < 2 or th.shape[1] < 2:
        raise InputError(f"orientation field too small for step {step}: {orientation.shape}")
    c = 2.0 * th  # doubled angle is a proper 2*pi-periodic angle
    # corners of each square in counter-clockwise order as displayed: (r+1,c) (r+1,c+1) (r,c+1) (r,c)
    a = c[1:, :-1]
    b = c[1:, 1:]
    d = c[:-1, 1:]
    e = c[:-1, :-1]

    def wrap(x):
        return np.mod(x + np.pi, 2.0 * np.pi) - np.pi

    total = wrap(b - a) + wrap(d - b) + wrap(e - d) + wrap(a - e)
    return total / (2.0 * np.pi) / 2.0


def find_singular_points(orientation: np.ndarray, step: int = 4) -> list[tuple[str, float, float]]:
    """Cores and deltas of an orientation field from its Poincare index.

    Returns
    -------
    points : list of (kind, col, row) with kind "core" or "delta" and col, row in pixels of
        ``orientation`` (centre of each cluster of non-zero index squares).
    """
    idx = np.round(poincare_index_map(orientation, step) * 2.0) / 2.0
    out: list[tuple[str, float, float]] = []
    for kind, val in (("core", 0.5), ("delta", -0.5)):
        lab, n = ndimage.label(idx == val, structure=np.ones((3, 3)))
        if n == 0:
            continue
        cms = ndimage.center_of_mass(np.ones_like(lab), lab, np.arange(1, n + 1))
        for r, c_ in cms:
            out.append((kind, (c_ + 0.5) * step, (r + 0.5) * step))
    return out
