"""Minutia Cylinder-Code (Cappelli, Ferrara, Maltoni, IEEE TPAMI 32(12), 2010).

Cylinders of every minutia of a template and the local similarity matrix between two
templates' cylinders, both vectorised (the similarity is three matrix products).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from core.errors import InputError
from core.minutia import minutiae_to_array


@dataclass(frozen=True)
class MCCParams:
    """MCC parameters from Cappelli et al. (2010), Table 2; lengths in pixels at 500 ppi.

    Attributes
    ----------
    radius : R, cylinder radius (70 px). ns : NS, cells per side (16). nd : ND, direction
        sections (6). sigma_s : spatial Gaussian sigma (28/3 px). sigma_d : directional
        Gaussian sigma (2 pi / 9). mu_psi, tau_psi : sigmoid Psi (1/100, 400).
    omega : convex-hull enlargement (50 px). min_vc : minimum fraction of valid cells (0.75).
    min_m : minimum number of other minutiae in a cylinder (2). min_me : minimum fraction of
        matchable cells (0.6). delta_theta : largest direction difference of two comparable
        cylinders (pi / 2).
    """

    radius: float = 70.0
    ns: int = 16
    nd: int = 6
    sigma_s: float = 28.0 / 3.0
    sigma_d: float = 2.0 * np.pi / 9.0
    mu_psi: float = 0.01
    tau_psi: float = 400.0
    omega: float = 50.0
    min_vc: float = 0.75
    min_m: int = 2
    min_me: float = 0.6
    delta_theta: float = np.pi / 2


DEFAULT_MCC = MCCParams()


@dataclass
class MCCTemplate:
    """A minutiae template with its cylinders, ready for matching.

    Attributes
    ----------
    minutiae : (N, 5) float64 x, y (pixels, y down), direction (core.minutia convention), type,
        quality.
    xy : (N, 2) float64 in a y-up frame (x, -y) at 500 ppi; angle : (N,) direction (radians).
    valid : (N,) bool, cylinders that pass the validity rules.
    values : (V, NS*NS*ND) float64 cell values of the valid cylinders (0 at invalid cells).
    cell_valid : (V, NS*NS) float64 1 where a spatial cell is valid.
    sq_cells : (V, NS*NS) float64 sum over directions of the squared values of each cell.
    index : (V,) indices into ``minutiae`` of the valid cylinders.
    ppi : resolution the minutiae are in.
    """

    minutiae: np.ndarray
    xy: np.ndarray
    angle: np.ndarray
    valid: np.ndarray
    values: np.ndarray
    cell_valid: np.ndarray
    sq_cells: np.ndarray
    index: np.ndarray
    ppi: float

    def __len__(self) -> int:
        return len(self.index)


def _dphi(a, b):
    """Angle difference a - b wrapped to [-pi, pi)."""
    return np.mod(np.asarray(a) - np.asarray(b) + np.pi, 2 * np.pi) - np.pi


def psi(v, mu: float, tau: float):
    """The sigmoid Psi(v) = 1 / (1 + exp(-tau (v - mu))) of the paper (eq. 7)."""
    return 1.0 / (1.0 + np.exp(np.clip(-tau * (np.asarray(v, float) - mu), -60, 60)))


def cell_offsets(p: MCCParams = DEFAULT_MCC) -> np.ndarray:
    """Cell-centre offsets of an unrotated cylinder (eq. 2).

    Returns
    -------
    (NS*NS, 2) float64 offsets (pixels at 500 ppi, y up), row-major over (i, j).
    """
    ds = 2.0 * p.radius / p.ns
    c = (np.arange(1, p.ns + 1) - (p.ns + 1) / 2.0) * ds
    ii, jj = np.meshgrid(c, c, indexing="ij")
    return np.stack([ii.ravel(), jj.ravel()], axis=1)


def hull_distance(points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Distance of query points to the convex hull of ``points`` (0 inside).

    Parameters
    ----------
    points : (N, 2) float; query : (Q, 2) float.

    Returns
    -------
    (Q,) float64.
    """
    import cv2

    if len(points) == 0:
        return np.full(len(query), np.inf)
    if len(points) < 3:
        return np.min(np.linalg.norm(query[:, None] - points[None], axis=2), axis=1)
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    ax, ay = hull[:, 0], hull[:, 1]
    ex, ey = np.roll(ax, -1) - ax, np.roll(ay, -1) - ay                # edges (E,)
    qx = query[:, 0, None] - ax[None]                                  # (Q, E) from each vertex
    qy = query[:, 1, None] - ay[None]
    t = np.clip((qx * ex + qy * ey) / np.maximum(ex * ex + ey * ey, 1e-12), 0, 1)
    dx, dy = qx - t * ex, qy - t * ey
    seg = np.sqrt((dx * dx + dy * dy).min(axis=1))
    cross = ex * qy - ey * qx
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, seg)


def build_template(minutiae, ppi: float = 500.0, p: MCCParams = DEFAULT_MCC) -> MCCTemplate:
    """Cylinders of every minutia (eqs. 2-8), vectorised over minutiae, cells and neighbours.

    Parameters
    ----------
    minutiae : list of Minutia, or (N, 5) array (x, y, direction, type, quality).
    ppi : resolution of the minutia coordinates; they are scaled to 500 ppi first.
    p : MCCParams.

    Returns
    -------
    MCCTemplate.
    """
    arr = minutiae_to_array(minutiae) if not isinstance(minutiae, np.ndarray) else \
        np.asarray(minutiae, float).reshape(-1, 5)
    if not np.all(np.isfinite(arr)):
        raise InputError("minutiae with non-finite coordinates or directions")
    if not (np.isfinite(ppi) and ppi > 0):
        raise InputError(f"resolution must be positive, got {ppi}")
    n = len(arr)
    scale = 500.0 / ppi
    xy = np.stack([arr[:, 0], -arr[:, 1]], axis=1) * scale
    ang = np.mod(arr[:, 2], 2 * np.pi)
    ncell = p.ns * p.ns
    L = ncell * p.nd
    if n == 0:
        z = np.zeros((0, L))
        return MCCTemplate(arr, xy, ang, np.zeros(0, bool), z, np.zeros((0, ncell)),
                           np.zeros((0, ncell)), np.zeros(0, np.intp), ppi)
    off = cell_offsets(p)                                          # (C, 2)
    c, s = np.cos(ang), np.sin(ang)
    # rotate the layout by each minutia's direction (y-up frame), eq. 2
    cx = xy[:, 0, None] + c[:, None] * off[None, :, 0] - s[:, None] * off[None, :, 1]
    cy = xy[:, 1, None] + s[:, None] * off[None, :, 0] + c[:, None] * off[None, :, 1]
    centres = np.stack([cx, cy], axis=2)                           # (N, C, 2)
    in_circle = np.hypot(off[:, 0], off[:, 1]) <= p.radius         # (C,)
    hull_ok = (hull_distance(xy, centres.reshape(-1, 2)) <= p.omega).reshape(n, ncell)
    cell_ok = hull_ok & in_circle[None]
    dd = 2 * np.pi / p.nd
    phik = -np.pi + (np.arange(1, p.nd + 1) - 0.5) * dd            # (ND,)
    dtheta = _dphi(ang[:, None], ang[None, :])                     # (N, N) eq. 8 argument
    alpha = _dphi(phik[None, None, :], dtheta[:, :, None])         # (N, N, ND)
    k = p.sigma_d * np.sqrt(2)
    gd = 0.5 * (erf((alpha + dd / 2) / k) - erf((alpha - dd / 2) / k))
    values = np.empty((n, ncell, p.nd))
    # neighbour contributions in blocks of cylinders: (block, C cells, N neighbours) at a time
    block = max(1, 2_000_000 // (ncell * n))
    for s0 in range(0, n, block):
        sl = slice(s0, min(n, s0 + block))
        dx = cx[sl, :, None] - xy[None, None, :, 0]
        dy = cy[sl, :, None] - xy[None, None, :, 1]
        d2 = dx * dx + dy * dy
        near = d2 <= (3 * p.sigma_s) ** 2
        near &= ~np.eye(n, dtype=bool)[sl, None, :]
        gs = np.where(near, np.exp(-d2 / (2 * p.sigma_s ** 2)) / (p.sigma_s * np.sqrt(2 * np.pi)),
                      0.0)
        total = gs @ gd[sl]                                        # (B, C, ND) eq. 5-7 before Psi
        values[sl] = psi(total, p.mu_psi, p.tau_psi) * cell_ok[sl, :, None]
    # validity of whole cylinders
    neigh = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    count = (neigh <= p.radius + 3 * p.sigma_s).sum(axis=1) - 1
    frac = cell_ok.sum(axis=1) / in_circle.sum()
    valid = (frac >= p.min_vc) & (count >= p.min_m)
    idx = np.nonzero(valid)[0]
    vals = values[idx].reshape(len(idx), L)
    cv = cell_ok[idx].astype(np.float64)
    sq = (values[idx] ** 2).sum(axis=2)
    return MCCTemplate(arr, xy, ang, valid, vals, cv, sq, idx, ppi)


def dot_t(a: np.ndarray, b: np.ndarray, budget: int = 200_000) -> np.ndarray:
    """``a @ b.T`` summed over column blocks small enough for a single-threaded BLAS call.

    OpenBLAS runs a product on several threads once M*N*K exceeds 262144; for the matcher's
    small products the thread start-up and, on a busy machine, the spinning threads cost
    several times the arithmetic. Blocks of K keep every call under that size.

    Parameters
    ----------
    a : (M, K) float64; b : (N, K) float64.

    Returns
    -------
    (M, N) float64.
    """
    step = max(1, budget // max(a.shape[0] * b.shape[0], 1))
    out = a[:, :step] @ b[:, :step].T
    for s in range(step, a.shape[1], step):
        out += a[:, s:s + step] @ b[:, s:s + step].T
    return out


def local_similarity(a: MCCTemplate, b: MCCTemplate, p: MCCParams = DEFAULT_MCC) -> np.ndarray:
    """Local similarity of every pair of valid cylinders (eq. 9-10), as matrix products.

    Only the cells valid in both cylinders count; pairs whose directions differ by more than
    ``delta_theta`` or with fewer than ``min_me`` matchable cells get 0.

    Parameters
    ----------
    a, b : MCCTemplate.

    Returns
    -------
    (len(a), len(b)) float64 in [0, 1].
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    na2 = dot_t(a.sq_cells, b.cell_valid)                           # ||c_a|b||^2
    nb2 = dot_t(a.cell_valid, b.sq_cells)                           # ||c_b|a||^2
    ab = dot_t(a.values, b.values)                                  # <c_a, c_b> on common cells
    common = dot_t(a.cell_valid, b.cell_valid)                      # matchable spatial cells
    na, nb = np.sqrt(np.maximum(na2, 0)), np.sqrt(np.maximum(nb2, 0))
    diff = np.sqrt(np.maximum(na2 + nb2 - 2 * ab, 0))
    den = na + nb
    gamma = np.where(den > 0, 1.0 - diff / np.where(den > 0, den, 1), 0.0)
    in_circle = (np.hypot(*cell_offsets(p).T) <= p.radius).sum()
    ok = common >= p.min_me * in_circle
    ok &= np.abs(_dphi(a.angle[a.index][:, None], b.angle[b.index][None, :])) <= p.delta_theta
    return np.where(ok, gamma, 0.0)
