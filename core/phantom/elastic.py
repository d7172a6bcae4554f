"""A second, independent contact model: the pad as an elastic membrane pressed onto the platen.

Normal contact on a Pasternak foundation (active set), in-plane plane-stress elasticity with the
flattening eigenstrain, incremental loading with friction-limited slip; scipy.sparse solves.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import sparse
from scipy.ndimage import distance_transform_edt
from scipy.sparse.linalg import splu, spsolve

from core.errors import InputError

__all__ = ["ElasticParams", "ElasticPress", "press", "DEFAULT_ELASTIC"]

# Assumptions (also in docs/phantom.md, "The elastic contact model"):
# - Normal direction: the soft tissue is a Pasternak foundation: k w - T lap(w) = p, with w the
#   compression of the tissue, p >= 0 the contact pressure, and the unilateral constraint that
#   the pressed skin does not pass the platen (w >= penetration, equality where p > 0). The
#   membrane tension T (length sqrt(T/k)) spreads the load, so the contact region is smaller and
#   rounder than the set of points within the pressing depth (the arc-length model's region).
# - In the platen plane: the skin is a plane-stress elastic sheet; laying a curved piece of skin
#   z = h(x, y) flat asks for the strain eps0 = 1/2 grad h grad h^T (its lengths), which a doubly
#   curved pad cannot have everywhere: the sheet takes the least-energy compromise. The pulp
#   squeezed by w also swells sideways (isotropic strain ``swelling * w``), more at each step.
# - Friction: skin sticks where it lands (Coulomb, coefficient folded into ``friction``); the
#   load grows in steps; a newly touching node lands where the sheet puts it and sticks there; a
#   stuck node whose tangential force exceeds the friction limit (proportional to its contact
#   pressure, Hertz-like sqrt profile from the boundary) slips until the force equals the limit.
# - Units: lengths mm, stiffness relative to the sheet's (E = 1); only ratios matter.


@dataclass(frozen=True)
class ElasticParams:
    """Parameters of the elastic contact model.

    Attributes
    ----------
    tension_length_mm : sqrt(T / k) of the Pasternak foundation (how far the membrane spreads
        the load), mm.
    depth_gain : pressing depth relative to the arc-length model's at the same pressure (the
        membrane shrinks the region; this keeps contact areas comparable).
    poisson : Poisson's ratio of the skin sheet (plane stress).
    stick_length_mm : the stuck skin's tangential spring is E / stick_length^2 per unit area.
    friction : friction limit at full pressure relative to the sheet's stiffness, 1/mm (the
        tangential force a node can take is ``friction * E * area * q``, q the pressure 0-1).
    swelling : lateral swelling of compressed tissue, strain per mm of compression (the pad
        squeezed by w spreads sideways by ``swelling * w`` in every direction: Poisson effect of
        the pulp under the skin); it grows with the load and drives the slip.
    steps : load steps (the depth grows in equal steps).
    slip_iterations : return-mapping passes per step.
    """

    tension_length_mm: float = 1.2
    depth_gain: float = 1.35
    poisson: float = 0.45
    stick_length_mm: float = 0.5
    friction: float = 0.05
    swelling: float = 0.02
    steps: int = 4
    slip_iterations: int = 2

    def __post_init__(self) -> None:
        if not (self.tension_length_mm > 0 and self.depth_gain > 0 and 0 <= self.poisson < 0.5
                and self.stick_length_mm > 0 and self.friction >= 0 and self.steps >= 1
                and self.slip_iterations >= 0):
            raise InputError("elastic contact parameters out of range (see ElasticParams)")


DEFAULT_ELASTIC = ElasticParams()


@dataclass(frozen=True, eq=False)
class ElasticPress:
    """The solution of one press, on the solver's grid (``cell_mm``; row 0 at the top).

    Attributes
    ----------
    gap : (H, W) float64, penetration minus compression (0 in contact, < 0 outside), mm; NaN
        off the surface.
    pressure : (H, W) float64, Hertz-like pressure profile in [0, 1] (0 outside contact).
    ux, uy : (H, W) float64, in-plane displacement of the skin (x right, y up), mm; extended
        outside the contact by the nearest contact value.
    contact : (H, W) bool contact region.
    slipping : (H, W) bool, contact nodes that slipped at the last step.
    cell_mm : grid pitch, mm.
    """

    gap: np.ndarray
    pressure: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    contact: np.ndarray
    slipping: np.ndarray
    cell_mm: float

    @property
    def area_mm2(self) -> float:
        return float(self.contact.sum() * self.cell_mm ** 2)


def _laplacian(valid: np.ndarray, cell: float) -> sparse.csr_matrix:
    """5-point graph Laplacian (positive semidefinite) over ``valid`` nodes; a neighbour outside
    ``valid`` is a fixed zero (the far field)."""
    h, w = valid.shape
    ids = np.full((h, w), -1, np.int64)
    n = int(valid.sum())
    ids[valid] = np.arange(n)
    rows, cols, vals = [], [], []
    diag = np.zeros(n)
    rr, cc = np.nonzero(valid)
    me = ids[rr, cc]
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        r2, c2 = rr + dr, cc + dc
        diag += 1.0                                   # every neighbour counts, inside or not
        inb = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        inb[inb] &= valid[r2[inb], c2[inb]]
        rows.append(me[inb])
        cols.append(ids[r2[inb], c2[inb]])
        vals.append(-np.ones(int(inb.sum())))
    rows.append(me)
    cols.append(me)
    vals.append(diag)
    return sparse.csr_matrix((np.concatenate(vals) / cell ** 2,
                              (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def normal_contact(pen: np.ndarray, valid: np.ndarray, cell: float, length_mm: float,
                   max_iter: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Unilateral contact of a Pasternak foundation: ``(I + l^2 L) w = p``, ``w >= pen``,
    ``p >= 0``, ``p (w - pen) = 0`` (k = 1), by the active-set method.

    Parameters
    ----------
    pen : (H, W) penetration of the undeformed surface past the platen, mm (> 0 would pass it).
    valid : (H, W) bool nodes of the surface near the platen.
    cell : grid pitch, mm; length_mm : sqrt(T / k), mm.

    Returns
    -------
    w : (H, W) compression (0 off ``valid``), contact : (H, W) bool.
    """
    a = sparse.identity(int(valid.sum()), format="csr") + length_mm ** 2 * _laplacian(valid, cell)
    pv = pen[valid]
    c = pv > 0
    w = np.zeros_like(pv)
    for _ in range(max_iter):     # active-set iterations (a handful)
        f = ~c
        w = np.where(c, pv, 0.0)
        if f.any() and c.any():
            w[f] = spsolve(a[f][:, f].tocsc(), -(a[f][:, c] @ pv[c]))
        p = a @ w
        new = (c & (p >= 0)) | (f & (w < pv - 1e-12))
        if np.array_equal(new, c):
            break
        c = new
    w_full = np.zeros(pen.shape)
    w_full[valid] = w
    contact = np.zeros(pen.shape, bool)
    contact[valid] = c
    return w_full, contact


def _largest(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4)
    if n <= 2:
        return mask
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


class _Sheet:
    """Plane-stress constant-strain triangles on the grid nodes of a region (x right, y up)."""

    def __init__(self, nodes: np.ndarray, cell: float, poisson: float, hx: np.ndarray,
                 hy: np.ndarray, swell: np.ndarray) -> None:
        h, w = nodes.shape
        self.ids = np.full((h, w), -1, np.int64)
        self.n = int(nodes.sum())
        self.ids[nodes] = np.arange(self.n)
        ids = self.ids
        a, b = ids[:-1, :-1], ids[:-1, 1:]            # (row, col), (row, col + 1)
        c, d = ids[1:, :-1], ids[1:, 1:]              # (row + 1, col), (row + 1, col + 1)
        gx = 0.5 * (hx[:-1, :-1] + hx[1:, 1:])
        gy = 0.5 * (hy[:-1, :-1] + hy[1:, 1:])
        sw = 0.5 * (swell[:-1, :-1] + swell[1:, 1:])
        # node offsets in mm (x = col * cell, y = -row * cell) of the two triangle shapes
        tris, shapes, grads = [], [], []
        for tri, xy in (((a, b, d), ((0, 0), (cell, 0), (cell, -cell))),
                        ((a, d, c), ((0, 0), (cell, -cell), (0, -cell)))):
            ok = (tri[0] >= 0) & (tri[1] >= 0) & (tri[2] >= 0)
            tris.append(np.stack([t[ok] for t in tri], axis=1))
            shapes.append(np.broadcast_to(np.array(xy, float), (int(ok.sum()), 3, 2)))
            grads.append(np.stack([gx[ok], gy[ok], sw[ok]], axis=1))
        self.tri = np.concatenate(tris)
        xy = np.concatenate(shapes)
        g = np.concatenate(grads)
        x, y = xy[..., 0], xy[..., 1]
        area = 0.5 * ((x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0]))
        bb = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], axis=1)
        cc = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], axis=1)
        m = len(area)
        bmat = np.zeros((m, 3, 6))
        bmat[:, 0, 0::2] = bb
        bmat[:, 1, 1::2] = cc
        bmat[:, 2, 0::2] = cc
        bmat[:, 2, 1::2] = bb
        bmat /= (2.0 * area)[:, None, None]
        nu = poisson
        dmat = np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1 - nu)]]) / (1 - nu * nu)
        area = np.abs(area)                 # B above takes the signed area; energies the size
        ke = area[:, None, None] * np.einsum("mki,kl,mlj->mij", bmat, dmat, bmat)
        eps0 = np.stack([0.5 * g[:, 0] ** 2 + g[:, 2], 0.5 * g[:, 1] ** 2 + g[:, 2], g[:, 0] * g[:, 1]], axis=1)
        fe = area[:, None] * np.einsum("mki,kl,ml->mi", bmat, dmat, eps0)
        dof = np.stack([2 * self.tri, 2 * self.tri + 1], axis=2).reshape(m, 6)
        rows = np.repeat(dof, 6, axis=1).ravel()
        cols = np.tile(dof, (1, 6)).ravel()
        self.k = sparse.csr_matrix((ke.ravel(), (rows, cols)), shape=(2 * self.n, 2 * self.n))
        self.f = np.bincount(dof.ravel(), fe.ravel(), minlength=2 * self.n)

    def solve(self, spring: np.ndarray, anchor: np.ndarray, extra: np.ndarray | None = None):
        """Displacements (n, 2) with per-node springs ``spring`` (n,) toward ``anchor`` (n, 2);
        returns a solver for further right-hand sides too."""
        kt = np.repeat(spring, 2)
        a = (self.k + sparse.diags(kt + 1e-9)).tocsc()
        lu = splu(a)

        def rhs(anc):
            return lu.solve(self.f + kt * anc.ravel()).reshape(-1, 2)

        return rhs(anchor), rhs


def press(height: np.ndarray, slope_x: np.ndarray, slope_y: np.ndarray, cell_mm: float,
          depth_mm: float, params: ElasticParams = DEFAULT_ELASTIC) -> ElasticPress:
    """Press the finger's undeformed surface onto the platen.

    Parameters
    ----------
    height : (H, W) height of the surface toward the platen, mm (0 at the first contact, < 0
        elsewhere), NaN off the surface; grid row 0 at the top (y up the rows' negative).
    slope_x, slope_y : (H, W) its slopes dh/dx, dh/dy (x right, y up).
    cell_mm : grid pitch, mm.
    depth_mm : pressing depth of the arc-length model at the same pressure, mm (scaled by
        ``params.depth_gain``).

    Returns
    -------
    ElasticPress
    """
    valid = np.isfinite(height)
    if not valid.any():
        raise InputError("the pressed surface is empty")
    depth = depth_mm * params.depth_gain
    hx = np.nan_to_num(slope_x)
    hy = np.nan_to_num(slope_y)
    ux = np.zeros(height.shape)
    uy = np.zeros(height.shape)
    anchor_x, anchor_y = np.zeros(height.shape), np.zeros(height.shape)
    stuck = np.zeros(height.shape, bool)
    slipping = np.zeros(height.shape, bool)
    kt = cell_mm ** 2 / params.stick_length_mm ** 2
    contact = np.zeros(height.shape, bool)
    w = np.zeros(height.shape)
    q = np.zeros(height.shape)
    for j in range(1, params.steps + 1):          # load steps
        d = depth * j / params.steps
        pen = np.where(valid, np.nan_to_num(height) + d, -np.inf)
        near = valid & (pen > -4.0 * params.tension_length_mm)
        w, contact = normal_contact(np.where(near, pen, 0.0), near, cell_mm, params.tension_length_mm)
        contact = _largest(contact)
        if not contact.any():
            continue
        dist = distance_transform_edt(contact) * cell_mm
        q = np.sqrt(np.clip(dist / max(float(dist.max()), 1e-9), 0.0, 1.0))
        sheet = _Sheet(contact, cell_mm, params.poisson, hx, hy, params.swelling * w)
        rr, cc = np.nonzero(contact)              # node ids are this row-major order
        old = stuck[rr, cc]
        anc = np.stack([anchor_x[rr, cc], anchor_y[rr, cc]], axis=1)
        if old.any():
            # new nodes land where the sheet, held by the old ones, puts them
            u_free, _ = sheet.solve(np.where(old, kt, 0.0), anc)
            anc = np.where(old[:, None], anc, u_free)
        u, rhs = sheet.solve(np.full(len(rr), kt), anc)
        limit = params.friction * cell_mm ** 2 * q[rr, cc]
        slip = np.zeros(len(rr), bool)
        for _ in range(params.slip_iterations):      # return mapping
            force = kt * np.linalg.norm(anc - u, axis=1)
            over = force > limit
            slip |= over
            if not over.any():
                break
            scale = np.where(over, limit / np.maximum(force, 1e-15), 1.0)
            anc = u + (anc - u) * scale[:, None]
            u = rhs(anc)
        ux[:] = 0.0
        uy[:] = 0.0
        ux[rr, cc], uy[rr, cc] = u[:, 0], u[:, 1]
        anchor_x[rr, cc], anchor_y[rr, cc] = anc[:, 0], anc[:, 1]
        stuck = contact.copy()
        slipping = np.zeros(height.shape, bool)
        slipping[rr, cc] = slip
    pen = np.where(valid, np.nan_to_num(height) + depth, np.nan)
    gap = np.where(valid, pen - w, np.nan)
    if contact.any():
        _, (ir, ic) = distance_transform_edt(~contact, return_indices=True)
        ux, uy = ux[ir, ic], uy[ir, ic]
    return ElasticPress(gap, np.where(contact, q, 0.0), ux, uy, contact, slipping, cell_mm)
