"""Seam-aware mosaicking of two aligned scans (paper: "Seam-Aware Mosaicking", Algorithm "Seam-aware
point-cloud fusion", eqs. Ldis, Lcen, penalty and blend).

Seam endpoints from the masks' outer boundaries, penalty L = L_dis + lambda L_cen, minimum-cost
8-connected seam by Dijkstra (scipy.sparse.csgraph), dominant side per scan, blending near the seam.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist, squareform

from core.fusion.projection import OrthoMaps

#: Default weight lambda of the centre-seeking term (L_dis is in mm; see docs/pipeline/fusion.md).
DEFAULT_LAMBDA = 0.1
#: Default half-width of the blending band around the seam, mm.
DEFAULT_BAND_MM = 0.3
#: A band point is blended only if the other scan has a point this close to it, mm.
BLEND_MAX_PAIR_MM = 0.2

#: Source codes of the fused points (the ``source`` attribute).
SOURCE_LEFT, SOURCE_RIGHT, SOURCE_BLENDED = 0, 1, 2
#: Side codes of the side map.
SIDE_NONE, SIDE_LEFT, SIDE_RIGHT = 0, 1, 2

_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2.0)), (1, -1, np.sqrt(2.0)))


@dataclass(frozen=True, eq=False)
class Penalty:
    """The seam penalty maps (eqs. Ldis, Lcen, penalty); NaN (L: inf) outside the overlap.

    Attributes
    ----------
    l_dis : (H, W) float64, ``||pos_a - pos_b||``, mm.
    l_cen : (H, W) float64, ``exp(-k * d)`` with d the distance to the overlap boundary in
        pixels and k the grid size in mm (so ``k * d`` is in mm).
    total : (H, W) float64, ``l_dis + lambda * l_cen`` inside the overlap, inf outside.
    overlap : (H, W) bool, the overlap region S.
    lam : the lambda used.
    """

    l_dis: np.ndarray
    l_cen: np.ndarray
    total: np.ndarray
    overlap: np.ndarray
    lam: float


@dataclass(frozen=True, eq=False)
class Mosaic:
    """The fused points (mosaic frame) and how they were chosen.

    Attributes
    ----------
    points : (F, 3) float64, mm; normals : (F, 3); depth : (F,) local depth, mm.
    source : (F,) int8, :data:`SOURCE_LEFT`, :data:`SOURCE_RIGHT` or :data:`SOURCE_BLENDED`.
    penalty : Penalty (None when mosaicking was skipped before the penalty).
    endpoints : (2, 2) int (row, col) of the seam endpoints, or None.
    seam : (K, 2) int (row, col) pixels of the seam from the first endpoint, or None.
    side : (H, W) int8 side map (:data:`SIDE_LEFT`, :data:`SIDE_RIGHT`, :data:`SIDE_NONE`).
    band : (H, W) bool, the blending band.
    skipped : None, or why no seam was built (then the containing scan is kept whole, and the
        other fills only the pixels it alone covers).
    seam_separates : the seam split the overlap into a left and a right part (False: the split
        fell back to the nearer exclusive region per pixel).
    """

    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    source: np.ndarray
    penalty: Penalty | None
    endpoints: np.ndarray | None
    seam: np.ndarray | None
    side: np.ndarray
    band: np.ndarray
    skipped: str | None
    seam_separates: bool


# ---------------------------------------------------------------------------------- endpoints

def outer_boundary(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the outermost 8-connected boundary of a mask (OpenCV external contours)."""
    out = np.zeros(mask.shape, np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, 1, thickness=1)
    return out > 0


def seam_endpoints(mask_a: np.ndarray, mask_b: np.ndarray) -> np.ndarray | None:
    """The two seam endpoints: the farthest pair of intersections of the two outer boundaries.

    A boundary pixel of one mask is an intersection pixel when the other mask's boundary passes
    through it or one of its 8 neighbours (two 8-connected curves that cross may share no pixel).
    Where the two boundaries run together (both scans end at the same fingertip outline or base
    section) the intersection pixels form a run; each 8-connected run is one intersection,
    represented by its pixel nearest to the run's centroid. Of several, the farthest pair is
    chosen (the paper's rule).

    Parameters
    ----------
    mask_a, mask_b : (H, W) bool foreground masks.

    Returns
    -------
    (2, 2) int64 (row, col) of the two endpoints, or None when the boundaries meet in fewer than
    two places (one region contains the other: the paper skips mosaicking).
    """
    ba, bb = outer_boundary(mask_a), outer_boundary(mask_b)
    near_b = cv2.dilate(bb.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    hits = ba & near_b
    if hits.sum() < 2:
        return None
    runs = cv2.dilate(hits.astype(np.uint8), np.ones((3, 3), np.uint8))
    n, labels = cv2.connectedComponents(runs, connectivity=8)
    if n < 3:                                     # one place only: nothing to cut
        return None
    rr, cc = np.nonzero(hits)
    lab = labels[rr, cc]
    cnt = np.bincount(lab, minlength=n).astype(float)
    cr = np.bincount(lab, rr, n) / np.maximum(cnt, 1)
    ccen = np.bincount(lab, cc, n) / np.maximum(cnt, 1)
    d2 = (rr - cr[lab]) ** 2 + (cc - ccen[lab]) ** 2
    order = np.lexsort((d2, lab))                 # per run, the pixel nearest its centroid first
    first = order[np.r_[True, lab[order][1:] != lab[order][:-1]]]
    cand = np.stack([rr[first], cc[first]], axis=1)
    if len(cand) < 2:
        return None
    dist = squareform(pdist(cand.astype(float)))
    i, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return np.stack([cand[i], cand[j]]).astype(np.int64)


# ---------------------------------------------------------------------------------- penalty

def largest_region(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected region of a mask (the overlap without the specks that sparse,
    grazing samples of one scan leave in the other's area)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask.astype(bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def penalty_maps(maps_a: OrthoMaps, maps_b: OrthoMaps, lam: float = DEFAULT_LAMBDA) -> Penalty:
    """L_dis, L_cen and L on the overlap of two projections (eqs. Ldis, Lcen, penalty).

    Parameters
    ----------
    maps_a, maps_b : OrthoMaps of the two aligned clouds on the same grid.
    lam : weight lambda of the centre-seeking term.

    Returns
    -------
    Penalty
    """
    overlap = largest_region(maps_a.observed & maps_b.observed)
    l_dis = np.linalg.norm(maps_a.position - maps_b.position, axis=2)
    l_dis = np.where(overlap, l_dis, np.nan)
    # distance (pixels) of each overlap pixel to the nearest pixel outside it, i.e. beyond the
    # overlap boundary; times the grid size k it is in mm
    d_px = cv2.distanceTransform(np.pad(overlap, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    l_cen = np.where(overlap, np.exp(-maps_a.grid.pitch_mm * d_px.astype(np.float64)), np.nan)
    total = np.where(overlap, l_dis + lam * l_cen, np.inf)
    return Penalty(l_dis, l_cen, total, overlap, float(lam))


# ---------------------------------------------------------------------------------- seam

def minimum_seam(cost: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
    """The minimum-cost 8-connected path between two pixels over finite-cost pixels (Dijkstra).

    Edge weight between 8-neighbours u, v: ``(L(u) + L(v)) / 2`` times the step length (1 or
    sqrt 2). The graph is a scipy sparse matrix and the search ``scipy.sparse.csgraph.dijkstra``;
    the path is read from the predecessor array by pointer doubling (no loop over pixels).

    Parameters
    ----------
    cost : (H, W) float64, > 0 where passable, inf elsewhere.
    start, end : (2,) int (row, col), passable pixels.

    Returns
    -------
    (K, 2) int64 (row, col) pixels from ``start`` to ``end``, or None if they are not connected.
    """
    h, w = cost.shape
    ok = np.isfinite(cost)
    if not (ok[tuple(start)] and ok[tuple(end)]):
        return None
    node = np.full((h, w), -1, np.int64)
    node[ok] = np.arange(int(ok.sum()))
    us, vs, ws = [], [], []
    for dr, dc, length in _STEPS:
        r0, r1 = 0, h - dr
        c0, c1 = max(0, -dc), w - max(0, dc)
        a = node[r0:r1, c0:c1]
        b = node[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        both = (a >= 0) & (b >= 0)
        ca = cost[r0:r1, c0:c1][both]
        cb = cost[r0 + dr:r1 + dr, c0 + dc:c1 + dc][both]
        us.append(a[both])
        vs.append(b[both])
        ws.append(0.5 * (ca + cb) * length)
    n = int(ok.sum())
    graph = coo_matrix((np.concatenate(ws), (np.concatenate(us), np.concatenate(vs))), shape=(n, n)).tocsr()
    s, t = int(node[tuple(start)]), int(node[tuple(end)])
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[t]):
        return None
    on_path = _ancestors(pred, s, t)
    on_path = on_path[np.argsort(dist[on_path], kind="stable")]
    rows, cols = np.nonzero(ok)
    return np.stack([rows[on_path], cols[on_path]], axis=1).astype(np.int64)


def _ancestors(pred: np.ndarray, source: int, target: int) -> np.ndarray:
    """Nodes on the predecessor chain from ``target`` back to ``source`` (both included), by
    pointer doubling: after k rounds the set holds the first 2^k nodes of the chain."""
    jump = pred.copy()
    jump[jump < 0] = np.flatnonzero(jump < 0)            # the source (and unreachable nodes) loop
    chain = np.array([target], np.int64)
    for _ in range(int(np.ceil(np.log2(max(len(pred), 2)))) + 1):
        grown = np.union1d(chain, jump[chain])
        if len(grown) == len(chain):
            break
        chain = grown
        jump = jump[jump]
    return chain


# ---------------------------------------------------------------------------------- sides

def split_sides(covered_a: np.ndarray, covered_b: np.ndarray, seam: np.ndarray | None,
                container: int | None = None) -> tuple[np.ndarray, bool]:
    """The side map: which scan dominates each pixel of the union of the two footprints.

    Pixels only one scan covers belong to it. With a seam, the union minus the seam falls into
    4-connected parts (an 8-connected seam blocks 4-connected paths); a part belongs to the scan
    whose exclusive pixels it holds. If a part holds many of both (the seam did not cut it), its
    pixels go to the scan whose exclusive region is nearer. Without a seam, ``container`` (a
    side code) takes every shared pixel.

    Returns
    -------
    (side map (H, W) int8, the seam separated the two scans).
    """
    union = covered_a | covered_b
    only_a = covered_a & ~covered_b
    only_b = covered_b & ~covered_a
    side = np.zeros(union.shape, np.int8)
    if seam is None:
        side[union] = SIDE_LEFT if container in (None, SIDE_LEFT) else SIDE_RIGHT
        side[only_a] = SIDE_LEFT
        side[only_b] = SIDE_RIGHT
        return side, False
    cut = union.copy()
    cut[seam[:, 0], seam[:, 1]] = False
    n, labels = cv2.connectedComponents(cut.astype(np.uint8), connectivity=4)
    cnt_a = np.bincount(labels[only_a], minlength=n)
    cnt_b = np.bincount(labels[only_b], minlength=n)
    size = np.bincount(labels.ravel(), minlength=n)
    part_side = np.where(cnt_a >= cnt_b, SIDE_LEFT, SIDE_RIGHT).astype(np.int8)
    part_side[0] = SIDE_NONE
    mixed = (np.minimum(cnt_a, cnt_b) > 0.02 * size) & (np.arange(n) > 0)
    # the seam pixels themselves, and parts the seam did not cut, go to the nearer scan
    da = distance_transform_edt(~only_a) if only_a.any() else np.full(union.shape, np.inf)
    db = distance_transform_edt(~only_b) if only_b.any() else np.full(union.shape, np.inf)
    nearest = np.where(da <= db, SIDE_LEFT, SIDE_RIGHT).astype(np.int8)
    side = np.where(mixed[labels] | (union & ~cut), nearest, part_side[labels])
    side[~union] = SIDE_NONE
    side[only_a] = SIDE_LEFT
    side[only_b] = SIDE_RIGHT
    return side.astype(np.int8), not mixed.any()


# ---------------------------------------------------------------------------------- blend

def blend_points(candidates: np.ndarray, v_left: np.ndarray, v_right: np.ndarray,
                 e_left: np.ndarray, e_right: np.ndarray):
    """Distance-weighted blending of band points (eq. blend).

    For each candidate p_c: p_L, p_R its nearest points in V_left, V_right;
    ``w_R = min dist(p_c, E_left)``, ``w_L = min dist(p_c, E_right)``;
    ``p* = (p_L w_L + p_R w_R) / (w_L + w_R)``.

    Parameters
    ----------
    candidates : (C, 3); v_left, v_right : (L, 3), (R, 3) band points of each scan;
    e_left, e_right : (EL, 3), (ER, 3) points on the band's left and right boundaries. mm.

    Returns
    -------
    (index of p_L into v_left (C,), index of p_R into v_right (C,), w_L (C,), w_R (C,),
    distance from p_c to the farther of p_L and p_R (C,), i.e. to the other scan); the caller
    forms p* (and blends normals and depth alike).
    """
    d_l, i_l = cKDTree(v_left).query(candidates, workers=1)
    d_r, i_r = cKDTree(v_right).query(candidates, workers=1)
    w_r, _ = cKDTree(e_left).query(candidates, workers=1)
    w_l, _ = cKDTree(e_right).query(candidates, workers=1)
    return i_l, i_r, w_l, w_r, np.maximum(d_l, d_r)


# ---------------------------------------------------------------------------------- mosaic

@dataclass(frozen=True, eq=False)
class AlignedScan:
    """One aligned scan in the mosaic frame and its projection.

    Attributes
    ----------
    points : (N, 3) mm; normals : (N, 3) unit; depth : (N,) local depth, mm (all mosaic frame).
    maps : OrthoMaps of these points on the mosaic grid.
    """

    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray
    maps: OrthoMaps


def mosaic(a: AlignedScan, b: AlignedScan, *, lam: float = DEFAULT_LAMBDA, band_mm: float = DEFAULT_BAND_MM) -> Mosaic:
    """Algorithm "Seam-aware point-cloud fusion" on two aligned, projected scans.

    1. masks and maps are given (``a.maps``, ``b.maps``, same grid);
    2. seam endpoints from the outer-boundary intersections (none: skip, keep the container);
    3. L_dis, L_cen and L; 4. minimum-cost seam (Dijkstra);
    5. each side keeps its dominant part (a scan also fills pixels the other does not cover,
       e.g. the other's holes); points in the band around the seam are blended (eq. blend);
    6. all retained and blended points are merged.

    Parameters
    ----------
    a, b : the left and right scans (mosaic frame) with their OrthoMaps.
    lam : lambda of eq. (penalty).
    band_mm : half-width of the blending band, mm.

    Returns
    -------
    Mosaic
    """
    grid = a.maps.grid
    cov_a, cov_b = a.maps.covered, b.maps.covered
    endpoints = seam_endpoints(a.maps.mask, b.maps.mask)
    penalty = seam = None
    skipped = None
    if endpoints is None:
        skipped = "one scan's footprint contains the other's (their boundaries do not cross)"
    else:
        penalty = penalty_maps(a.maps, b.maps, lam)
        if not penalty.overlap.any():
            skipped = "the scans do not overlap in the mosaic view"
        else:
            ends = _snap(endpoints, penalty.overlap)
            seam = minimum_seam(penalty.total, ends[0], ends[1])
            endpoints = ends
            if seam is None:
                skipped = "the seam endpoints are not connected through the overlap"
    if seam is None:
        container = SIDE_LEFT if a.maps.mask.sum() >= b.maps.mask.sum() else SIDE_RIGHT
        side, separates = split_sides(cov_a, cov_b, None, container)
        band = np.zeros(side.shape, bool)
    else:
        side, separates = split_sides(cov_a, cov_b, seam)
        band = _band(seam, penalty.overlap, band_mm / grid.pitch_mm)
    return _merge(a, b, side, band, penalty, endpoints, seam, skipped, separates)


def _snap(endpoints: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Move each (row, col) endpoint to the nearest pixel of ``region``."""
    _, (ir, ic) = distance_transform_edt(~region, return_indices=True)
    return np.stack([[ir[r, c], ic[r, c]] for r, c in endpoints]).astype(np.int64)


def _band(seam: np.ndarray, overlap: np.ndarray, half_px: float) -> np.ndarray:
    """Overlap pixels within ``half_px`` of the seam."""
    on = np.ones(overlap.shape, bool)
    on[seam[:, 0], seam[:, 1]] = False
    return overlap & (distance_transform_edt(on) <= half_px)


def _merge(a: AlignedScan, b: AlignedScan, side, band, penalty, endpoints, seam, skipped, separates) -> Mosaic:
    """Keep each scan's dominant part, blend the band, merge (Algorithm lines 6-7)."""
    cov_a, cov_b = a.maps.covered.ravel(), b.maps.covered.ravel()
    side_f, band_f = side.ravel(), band.ravel()

    def roles(s: AlignedScan, own: int, other_cov: np.ndarray):
        px = s.maps.pixel
        inside = px >= 0
        p = np.where(inside, px, 0)
        mine = inside & (side_f[p] == own)
        alone = inside & ~other_cov[p]
        in_band = inside & band_f[p]
        keep = ~inside | ((mine | alone) & ~in_band) | (alone & in_band)
        candidate = mine & in_band & ~alone
        return keep, in_band, candidate

    keep_a, band_a, cand_a = roles(a, SIDE_LEFT, cov_b)
    keep_b, band_b, cand_b = roles(b, SIDE_RIGHT, cov_a)
    parts = [(a.points[keep_a], a.normals[keep_a], a.depth[keep_a], np.full(int(keep_a.sum()), SOURCE_LEFT)),
             (b.points[keep_b], b.normals[keep_b], b.depth[keep_b], np.full(int(keep_b.sum()), SOURCE_RIGHT))]
    if band.any() and band_a.any() and band_b.any():
        parts += _blend_band(a, b, side, band, band_a, band_b, cand_a, cand_b)
    pts, nrm, dep, src = (np.concatenate(x) for x in zip(*parts))
    return Mosaic(pts, nrm, dep, src.astype(np.int8), penalty, endpoints, seam, side, band, skipped,
                  separates)


def _blend_band(a: AlignedScan, b: AlignedScan, side, band, band_a, band_b, cand_a, cand_b):
    """Blended replacements of the band candidates (A's on A's side, B's on B's side)."""
    h, w = side.shape
    # the band's boundary pixels on each side: band pixels with a 4-neighbour outside the band
    # on that side
    outside = ~band
    pad = np.pad(outside, 1, constant_values=True)
    touches = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    edge = band & touches
    edge_a = (edge & (side == SIDE_LEFT)).ravel()
    edge_b = (edge & (side == SIDE_RIGHT)).ravel()
    pa, pb = a.maps.pixel, b.maps.pixel
    e_left = a.points[band_a & edge_a[np.maximum(pa, 0)]]
    e_right = b.points[band_b & edge_b[np.maximum(pb, 0)]]
    if len(e_left) == 0 or len(e_right) == 0:
        return []
    if not (cand_a.any() or cand_b.any()):
        return []
    # both sides' candidates in one query (the four KD-trees are built once)
    own = [(s.points[c], s.normals[c], s.depth[c], np.full(int(c.sum()), code))
           for s, c, code in ((a, cand_a, SOURCE_LEFT), (b, cand_b, SOURCE_RIGHT))]
    own_p, own_n, own_d, own_src = (np.concatenate(x) for x in zip(*own))
    v_left_idx, v_right_idx = np.flatnonzero(band_a), np.flatnonzero(band_b)
    i_l, i_r, w_l, w_r, d_pair = blend_points(own_p, a.points[v_left_idx], b.points[v_right_idx],
                                              e_left, e_right)
    jl, jr = v_left_idx[i_l], v_right_idx[i_r]
    tot = w_l + w_r
    ok = (tot > 1e-12) & (d_pair <= BLEND_MAX_PAIR_MM)
    wl = np.where(ok, w_l / np.where(ok, tot, 1.0), 1.0)[:, None]
    wr = 1.0 - wl
    pts = np.where(ok[:, None], a.points[jl] * wl + b.points[jr] * wr, own_p)
    nrm = np.where(ok[:, None], a.normals[jl] * wl + b.normals[jr] * wr, own_n)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    dep = np.where(ok, a.depth[jl] * wl[:, 0] + b.depth[jr] * wr[:, 0], own_d)
    src = np.where(ok, SOURCE_BLENDED, own_src)
    return [(pts, nrm, dep, src)]
