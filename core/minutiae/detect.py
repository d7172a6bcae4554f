"""Minutia candidates on a skeleton by the crossing number, and vectorised ridge tracing.

Crossing number CN = half the number of 0/1 transitions around the 8-neighbourhood:
CN = 1 is a ridge ending, CN = 3 a bifurcation.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# the 8 neighbours in circular order (dy, dx), starting east and turning clockwise as displayed
RING = np.array([(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)], np.intp)
_PREFER = np.array([2, 1, 2, 1, 2, 1, 2, 1])   # 4-neighbours before diagonal ones


def neighbour_stack(skel: np.ndarray) -> np.ndarray:
    """The 8 neighbours of every pixel, in :data:`RING` order.

    Parameters
    ----------
    skel : (H, W) bool.

    Returns
    -------
    (8, H, W) bool; pixels outside the image count as background.
    """
    h, w = skel.shape
    pad = np.pad(skel, 1)
    return np.stack([pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy, dx in RING])


#: 3x3 weights that code a pixel's 8 neighbours as one byte: bit 0 north, then clockwise
#: (bit 1 north-east, bit 2 east ... bit 7 north-west).
CODE_WEIGHTS = np.array([[128, 1, 2], [64, 0, 4], [32, 16, 8]], np.float32)


def neighbour_code(binary: np.ndarray) -> np.ndarray:
    """Every pixel's 8 neighbours as one byte (see :data:`CODE_WEIGHTS`), by one 3x3 filter.

    Parameters
    ----------
    binary : (H, W) uint8 of 0 and 1.

    Returns
    -------
    (H, W) uint8; pixels outside the image count as background.
    """
    return cv2.filter2D(binary, -1, CODE_WEIGHTS, borderType=cv2.BORDER_CONSTANT)


def _crossing_table() -> np.ndarray:
    code = np.arange(256)
    bits = (code[:, None] >> np.arange(8)[None, :]) & 1          # neighbours in circular order
    return (np.abs(bits - np.roll(bits, -1, axis=1)).sum(axis=1) // 2).astype(np.uint8)


_CROSSING = _crossing_table()


def crossing_number(skel: np.ndarray) -> np.ndarray:
    """Crossing number of every skeleton pixel (0 off the skeleton).

    Half the 0/1 transitions around the pixel's neighbours, read from a table indexed by
    :func:`neighbour_code`.

    Parameters
    ----------
    skel : (H, W) bool skeleton.

    Returns
    -------
    (H, W) int8.
    """
    s8 = skel.astype(np.uint8)
    cn = cv2.LUT(neighbour_code(s8), _CROSSING)
    cn *= s8
    return cn.view(np.int8)


@dataclass
class Candidates:
    """Raw minutia candidates.

    Attributes
    ----------
    xy : (N, 2) int (x, y) pixel positions.
    kind : (N,) int8, 1 = ending, 3 = bifurcation (the crossing number).
    """

    xy: np.ndarray
    kind: np.ndarray


def detect(skel: np.ndarray, mask: np.ndarray | None = None,
           cn: np.ndarray | None = None) -> Candidates:
    """Endings (CN = 1) and bifurcations (CN = 3) of a skeleton, inside ``mask``.

    Parameters
    ----------
    skel : (H, W) bool skeleton; mask : optional (H, W) bool.
    cn : its :func:`crossing_number`, when already computed.

    Returns
    -------
    Candidates.
    """
    if cn is None:
        cn = crossing_number(skel)
    sel = (cn == 1) | (cn == 3)
    if mask is not None:
        sel &= mask
    ys, xs = np.nonzero(sel)
    return Candidates(np.stack([xs, ys], axis=1).astype(np.intp), cn[ys, xs].astype(np.int8))


def branch_starts(skel: np.ndarray, xy: np.ndarray):
    """First pixel of every branch leaving each given skeleton pixel.

    Parameters
    ----------
    skel : (H, W) bool; xy : (N, 2) int pixel positions on the skeleton.

    Returns
    -------
    owner : (M,) index into ``xy`` of the pixel each branch leaves.
    start : (M, 2) int (x, y) of the branch's first pixel.
    """
    h, w = skel.shape
    if len(xy) == 0:
        return np.zeros(0, np.intp), np.zeros((0, 2), np.intp)
    ny = xy[:, 1, None] + RING[None, :, 0]
    nx = xy[:, 0, None] + RING[None, :, 1]
    inside = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
    on = np.zeros(ny.shape, bool)
    on[inside] = skel[ny[inside], nx[inside]]
    # a branch starts where the ring goes from background to skeleton
    first = on & ~np.roll(on, 1, axis=1)
    owner, k = np.nonzero(first)
    start = np.stack([nx[owner, k], ny[owner, k]], axis=1)
    return owner, start


@dataclass
class Trace:
    """Result of following skeleton branches.

    Attributes
    ----------
    end : (M, 2) int (x, y) where each trace stopped.
    steps : (M,) int number of steps taken.
    stop : (M,) int8 why it stopped: 0 = step limit, 1 = reached an ending/dead end,
        2 = reached a junction (a bifurcation pixel or several ways on).
    path : (M, S+1, 2) int positions along the way (padded with the stop position).
    """

    end: np.ndarray
    steps: np.ndarray
    stop: np.ndarray
    path: np.ndarray


def trace(skel: np.ndarray, cn: np.ndarray, start: np.ndarray, prev: np.ndarray,
          max_steps: int) -> Trace:
    """Follow skeleton branches from ``start`` (coming from ``prev``), all at once.

    A step moves to the skeleton neighbour that is not next to the previous pixel (which rules
    out going back and corner shortcuts); two such neighbours next to each other are a
    staircase corner and the 4-neighbour is taken; separate ones are a junction. Loops run over steps, never over branches.

    Parameters
    ----------
    skel : (H, W) bool skeleton; cn : (H, W) crossing numbers (see :func:`crossing_number`).
    start, prev : (M, 2) int (x, y).
    max_steps : int, the longest trace in pixels.

    Returns
    -------
    Trace.
    """
    h, w = skel.shape
    m = len(start)
    cur = start.astype(np.intp).copy()
    prv = prev.astype(np.intp).copy()
    steps = np.zeros(m, np.intp)
    stop = np.zeros(m, np.int8)
    alive = np.ones(m, bool)
    path = np.empty((m, max_steps + 1, 2), np.intp)
    path[:, 0] = cur
    # a start that is itself a minutia pixel stops at once
    c0 = cn[cur[:, 1], cur[:, 0]]
    stop[alive & (c0 == 1)] = 1
    stop[alive & (c0 >= 3)] = 2
    alive &= (c0 == 2)
    for s in range(1, max_steps + 1):
        idx = np.nonzero(alive)[0]
        if idx.size == 0:
            path[:, s:] = cur[:, None, :]
            break
        c = cur[idx]
        p = prv[idx]
        cx = c[:, 0, None] + RING[None, :, 1]
        cy = c[:, 1, None] + RING[None, :, 0]
        ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        on = np.zeros(cx.shape, bool)
        on[ok] = skel[cy[ok], cx[ok]]
        far = np.maximum(np.abs(cx - p[:, 0, None]), np.abs(cy - p[:, 1, None])) > 1
        cand = on & far
        # neighbouring candidates (one run around the ring) are one way on (a staircase
        # corner): take its 4-neighbour; two separate runs are a fork
        runs = (cand & ~np.roll(cand, 1, axis=1)).sum(axis=1)
        k = np.argmax(cand * _PREFER, axis=1)
        go = runs == 1
        dead = runs == 0
        fork = runs >= 2
        stop[idx[dead]] = 1
        stop[idx[fork]] = 2
        alive[idx[dead | fork]] = False
        mv = idx[go]
        nxt = np.stack([cx[go, k[go]], cy[go, k[go]]], axis=1)
        prv[mv] = cur[mv]
        cur[mv] = nxt
        steps[mv] += 1
        path[:, s] = cur
        cnn = cn[nxt[:, 1], nxt[:, 0]]
        stop[mv[cnn == 1]] = 1
        stop[mv[cnn >= 3]] = 2
        alive[mv[cnn != 2]] = False
    return Trace(cur, steps, stop, path)
