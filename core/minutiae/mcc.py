"""Minutia Cylinder-Code (Cappelli, Ferrara, Maltoni, IEEE TPAMI 32(12), 2010).

Cylinders of every minutia of a template (over the neighbour pairs that touch them: a sparse
product) and the local similarity matrix between two templates' cylinders (matrix products).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.special import erf, expit

from core.errors import InputError
from core.minutia import minutiae_to_array
from core.minutiae.blas_threads import single_threaded_blas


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

    Cells outside a cylinder's disc (centre farther than R) are never valid and hold 0, so the
    cylinders are kept over the NC cells of the disc only (``disc``); the properties
    ``values``, ``cell_valid`` and ``sq_cells`` give them in the paper's NS x NS layout.

    Attributes
    ----------
    minutiae : (N, 5) float64 x, y (pixels, y down), direction (core.minutia convention), type,
        quality.
    xy : (N, 2) float64 in a y-up frame (x, -y) at 500 ppi; angle : (N,) direction (radians).
    valid : (N,) bool, cylinders that pass the validity rules.
    disc_values : (V, NC*ND) float64 cell values of the valid cylinders on the disc cells
        (0 at invalid cells), cell-major.
    disc_valid : (V, NC) float64 1 where a disc cell is valid.
    disc_sq : (V, NC) float64 sum over directions of the squared values of each disc cell.
    index : (V,) indices into ``minutiae`` of the valid cylinders.
    ppi : resolution the minutiae are in.
    disc : (NC,) indices of the disc cells in the NS x NS layout (row-major).
    params : the MCCParams the cylinders were built with.

    The pairwise geometry of the minutiae (:meth:`geometry`) is computed on first use and kept.
    """

    minutiae: np.ndarray
    xy: np.ndarray
    angle: np.ndarray
    valid: np.ndarray
    disc_values: np.ndarray
    disc_valid: np.ndarray
    disc_sq: np.ndarray
    index: np.ndarray
    ppi: float
    disc: np.ndarray
    params: MCCParams = DEFAULT_MCC
    _geometry: "PairGeometry | None" = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.index)

    def partial(self) -> np.ndarray:
        """Positions (into ``index``) of the cylinders with at least one invalid disc cell."""
        return np.flatnonzero(self.disc_valid.min(axis=1, initial=1.0) < 1.0)

    def geometry(self) -> "PairGeometry":
        """Distances and angles between every two minutiae (computed once, then kept)."""
        if self._geometry is None:
            self._geometry = pair_geometry(self.xy, self.angle)
        return self._geometry

    def _full(self, on_disc: np.ndarray, per_cell: int) -> np.ndarray:
        v = len(self.index)
        out = np.zeros((v, self.params.ns * self.params.ns, per_cell))
        out[:, self.disc] = on_disc.reshape(v, len(self.disc), per_cell)
        return out.reshape(v, self.params.ns * self.params.ns * per_cell)

    @property
    def values(self) -> np.ndarray:
        """(V, NS*NS*ND) float64 cell values in the paper's layout (0 at invalid cells)."""
        return self._full(self.disc_values, self.params.nd)

    @property
    def cell_valid(self) -> np.ndarray:
        """(V, NS*NS) float64 1 where a spatial cell is valid."""
        return self._full(self.disc_valid, 1)

    @property
    def sq_cells(self) -> np.ndarray:
        """(V, NS*NS) float64 sum over directions of the squared values of each cell."""
        return self._full(self.disc_sq, 1)


@dataclass(frozen=True)
class PairGeometry:
    """What the pair compatibility rho (eq. 25) reads of two minutiae t, k of one template.

    Attributes
    ----------
    distance : (N, N) float64 |p_k - p_t| (pixels at 500 ppi).
    radial : (N, N) float64 theta_t minus the direction of p_k - p_t, wrapped to [-pi, pi).
    """

    distance: np.ndarray
    radial: np.ndarray


def pair_geometry(xy: np.ndarray, angle: np.ndarray) -> PairGeometry:
    """:class:`PairGeometry` of minutiae at ``xy`` (N, 2, y up) with directions ``angle`` (N,)."""
    d = xy[None, :, :] - xy[:, None, :]                               # t -> k
    return PairGeometry(np.hypot(d[..., 0], d[..., 1]),
                        _dphi(angle[:, None], np.arctan2(d[..., 1], d[..., 0])))


def _dphi(a, b):
    """Angle difference a - b wrapped to [-pi, pi)."""
    return np.mod(np.asarray(a) - np.asarray(b) + np.pi, 2 * np.pi) - np.pi


def abs_dphi(a, b):
    """|a - b| wrapped to [0, pi], for angles with |a - b| <= 2 pi (both in one 2 pi range).

    Equal to ``abs(_dphi(a, b))`` within rounding, without the modulo (a few cheap ufuncs).
    """
    return np.pi - np.abs(np.abs(np.subtract(a, b)) - np.pi)


def psi(v, mu: float, tau: float):
    """The sigmoid Psi(v) = 1 / (1 + exp(-tau (v - mu))) of the paper (eq. 7)."""
    return expit(tau * (np.asarray(v, float) - mu))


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


def disc_cells(p: MCCParams = DEFAULT_MCC) -> np.ndarray:
    """Indices (row-major in the NS x NS layout) of the cells whose centre lies within R."""
    return np.nonzero(np.hypot(*cell_offsets(p).T) <= p.radius)[0]


def _neighbours(xy: np.ndarray, p: MCCParams):
    """Which minutiae lie close enough to another's cylinder to touch one of its cells.

    Returns
    -------
    near : (N, N) bool, j within R + 3 sigma_s of i (j != i); dx, dy : (N, N) float64 p_j - p_i.
    """
    dx = xy[None, :, 0] - xy[:, None, 0]
    dy = xy[None, :, 1] - xy[:, None, 1]
    near = np.hypot(dx, dy) <= p.radius + 3 * p.sigma_s
    np.fill_diagonal(near, False)
    return near, dx, dy


def _spatial_contributions(u: np.ndarray, v: np.ndarray, disc: np.ndarray, p: MCCParams):
    """Spatial Gaussian weight (eq. 4) of each neighbour at the disc cells it reaches.

    A neighbour at (u, v) in a cylinder's frame reaches the cells whose centre lies within
    3 sigma_s of it: at most a W x W window of the layout (W = 8 for the paper's parameters),
    found from its position. The Gaussian of the distance is the product of the Gaussians along
    the two axes.

    Parameters
    ----------
    u, v : (P,) float64 neighbour positions in their cylinder's frame (pixels at 500 ppi).
    disc : (NC,) the disc cells (:func:`disc_cells`).

    Returns
    -------
    pair : (K,) int, ascending; slot : (K,) int position of the reached cell in ``disc``;
    weight : (K,) float64 the Gaussian of the distance (eq. 4), > 0.
    """
    ds = 2.0 * p.radius / p.ns
    half = (p.ns - 1) / 2.0
    reach = 3 * p.sigma_s
    w = int(np.floor(2 * reach / ds)) + 2
    steps = np.arange(w)
    kx = np.floor((u - reach) / ds + half).astype(np.intp)[:, None] + steps    # (P, W)
    ky = np.floor((v - reach) / ds + half).astype(np.intp)[:, None] + steps
    ex2 = (u[:, None] - (kx - half) * ds) ** 2
    ey2 = (v[:, None] - (ky - half) * ds) ** 2
    # slot of every layout cell in the disc (-1 outside it), padded by W on every side
    slots = np.full((p.ns + 2 * w, p.ns + 2 * w), -1, np.intp)
    slots[w:w + p.ns, w:w + p.ns].flat[disc] = np.arange(len(disc))
    kx = np.clip(kx + w, 0, p.ns + 2 * w - 1)
    ky = np.clip(ky + w, 0, p.ns + 2 * w - 1)
    slot = slots[kx[:, :, None], ky[:, None, :]]                                 # (P, W, W)
    pair, a, b = np.nonzero((ex2[:, :, None] + ey2[:, None, :] <= reach * reach) & (slot >= 0))
    k2 = 2 * p.sigma_s ** 2
    gx = np.exp(-ex2 / k2) / (p.sigma_s * np.sqrt(2 * np.pi))
    gy = np.exp(-ey2 / k2)
    return pair, slot[pair, a, b], gx[pair, a] * gy[pair, b]


def _directional_contributions(ang_i: np.ndarray, ang_j: np.ndarray, p: MCCParams) -> np.ndarray:
    """Directional weight (eq. 6) of each pair in each of the ND sections: (P, ND) float64."""
    dd = 2 * np.pi / p.nd
    phik = -np.pi + (np.arange(1, p.nd + 1) - 0.5) * dd
    alpha = _dphi(phik[None, :], _dphi(ang_i, ang_j)[:, None])
    k = p.sigma_d * np.sqrt(2)
    return 0.5 * (erf((alpha + dd / 2) / k) - erf((alpha - dd / 2) / k))


def _cells_near_hull(xy: np.ndarray, ang: np.ndarray, disc: np.ndarray,
                     p: MCCParams) -> np.ndarray:
    """Disc cells whose centre lies within omega of the minutiae's convex hull (eq. 3).

    A minutia at depth h inside the hull has a disc of radius h inside it, so every cell
    centre within omega + h of the minutia is near the hull; the exact distance is computed
    only for the other cells (most cylinders away from the hull have none).

    Returns
    -------
    (N, NC) bool.
    """
    off = cell_offsets(p)[disc]                                         # (NC, 2)
    depth = hull_depth(xy, xy)                                          # (N,)
    sure = np.hypot(off[:, 0], off[:, 1])[None, :] <= p.omega + depth[:, None] - 1e-9
    ok = sure.copy()
    m, k = np.nonzero(~sure)
    if m.size:
        c, s = np.cos(ang[m]), np.sin(ang[m])
        q = np.stack([xy[m, 0] + c * off[k, 0] - s * off[k, 1],
                      xy[m, 1] + s * off[k, 0] + c * off[k, 1]], axis=1)
        ok[m, k] = hull_distance(xy, q) <= p.omega
    return ok


def hull_depth(points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Distance of query points inside the convex hull of ``points`` to its boundary (0 outside).

    Parameters
    ----------
    points : (N, 2) float; query : (Q, 2) float.

    Returns
    -------
    (Q,) float64; 0 when there are fewer than three points or the hull is flat.
    """
    import cv2

    if len(points) < 3:
        return np.zeros(len(query))
    hull = cv2.convexHull(points.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    ex, ey = np.roll(hull[:, 0], -1) - hull[:, 0], np.roll(hull[:, 1], -1) - hull[:, 1]
    length = np.hypot(ex, ey)
    keep = length > 1e-9
    if keep.sum() < 3:
        return np.zeros(len(query))
    hull, ex, ey, length = hull[keep], ex[keep], ey[keep], length[keep]
    qx = query[:, 0, None] - hull[None, :, 0]
    qy = query[:, 1, None] - hull[None, :, 1]
    side = (ex * qy - ey * qx) / length                                 # (Q, E) signed distances
    orient = np.sign(np.sum(ex * np.roll(ey, -1) - ey * np.roll(ex, -1)))
    return np.maximum((orient * side).min(axis=1), 0.0)


def build_template(minutiae, ppi: float = 500.0, p: MCCParams = DEFAULT_MCC) -> MCCTemplate:
    """Cylinders of every minutia (eqs. 2-8), over the (cylinder, neighbour) pairs that touch.

    Each neighbour adds to the cells within 3 sigma_s of it only (a window of the cell grid);
    the sums over neighbours are one sparse product. The values equal the paper's dense
    formulation (every cell against every minutia) within rounding.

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
    disc = disc_cells(p)
    nc, ncell = len(disc), p.ns * p.ns
    if n == 0:
        return MCCTemplate(arr, xy, ang, np.zeros(0, bool), np.zeros((0, nc * p.nd)),
                           np.zeros((0, nc)), np.zeros((0, nc)), np.zeros(0, np.intp), ppi,
                           disc, p)
    near, dx, dy = _neighbours(xy, p)
    # validity first (cells inside the enlarged convex hull, eq. 3; enough neighbours): the
    # cells of invalid cylinders are never computed
    cell_ok = _cells_near_hull(xy, ang, disc, p)                        # (N, NC)
    valid = (cell_ok.sum(axis=1) / nc >= p.min_vc) & (near.sum(axis=1) >= p.min_m)
    idx = np.nonzero(valid)[0]
    i, j = np.nonzero(near[idx])                                        # i: position in idx
    c, s = np.cos(ang[idx[i]]), np.sin(ang[idx[i]])
    ddx, ddy = dx[idx[i], j], dy[idx[i], j]
    pair, slot, weight = _spatial_contributions(c * ddx + s * ddy, -s * ddx + c * ddy, disc, p)
    gd = _directional_contributions(ang[idx[i]], ang[j], p)            # (P, ND)
    # total[i, cell, k] = sum over neighbours of spatial x directional weight (eq. 5-7)
    starts = np.concatenate([[0], np.cumsum(np.bincount(pair, minlength=len(i)))])
    spread = sparse.csc_matrix((weight, i[pair] * nc + slot, starts),
                               shape=(len(idx) * nc, len(i)))            # (V*NC, P), by pair
    total = (spread @ gd).reshape(len(idx), nc, p.nd)
    ok = cell_ok[idx]
    values = psi(total, p.mu_psi, p.tau_psi) * ok[:, :, None]
    return MCCTemplate(arr, xy, ang, valid, values.reshape(len(idx), nc * p.nd),
                       ok.astype(np.float64), np.einsum("vck,vck->vc", values, values), idx,
                       ppi, disc, p)


def local_similarity(a: MCCTemplate, b: MCCTemplate, p: MCCParams = DEFAULT_MCC) -> np.ndarray:
    """Local similarity of every pair of valid cylinders (eq. 9-10), as matrix products.

    Only the cells valid in both cylinders count; pairs whose directions differ by more than
    ``delta_theta`` or with fewer than ``min_me`` matchable cells get 0. The four products run
    over the disc cells, on one BLAS thread (see :mod:`core.minutiae.blas_threads`).

    Parameters
    ----------
    a, b : MCCTemplate (built with the same parameters).

    Returns
    -------
    (len(a), len(b)) float64 in [0, 1].
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    # Most cylinders have every disc cell valid: with the invalid cells of the others (inv),
    # ||c_a|b||^2 = ||c_a||^2 - sq_a . inv_b, and the common cells are counted the same way.
    pa, pb = a.partial(), b.partial()
    inv_a, inv_b = 1.0 - a.disc_valid[pa], 1.0 - b.disc_valid[pb]
    sq_a, sq_b = a.disc_sq.sum(axis=1), b.disc_sq.sum(axis=1)
    n_a, n_b = a.disc_valid.sum(axis=1), b.disc_valid.sum(axis=1)
    with single_threaded_blas():
        ab = a.disc_values @ b.disc_values.T                        # <c_a, c_b> on common cells
        na2 = np.repeat(sq_a[:, None], len(b), axis=1)              # ||c_a|b||^2
        na2[:, pb] -= a.disc_sq @ inv_b.T
        nb2 = np.repeat(sq_b[None, :], len(a), axis=0)              # ||c_b|a||^2
        nb2[pa] -= inv_a @ b.disc_sq.T
        common = n_a[:, None] + n_b[None, :] - len(a.disc)          # matchable spatial cells
        common[np.ix_(pa, pb)] += inv_a @ inv_b.T
    # the gates first; the similarity is computed for the pairs that pass them only
    ok = common >= p.min_me * len(a.disc)
    ok &= abs_dphi(a.angle[a.index][:, None], b.angle[b.index][None, :]) <= p.delta_theta
    at = np.flatnonzero(ok)
    na2, nb2 = na2.ravel()[at], nb2.ravel()[at]
    den = np.sqrt(na2) + np.sqrt(nb2)
    diff = np.sqrt(np.maximum(na2 + nb2 - 2 * ab.ravel()[at], 0))
    gamma = np.zeros(ok.shape)
    gamma.ravel()[at] = np.where(den > 0, 1.0 - diff / np.where(den > 0, den, 1), 0.0)
    return gamma
