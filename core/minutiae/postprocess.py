"""False-minutia removal and the direction and quality of each minutia.

Every rule is one function over arrays of candidates (vectorised; pairs through a k-d tree):
border (near it, and endings facing it), spurs and short ridges, bridges, broken ridges,
clusters.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from core.minutiae.detect import Candidates, Trace, branch_starts, trace

ENDING = 1
BIFURCATION = 3


@dataclass
class Traced:
    """Candidates with the traces of their branches.

    Attributes
    ----------
    xy : (N, 2) int; kind : (N,) int8 (1 ending, 3 bifurcation).
    owner : (M,) index of the candidate each branch leaves (1 per ending, 3 per bifurcation).
    branches : Trace of the M branches.
    """

    xy: np.ndarray
    kind: np.ndarray
    owner: np.ndarray
    branches: Trace


def trace_candidates(skel: np.ndarray, cn: np.ndarray, cand: Candidates, max_steps: int) -> Traced:
    """Trace the branches of every candidate (one for an ending, three for a bifurcation).

    Candidates whose branch count does not match their type (1 or 3) are dropped.

    Parameters
    ----------
    skel : (H, W) bool; cn : (H, W) crossing numbers; cand : Candidates.
    max_steps : trace length in pixels.

    Returns
    -------
    Traced.
    """
    owner, start = branch_starts(skel, cand.xy)
    count = np.bincount(owner, minlength=len(cand.xy))
    ok = count == np.where(cand.kind == ENDING, 1, 3)
    keep_idx = np.nonzero(ok)[0]
    remap = -np.ones(len(cand.xy), np.intp)
    remap[keep_idx] = np.arange(len(keep_idx))
    sel = ok[owner]
    owner = remap[owner[sel]]
    start = start[sel]
    xy = cand.xy[keep_idx]
    tr = trace(skel, cn, start, xy[owner], max_steps)
    return Traced(xy, cand.kind[keep_idx], owner, tr)


def branch_vectors(t: Traced, length: int) -> np.ndarray:
    """Unit vector (x, y) from each branch's minutia to its path point ``length`` steps on.

    Parameters
    ----------
    t : Traced; length : int steps (clipped to the trace).

    Returns
    -------
    (M, 2) float64 unit vectors (image coordinates, y down).
    """
    k = np.minimum(t.branches.steps, length)
    pts = t.branches.path[np.arange(len(k)), k]
    v = (pts - t.xy[t.owner]).astype(np.float64)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.maximum(n, 1e-9)


def minutia_angles(t: Traced, theta: np.ndarray, coherence: np.ndarray, length: int,
                   snap_deg: float = 30.0) -> np.ndarray:
    """Direction of every minutia as an image angle (radians from +x toward +y down).

    Ending: along its ridge, away from the minutia. Bifurcation: the bisector of its two
    closest branches (along the valley between them). The traced angle is replaced by the
    (sign-resolved) orientation field where both agree within ``snap_deg``.

    Parameters
    ----------
    t : Traced; theta, coherence : (H, W) orientation field; length : trace steps used.

    Returns
    -------
    (N,) float64 image angles in [0, 2 pi).
    """
    v = branch_vectors(t, length)
    n = len(t.xy)
    order = np.argsort(t.owner, kind="stable")
    vs = v[order]
    ow = t.owner[order]
    ang = np.zeros(n)
    end = t.kind == ENDING
    first = np.searchsorted(ow, np.arange(n))
    ang[end] = np.arctan2(vs[first[end], 1], vs[first[end], 0])
    bif = np.nonzero(~end)[0]
    if bif.size:
        b = vs[first[bif][:, None] + np.arange(3)[None, :]]          # (B, 3, 2)
        pairs = np.array([(0, 1), (1, 2), (0, 2)])
        dots = np.einsum("bpk,bpk->bp", b[:, pairs[:, 0]], b[:, pairs[:, 1]])
        best = pairs[np.argmax(dots, axis=1)]
        s = b[np.arange(len(bif)), best[:, 0]] + b[np.arange(len(bif)), best[:, 1]]
        ang[bif] = np.arctan2(s[:, 1], s[:, 0])
    x, y = t.xy[:, 0], t.xy[:, 1]
    field = theta[y, x].astype(np.float64)
    diff = np.mod(ang - field + np.pi / 2, np.pi) - np.pi / 2     # in [-pi/2, pi/2)
    snapped = ang - diff
    use = (np.abs(diff) < np.deg2rad(snap_deg)) & (coherence[y, x] > 0.3)
    return np.mod(np.where(use, snapped, ang), 2 * np.pi)


def spur_and_short_ridge(t: Traced, max_len: int, cut: np.ndarray | None = None) -> np.ndarray:
    """Candidates to drop because an ending's ridge meets another minutia within ``max_len``.

    Ending to ending: a short ridge (both go); ending to a junction: a spur (the ending and the
    bifurcation at the junction go).

    Parameters
    ----------
    t : Traced; max_len : pixels.
    cut : optional (N,) bool, endings made by the foreground boundary cutting a ridge (see
        :func:`facing_border`): they are dropped by the border rules, and their short ridge does
        not take the true minutia at its other end with it.

    Returns
    -------
    (N,) bool, True = remove.
    """
    n = len(t.xy)
    bad = np.zeros(n, bool)
    tr = t.branches
    short = tr.steps <= max_len
    e = (t.kind[t.owner] == ENDING) & short & (tr.stop > 0)
    if cut is not None:
        e &= ~cut[t.owner]
    bad[t.owner[e]] = True
    # the minutia at the far end of each such trace
    far = _nearest(t.xy, tr.end[e], radius=2.0)
    bad[far[far >= 0]] = True
    return bad


def bridges(t: Traced, max_len: int) -> np.ndarray:
    """Bifurcations joined to another bifurcation by a branch shorter than ``max_len``.

    Returns
    -------
    (N,) bool, True = remove (both ends of the bridge).
    """
    n = len(t.xy)
    bad = np.zeros(n, bool)
    tr = t.branches
    b = (t.kind[t.owner] == BIFURCATION) & (tr.stop == 2) & (tr.steps <= max_len)
    far = _nearest(t.xy, tr.end[b], radius=2.0)
    hit = far >= 0
    bad[t.owner[b][hit]] = True
    bad[far[hit]] = True
    return bad


def broken_ridges(xy: np.ndarray, kind: np.ndarray, angle: np.ndarray, max_dist: float,
                  max_angle_deg: float = 45.0) -> np.ndarray:
    """Pairs of endings facing each other across a short gap (a broken ridge).

    Two endings within ``max_dist`` whose directions are opposite within ``max_angle_deg`` and
    whose joining segment runs along them.

    Returns
    -------
    (N,) bool, True = remove.
    """
    bad = np.zeros(len(xy), bool)
    e = np.nonzero(kind == ENDING)[0]
    if e.size < 2:
        return bad
    p = xy[e].astype(np.float64)
    pairs = cKDTree(p).query_pairs(max_dist, output_type="ndarray")      # (P, 2), i < j
    if len(pairs) == 0:
        return bad
    i, j = pairs[:, 0], pairs[:, 1]
    d = p[j] - p[i]
    a = angle[e]
    tol = np.deg2rad(max_angle_deg)
    seg = np.arctan2(d[:, 1], d[:, 0])                                   # direction i -> j
    opposite = _adiff(a[i], a[j] + np.pi) < tol
    # each ending's ridge points away from the other one
    along = (_adiff(a[i], seg + np.pi) < tol) & (_adiff(a[j], seg) < tol)
    hit = opposite & along & (np.hypot(d[:, 0], d[:, 1]) > 0)
    bad[e[i[hit]]] = True
    bad[e[j[hit]]] = True
    return bad


def clusters(xy: np.ndarray, radius: float, max_neighbours: int) -> np.ndarray:
    """Minutiae with more than ``max_neighbours`` others within ``radius`` pixels.

    Returns
    -------
    (N,) bool, True = remove.
    """
    if len(xy) == 0:
        return np.zeros(0, bool)
    tree = cKDTree(xy.astype(np.float64))
    count = tree.query_ball_point(xy.astype(np.float64), radius, return_length=True)
    return count - 1 > max_neighbours


def border_distance(mask: np.ndarray) -> np.ndarray:
    """Distance in pixels from every pixel to the nearest background or image-edge pixel.

    Returns
    -------
    (H, W) float32.
    """
    m = np.pad(mask.astype(np.uint8), 1)
    return cv2.distanceTransform(m, cv2.DIST_L2, 5)[1:-1, 1:-1]


def facing_border(xy: np.ndarray, kind: np.ndarray, angle: np.ndarray, dist: np.ndarray,
                  reach: float) -> np.ndarray:
    """Endings whose ridge, carried on past the ending, leaves the foreground within ``reach``.

    The foreground boundary cuts every ridge that crosses it into an ending that faces it; a
    true ending near the boundary usually has valley, not boundary, ahead of it.

    Parameters
    ----------
    xy : (N, 2) int; kind : (N,) 1 ending / 3 bifurcation; angle : (N,) image angles (an
        ending's points along its ridge, away from the gap); dist : (H, W) distance to the
        background (:func:`border_distance`); reach : pixels looked ahead.

    Returns
    -------
    (N,) bool, True for endings to drop (bifurcations are never True).
    """
    out = np.zeros(len(xy), bool)
    end = np.flatnonzero(kind == ENDING)
    if end.size == 0 or reach <= 0:
        return out
    steps = np.arange(1.0, reach + 0.5)                               # (S,)
    px = xy[end, 0, None] - np.cos(angle[end])[:, None] * steps[None]
    py = xy[end, 1, None] - np.sin(angle[end])[:, None] * steps[None]
    h, w = dist.shape
    c = np.rint(px).astype(np.intp)
    r = np.rint(py).astype(np.intp)
    outside = (c < 0) | (c >= w) | (r < 0) | (r >= h)
    outside[~outside] = dist[r[~outside], c[~outside]] < 1.0
    out[end] = outside.any(axis=1)
    return out


def quality(xy: np.ndarray, coherence: np.ndarray, dist: np.ndarray, scale: float,
            clarity: np.ndarray | None = None) -> np.ndarray:
    """ISO-scale quality (0-100) from the local coherence (or clarity) and the border distance.

    Parameters
    ----------
    xy : (N, 2) int; coherence, dist : (H, W) maps; scale : a minutia ``3 * scale`` pixels or
        more from the border loses nothing for its position (the extractor passes the ridge
        period); nearer, its quality falls to half at the border.
    clarity : optional (H, W) ridge clarity (:mod:`core.minutiae.clarity`): when given, the
        local term is 100 x clarity instead of 100 sqrt(coherence).

    Returns
    -------
    (N,) int.
    """
    if len(xy) == 0:
        return np.zeros(0, int)
    if clarity is not None:
        c = np.clip(clarity[xy[:, 1], xy[:, 0]], 0, 1)
    else:
        c = np.sqrt(coherence[xy[:, 1], xy[:, 0]])
    b = np.clip(dist[xy[:, 1], xy[:, 0]] / (3 * scale), 0, 1)
    return np.clip(np.rint(100 * c * (0.5 + 0.5 * b)), 1, 100).astype(int)


def _nearest(xy: np.ndarray, pts: np.ndarray, radius: float) -> np.ndarray:
    """Index of the candidate nearest each point within ``radius`` (-1 when none)."""
    if len(pts) == 0 or len(xy) == 0:
        return -np.ones(len(pts), np.intp)
    d, j = cKDTree(xy.astype(np.float64)).query(pts.astype(np.float64),
                                                distance_upper_bound=radius)
    return np.where(np.isfinite(d), j, -1).astype(np.intp)


def _adiff(a, b):
    return np.abs(np.mod(a - b + np.pi, 2 * np.pi) - np.pi)
