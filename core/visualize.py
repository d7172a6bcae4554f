"""3D fingerprint visualisation by local surface depth (paper: "3D Fingerprint Visualization", Alg. 1).

Signed depth per point from a radius neighbourhood, visibility, orthographic raster, hole filling.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from core.errors import PointCloudError
from core.image import DEFAULT_PPI, MM_PER_INCH, FingerImage, ImageModality
from core.pointcloud import METRES_SUSPECT_DIAGONAL_MM, PointCloud

# Design notes (see docs/pipeline/unwrap.md).
#
# View: the viewer sits at +z and looks along -z (the sensors of core.pose). Pixel (col, row) has
# its centre at x = x0 + col * pitch, y = y0 - row * pitch (image rows go down while y goes up, so
# the fingertip, +y, is at the top of the image); pitch = 25.4 / ppi mm.
#
# Sign of the depth (a deliberate departure from Alg. 1, lines 6-8): Algorithm 1 flips n so that
# d = (p - c)^T n >= 0, which makes every depth non-negative (|d|): ridges and valleys would both
# be bright. We orient every normal consistently outward, toward the viewer (or along the cloud's
# own normals when it has them), so d > 0 on ridges (the skin bulges outward) and d < 0 in valleys;
# after eq. (dn) ridges are bright and valleys dark.
#
# Speed (the "grid" method): the neighbourhood sums (count, sums of x, y, z and of their six
# products) come from a disc filter on a fine grid instead of a radius query per point. A disc in
# a plane is the 3D ball only where the plane is tangent to the surface, so points are grouped by
# the direction of their coarse normal (bins of bin_deg) and each group is processed in a frame
# rotated so that its direction is +z. The "exact" method (KD-tree radius query, vectorised over
# chunks) is the definition itself; tests and the benchmark check that both agree.

#: Default neighbourhood radius (mm), the paper's r.
DEFAULT_RADIUS_MM = 0.15
#: Points whose normal is more than this many degrees from the view direction are dropped.
DEFAULT_MAX_ANGLE_DEG = 85.0
#: A neighbourhood needs at least this many points (the point included) for a PCA normal.
MIN_NEIGHBOURS = 4
#: If fewer than this fraction of points have a full neighbourhood the radius is too small.
MIN_VALID_FRACTION = 0.5

_VIEW = np.array([0.0, 0.0, 1.0])  # unit vector from the surface toward the viewer
#: The moment grids are filtered in float32 (4x faster than float64); the moments are taken
#: about the group's centroid, so the rounding error stays below 0.1 % of the covariance.
_FILTER_DTYPE = np.float32


# ----------------------------------------------------------------------------------------------
# Local depth (eqs. def_X, def_c, def_n, def_d, def_dn)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LocalDepth:
    """Per-point local surface depth of a cloud (Alg. 1's output, signed).

    Attributes
    ----------
    depth : (N,) float64, mm. ``d = (p - c)^T n`` (eq. def_d), > 0 on ridges; 0 where ``valid``
        is False.
    normals : (N, 3) float64, unit PCA normals (eq. def_n) oriented outward (toward the viewer).
    centroids : (N, 3) float64, mm, neighbourhood centroids (eq. def_c), or None (the "grid"
        method does not keep them).
    counts : (N,) int64, neighbourhood sizes (the point itself included).
    valid : (N,) bool, the neighbourhood had at least ``MIN_NEIGHBOURS`` points.
    radius_mm : float, the radius r used.
    method : str, "grid" or "exact".
    """

    depth: np.ndarray
    normals: np.ndarray
    centroids: np.ndarray | None
    counts: np.ndarray
    valid: np.ndarray
    radius_mm: float
    method: str

    @property
    def normalised(self) -> np.ndarray:
        """(N,) float64 in [0, 1]: eq. (def_dn) over the valid points (0.5 for a constant field)."""
        return normalise_depth(self.depth, self.valid)

    def transformed(self, pose) -> "LocalDepth":
        """The same depth for the cloud moved by a :class:`core.pose.Pose` (normals rotated,
        centroids moved; the depth itself is invariant under rigid motions)."""
        if abs(pose.scale - 1.0) > 1e-12:
            raise PointCloudError("local depth can be carried through rigid poses only (scale 1)")
        cen = None if self.centroids is None else pose.apply(self.centroids)
        return LocalDepth(self.depth, pose.apply_to_vectors(self.normals), cen,
                          self.counts, self.valid, self.radius_mm, self.method)


def normalise_depth(depth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Eq. (def_dn): ``(d - d_min) / (d_max - d_min)`` over ``valid``; constant fields give 0.5.

    Parameters
    ----------
    depth : (N,) float, mm.
    valid : (N,) bool or None.

    Returns
    -------
    (N,) float64 in [0, 1] (invalid entries 0.5).
    """
    d = np.asarray(depth, float)
    v = np.ones(d.shape, bool) if valid is None else np.asarray(valid, bool)
    out = np.full(d.shape, 0.5)
    if not v.any():
        return out
    lo, hi = float(d[v].min()), float(d[v].max())
    if hi - lo <= 1e-12:
        return out
    out[v] = (d[v] - lo) / (hi - lo)
    return out


def _validated_points(cloud) -> tuple[np.ndarray, np.ndarray | None]:
    """The points (and normals) of a cloud, checked: shape, finiteness, count, millimetres."""
    if isinstance(cloud, PointCloud):
        pc = cloud
    else:
        pc = PointCloud(np.asarray(cloud, float))  # validates shape and finiteness
    pc.require_points(MIN_NEIGHBOURS, "local surface depth")
    # PointCloud.check_millimetres measures the extent with an axis-0 reduction that costs ~20 ms
    # on 500k points; the same test per column is 15x cheaper, and the official check (and its
    # message) runs when it fires.
    pts = pc.points
    span = np.array([pts[:, k].max() - pts[:, k].min() for k in range(3)])
    diag = float(np.sqrt(np.sum(span ** 2)))
    if 0 < diag < METRES_SUSPECT_DIAGONAL_MM:
        pc.check_millimetres()
    return pc.points, pc.normals


def local_depth(cloud, radius_mm: float = DEFAULT_RADIUS_MM, *, method: str = "auto",
                cell_mm: float | None = None, bin_deg: float = 20.0) -> LocalDepth:
    """Signed local surface depth of every point (Alg. 1, eqs. def_X to def_d).

    Parameters
    ----------
    cloud : PointCloud or (N, 3) array, millimetres. Normals, if the cloud has them, fix the
        outward orientation; otherwise outward is toward the viewer (+z).
    radius_mm : neighbourhood radius r (mm), the ball ``||x - p|| < r`` of eq. (def_X).
    method : "grid" (fast, disc filters in normal-aligned frames), "exact" (KD-tree radius query)
        or "auto" ("grid" unless the cloud is not a height field along z and has no normals).
    cell_mm : grid pitch of the "grid" method (default ``radius_mm / 3``).
    bin_deg : angular size of the normal-direction groups of the "grid" method (degrees).

    Returns
    -------
    LocalDepth

    Raises
    ------
    PointCloudError
        Empty cloud, too few points, non-finite coordinates, a cloud in metres, or a radius too
        small for the sampling (most points without a neighbourhood).
    """
    points, given_normals = _validated_points(cloud)
    if not (np.isfinite(radius_mm) and radius_mm > 0):
        raise PointCloudError(f"the neighbourhood radius must be a positive number of mm, got {radius_mm}")
    if method not in ("auto", "grid", "exact"):
        raise PointCloudError(f"unknown local-depth method {method!r}: use 'auto', 'grid' or 'exact'")
    coarse = _coarse_normals(points, given_normals, radius_mm)
    if method == "auto":
        method = "grid" if coarse is not None else "exact"
    if method == "grid" and coarse is None:
        raise PointCloudError("the cloud is not a height field seen from +z and has no normals: "
                              "use method='exact' or give the cloud normals")
    orient = coarse.normals if coarse is not None else np.broadcast_to(_VIEW, points.shape)
    if method == "grid":
        count, m, normals, depth = _grid_pca(points, coarse, radius_mm, cell_mm or radius_mm / 3.0,
                                             bin_deg)
        return _finish_depth(points, count, m, normals, orient, radius_mm, method, depth)
    count, m, normals = _pca_from_sums(_exact_sums(points, radius_mm))
    return _finish_depth(points, count, m, normals, orient, radius_mm, method)


def _pca_from_sums(sums: np.ndarray):
    """Neighbourhood size, centroid offset and PCA normal from neighbourhood sums (eqs. def_c, def_n).

    Parameters
    ----------
    sums : (N, 10) float64: count, sum of offsets ``x - p`` (3), sum of their products
        (xx, xy, xz, yy, yz, zz) over the neighbourhood of each point p (mm, mm^2).

    Returns
    -------
    count (N,), ``c - p`` (N, 3) mm, unit normals (N, 3) with arbitrary sign.
    """
    count = sums[:, 0]
    n_safe = np.maximum(count, 1.0)
    m = sums[:, 1:4] / n_safe[:, None]
    cxx = sums[:, 4] / n_safe - m[:, 0] * m[:, 0]
    cxy = sums[:, 5] / n_safe - m[:, 0] * m[:, 1]
    cxz = sums[:, 6] / n_safe - m[:, 0] * m[:, 2]
    cyy = sums[:, 7] / n_safe - m[:, 1] * m[:, 1]
    cyz = sums[:, 8] / n_safe - m[:, 1] * m[:, 2]
    czz = sums[:, 9] / n_safe - m[:, 2] * m[:, 2]
    return count, m, smallest_eigenvector(cxx, cxy, cxz, cyy, cyz, czz)


def _finish_depth(points, count, m, normals, orient, radius_mm, method, depth=None) -> LocalDepth:
    """Orient normals outward, compute ``d = (p - c)^T n`` (eq. def_d), flag thin neighbourhoods.

    When ``depth`` is given the normals are already oriented and ``depth`` is ``d``."""
    valid = count >= MIN_NEIGHBOURS - 0.5          # grid counts are area-weighted, not integers
    if depth is None:
        flip = np.einsum("ij,ij->i", normals, orient) < 0
        normals[flip] *= -1.0
        depth = -np.einsum("ij,ij->i", m, normals)          # (p - c) . n, with m = c - p
    bad = ~valid
    if bad.any():
        depth[bad] = 0.0
        o = np.asarray(orient, float)[bad]
        normals[bad] = o / np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-12)
    frac = float(valid.mean())
    if frac < MIN_VALID_FRACTION:
        med = float(np.median(count))
        raise PointCloudError(
            f"only {frac:.0%} of the points have {MIN_NEIGHBOURS} or more neighbours within "
            f"r = {radius_mm} mm (median {med:.0f}): the cloud is too sparse for this radius; "
            "use a larger radius")
    centroids = None if m is None else points + m
    return LocalDepth(depth, normals, centroids, np.rint(count).astype(np.int64), valid,
                      float(radius_mm), method)


def smallest_eigenvector(a00, a01, a02, a11, a12, a22) -> np.ndarray:
    """Unit eigenvectors of the smallest eigenvalue of symmetric 3x3 matrices, vectorised.

    Closed form (trigonometric eigenvalue, then the largest cross product of two rows of
    ``A - lambda I``); this is the minimiser of eq. (def_n) for a covariance ``A``.

    Parameters
    ----------
    a00, a01, a02, a11, a12, a22 : (N,) float64, the upper triangle of each matrix.

    Returns
    -------
    (N, 3) float64, unit vectors (sign arbitrary).
    """
    q = (a00 + a11 + a22) * (1.0 / 3.0)
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) * (1.0 / 6.0))
    p = np.maximum(p, 1e-90)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    half = np.clip(det / (2.0 * p * p * p), -1.0, 1.0)
    lam = q + 2.0 * p * np.cos(np.arccos(half) * (1.0 / 3.0) + 2.0 * np.pi / 3.0)
    c0, c1, c2 = a00 - lam, a11 - lam, a22 - lam
    x1, y1, z1 = a01 * a12 - a02 * c1, a02 * a01 - c0 * a12, c0 * c1 - a01 * a01
    x2, y2, z2 = a01 * c2 - a02 * a12, a02 * a02 - c0 * c2, c0 * a12 - a01 * a02
    x3, y3, z3 = c1 * c2 - a12 * a12, a12 * a02 - a01 * c2, a01 * a12 - c1 * a02
    n1, n2, n3 = x1 * x1 + y1 * y1 + z1 * z1, x2 * x2 + y2 * y2 + z2 * z2, x3 * x3 + y3 * y3 + z3 * z3
    use2 = n2 > n1
    x, y, z, nn = (np.where(use2, x2, x1), np.where(use2, y2, y1), np.where(use2, z2, z1),
                   np.where(use2, n2, n1))
    use3 = n3 > nn
    x, y, z, nn = np.where(use3, x3, x), np.where(use3, y3, y), np.where(use3, z3, z), np.where(use3, n3, nn)
    out = np.stack([x, y, z], axis=1)
    degenerate = nn <= 1e-300
    out[degenerate] = _VIEW
    out /= np.sqrt(np.maximum(nn, 1e-300))[:, None] * (~degenerate)[:, None] + degenerate[:, None]
    return out


def _exact_sums(points: np.ndarray, radius_mm: float, chunk: int = 20000) -> np.ndarray:
    """Neighbourhood sums over the exact ball (eq. def_X), KD-tree query vectorised per chunk.

    Returns (N, 10): count, sum of offsets ``x - p``, sum of their 6 products.
    """
    tree = cKDTree(points)
    n = len(points)
    out = np.empty((n, 10))
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        lists = tree.query_ball_point(points[start:stop], radius_mm, return_sorted=False)
        lens = np.fromiter(map(len, lists), np.int64, count=stop - start)
        idx = np.fromiter(itertools.chain.from_iterable(lists), np.int64, count=int(lens.sum()))
        owner = np.repeat(np.arange(start, stop), lens)
        off = points[idx] - points[owner]
        prod = np.stack([off[:, 0] * off[:, 0], off[:, 0] * off[:, 1], off[:, 0] * off[:, 2],
                         off[:, 1] * off[:, 1], off[:, 1] * off[:, 2], off[:, 2] * off[:, 2]], 1)
        seg = np.concatenate([[0], np.cumsum(lens)[:-1]])
        out[start:stop, 0] = lens
        out[start:stop, 1:4] = np.add.reduceat(off, seg, axis=0)
        out[start:stop, 4:] = np.add.reduceat(prod, seg, axis=0)
    return out


# ---- grid method ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Coarse:
    """Smooth outward normals per point (N, 3); when they come from the coarse height map, also
    the per-cell normals (C, 3) and each point's cell (N,), so grouping can be done per cell."""

    normals: np.ndarray
    cell_normals: np.ndarray | None = None
    cell_of: np.ndarray | None = None


def _coarse_normals(points, given_normals, radius_mm) -> _Coarse | None:
    """Smooth outward normals per point for grouping and orientation, or None if unavailable.

    From the cloud's normals when it has them (made unit); otherwise from the gradient of a
    coarse height map z(x, y) (pitch ``2 r``; each point takes its cell's normal), which requires
    the cloud to be a height field seen from +z (a scan in its scanner frame is one). Returns None
    when it is not.
    """
    if given_normals is not None:
        nrm = np.asarray(given_normals, float)
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        if np.all(np.isfinite(nrm)) and np.all(length > 1e-9):
            return _Coarse(nrm / length)
    pitch = 2.0 * radius_mm
    px, py = points[:, 0], points[:, 1]
    ix = ((px - px.min()) * (1.0 / pitch)).astype(np.int64)
    iy = ((py - py.min()) * (1.0 / pitch)).astype(np.int64)
    w, h = int(ix.max()) + 1, int(iy.max()) + 1
    if w * h > 4e7:
        return None
    flat = iy * w + ix
    cnt = np.bincount(flat, minlength=w * h)
    zmean = np.bincount(flat, weights=points[:, 2], minlength=w * h) / np.maximum(cnt, 1)
    zvar = np.bincount(flat, weights=points[:, 2] ** 2, minlength=w * h) / np.maximum(cnt, 1) - zmean ** 2
    occupied = cnt > 0
    # A height field has, per cell, a z spread below pitch * tan(max slope) (~3.4 mm at 85 deg
    # and pitch 0.3 mm, a std of ~1 mm); the front and back of a closed finger are 8-20 mm apart.
    if np.mean(zvar[occupied] > 2.5 ** 2) > 0.01:
        return None
    zgrid = _fill_nearest(zmean.reshape(h, w), occupied.reshape(h, w))
    zgrid = cv2.GaussianBlur(zgrid, (0, 0), 0.7)
    gy, gx = np.gradient(zgrid, pitch)
    cell_n = np.stack([-gx.ravel(), -gy.ravel(), np.ones(w * h)], axis=1)
    cell_n /= np.linalg.norm(cell_n, axis=1, keepdims=True)
    return _Coarse(cell_n[flat], cell_n, flat)   # each point takes its coarse cell's normal


def _fill_nearest(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown cells of a 2D array with the value of the nearest known cell."""
    if known.all():
        return values.astype(np.float64)
    from scipy.ndimage import distance_transform_edt

    _, (iy, ix) = distance_transform_edt(~known, return_indices=True)
    return values[iy, ix].astype(np.float64)


def _bilinear(grid: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``grid`` (H, W[, C]) at fractional (col, row) positions, clamped."""
    h, w = grid.shape[:2]
    fx = np.clip(fx, 0.0, w - 1.0)
    fy = np.clip(fy, 0.0, h - 1.0)
    x0 = np.minimum(fx.astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(fy.astype(np.int64), max(h - 2, 0))
    ax = fx - x0
    ay = fy - y0
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    if grid.ndim == 3:
        ax = ax[:, None]
        ay = ay[:, None]
    return ((grid[y0, x0] * (1 - ax) + grid[y0, x1] * ax) * (1 - ay)
            + (grid[y1, x0] * (1 - ax) + grid[y1, x1] * ax) * ay)


def _direction_bins(normals: np.ndarray, bin_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Group unit vectors by direction: rings of polar angle about +z, split in azimuth.

    Returns (bin id per vector (N,), bin centre directions (K, 3)).
    """
    step = np.radians(bin_deg)
    n_rings = int(np.ceil(np.pi / step)) + 1
    ring_angles = np.linspace(0.0, np.pi, n_rings)
    counts = np.maximum(1, np.round(2 * np.pi * np.sin(ring_angles) / step)).astype(np.int64)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    polar = np.arccos(np.clip(normals[:, 2], -1.0, 1.0))
    azim = np.arctan2(normals[:, 1], normals[:, 0]) % (2 * np.pi)
    ring = np.clip(np.round(polar / (np.pi / (n_rings - 1))).astype(np.int64), 0, n_rings - 1)
    sector = np.round(azim / (2 * np.pi) * counts[ring]).astype(np.int64) % counts[ring]
    ids = first[ring] + sector
    centres = []
    for k in range(n_rings):
        phi = np.arange(counts[k]) * 2 * np.pi / counts[k]
        a = ring_angles[k]
        centres.append(np.stack([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi),
                                 np.full(counts[k], np.cos(a))], axis=1))
    return ids, np.concatenate(centres)


def _rotation_to_z(n: np.ndarray) -> np.ndarray:
    """A rotation matrix R with ``R @ n = +z`` (Rodrigues; n unit)."""
    nx, ny, nz = (float(t) for t in n)
    s = (nx * nx + ny * ny) ** 0.5          # |n x z|
    if s < 1e-12:
        return np.eye(3) if nz > 0 else np.diag([1.0, -1.0, -1.0])
    kx, ky = ny / s, -nx / s                 # unit axis n x z (its z component is 0)
    c = nz
    kmat = np.array([[0.0, 0.0, ky], [0.0, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + s * kmat + (1 - c) * (kmat @ kmat)


def _disc_kernel(radius_mm: float, cell_mm: float, supersample: int = 8) -> np.ndarray:
    """Disc filter of radius ``radius_mm`` on cells of ``cell_mm``: each tap is the fraction of its
    cell inside the disc (area-weighted, so the disc is well represented on coarse cells)."""
    half = int(np.ceil(radius_mm / cell_mm - 0.5))
    sub = (np.arange(supersample) + 0.5) / supersample - 0.5
    ax = (np.arange(-half, half + 1)[:, None] + sub[None, :]).ravel() * cell_mm
    inside = (ax[None, :] ** 2 + ax[:, None] ** 2) < radius_mm ** 2
    k = inside.reshape(2 * half + 1, supersample, 2 * half + 1, supersample).mean(axis=(1, 3))
    return k.astype(np.float64)


def _grid_pca(points, coarse, radius_mm, cell_mm, bin_deg):
    """Neighbourhood centroids and PCA normals with disc filters, per normal-direction group.

    For each group of points whose coarse normals fall in one direction bin: rotate the group and
    its surroundings (points of adjacent bins near the group) so that the bin direction is +z,
    accumulate the 10 moment channels (count, x, y, z and their 6 products) on a grid of pitch
    ``cell_mm`` in that tangent frame, filter with a disc of radius ``r``, and reduce the sums of each
    occupied cell to a centroid and a PCA normal (eqs. def_c, def_n). A point takes the values
    of its cell: its neighbourhood is the ball around the cell's centre, at most half a cell
    (r / 6 by default) away from the point.

    Returns count (N,), None (centroids are not kept), unit normals (N, 3) oriented outward
    (toward the group's direction) and the depth ``(p - c)^T n`` (N,).
    """
    n = len(points)
    if coarse.cell_of is not None:
        cell_ids, centres = _direction_bins(coarse.cell_normals, bin_deg)
        ids = cell_ids[coarse.cell_of]
    else:
        ids, centres = _direction_bins(coarse.normals, bin_deg)
    order = np.argsort(ids.astype(np.int16) if ids.max() < 32000 else ids, kind="stable")
    sorted_ids = ids[order]
    present = np.flatnonzero(np.bincount(sorted_ids))
    starts = np.searchsorted(sorted_ids, present, side="left")
    stops = np.searchsorted(sorted_ids, present, side="right")
    slot = {int(b): (int(a), int(e)) for b, a, e in zip(present, starts, stops)}
    cos_adj = np.cos(np.radians(1.6 * bin_deg))
    kernel = _disc_kernel(radius_mm, cell_mm)
    halo = kernel.shape[0] // 2
    pts_t = np.ascontiguousarray(points[order].T)          # (3, N), rows contiguous, bin order
    # coarse cells (view plane) pre-select the surroundings of a group: a neighbour
    # within r of a point is in the point's coarse cell (pitch r) or one of the 8 around it
    cpitch = radius_mm
    cx = np.floor((pts_t[0] - pts_t[0].min()) / cpitch).astype(np.int64)
    cy = np.floor((pts_t[1] - pts_t[1].min()) / cpitch).astype(np.int64)
    cw, ch = int(cx.max()) + 1, int(cy.max()) + 1
    cell_sorted = cy * cw + cx
    cross = np.ones((3, 3), np.uint8)
    counts = np.empty(n)
    depth = np.empty(n)
    normals_out = np.empty((n, 3))
    for b in present:
        a, e = slot[int(b)]
        m_own = e - a
        rot = _rotation_to_z(centres[b])
        origin = pts_t[:, a:e].sum(axis=1) / m_own
        near = [bb for bb in present if centres[bb] @ centres[b] >= cos_adj and bb != b]
        if near:
            cmask = np.zeros(cw * ch, np.uint8)
            cmask[cell_sorted[a:e]] = 1
            cmask = cv2.dilate(cmask.reshape(ch, cw), cross).ravel().view(bool)
            parts = [np.arange(a, e)]
            for bb in near:
                a2, e2 = slot[int(bb)]
                parts.append(a2 + np.flatnonzero(cmask[cell_sorted[a2:e2]]))
            cand = np.concatenate(parts)
            q = rot @ (pts_t[:, cand] - origin[:, None])
        else:
            q = rot @ (pts_t[:, a:e] - origin[:, None])
        qx, qy, qz = q[0], q[1], q[2]
        lox = qx[:m_own].min() - (halo + 1) * cell_mm
        loy = qy[:m_own].min() - (halo + 1) * cell_mm
        w = int((qx[:m_own].max() + (halo + 1) * cell_mm - lox) / cell_mm) + 1
        h = int((qy[:m_own].max() + (halo + 1) * cell_mm - loy) / cell_mm) + 1
        ix = ((qx - lox) * (1.0 / cell_mm)).astype(np.int64)     # >= 0 for own points
        iy = ((qy - loy) * (1.0 / cell_mm)).astype(np.int64)
        if near:
            inb = (qx >= lox) & (ix < w) & (qy >= loy) & (iy < h)
            if not inb.all():
                keep = np.flatnonzero(inb)
                ix, iy, qx, qy, qz = ix[keep], iy[keep], qx[keep], qy[keep], qz[keep]
        flat = iy * w + ix
        ncell = w * h
        occupied = np.flatnonzero(np.bincount(flat[:m_own], minlength=ncell))
        compact = np.zeros(ncell, np.int64)
        compact[occupied] = np.arange(len(occupied))
        sums = np.empty((len(occupied), 10))
        ker = kernel.astype(_FILTER_DTYPE)
        x, y, z = qx, qy, qz
        for c, wt in enumerate((None, x, y, z, x * x, x * y, x * z, y * y, y * z, z * z)):
            g = np.bincount(flat, weights=wt, minlength=ncell).astype(_FILTER_DTYPE).reshape(h, w)
            sums[:, c] = cv2.filter2D(g, -1, ker, borderType=cv2.BORDER_CONSTANT).ravel()[occupied]
        cell = flat[:m_own]
        cnt, cen, nrm = _pca_from_sums(sums)            # centroid c in the tangent frame
        nrm[nrm[:, 2] < 0] *= -1.0                       # outward: the bin direction is +z here
        ci = compact[cell]
        idx = order[a:e]
        off = cen[ci] - q[:, :m_own].T                   # c - p, tangent frame, (m_own, 3)
        nn = nrm[ci]
        counts[idx] = cnt[ci]
        depth[idx] = -(off[:, 0] * nn[:, 0] + off[:, 1] * nn[:, 1] + off[:, 2] * nn[:, 2])
        normals_out[idx] = nn @ rot
    return counts, None, normals_out, depth



# ----------------------------------------------------------------------------------------------
# Visualisation: visibility, orthographic rasterisation, hole filling, equalisation
# ----------------------------------------------------------------------------------------------

@dataclass
class Visualisation:
    """The orthographic local-depth image of a cloud and what it was made from.

    Attributes
    ----------
    image : FingerImage, modality VISUALISED_3D; uint8 grey (ridges bright), ``mask`` (the
        finger, holes filled), ``position_map`` (H, W, 3) mm and ``normal_map`` (H, W, 3), NaN
        outside the mask.
    grey : (H, W) float64, normalised depth (eq. def_dn) per pixel before equalisation, NaN outside.
    z_map : (H, W) float64, mm, height of the surface toward the viewer, NaN outside the mask.
    observed : (H, W) bool, pixels that received at least one visible point (the rest of the
        mask is interpolated).
    origin_mm : (2,) float64, (x, y) of the centre of pixel (0, 0); ``x = x0 + col * pitch``,
        ``y = y0 - row * pitch``.
    pitch_mm : float, pixel size (25.4 / ppi).
    visible : (N,) bool, points kept by the visibility filter.
    depth : LocalDepth of the cloud, in the frame of the image.
    """

    image: FingerImage
    grey: np.ndarray
    z_map: np.ndarray
    observed: np.ndarray
    origin_mm: np.ndarray
    pitch_mm: float
    visible: np.ndarray
    depth: LocalDepth = field(repr=False)

    @property
    def mask(self) -> np.ndarray:
        return self.image.mask

    def pixel_of(self, xy_mm: np.ndarray) -> np.ndarray:
        """(M, 2) fractional (col, row) pixel coordinates of (M, 2 or 3) points (x, y in mm)."""
        p = np.asarray(xy_mm, float)
        return np.stack([(p[:, 0] - self.origin_mm[0]) / self.pitch_mm,
                         (self.origin_mm[1] - p[:, 1]) / self.pitch_mm], axis=1)


def visible_points(normals: np.ndarray, max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG) -> np.ndarray:
    """Visibility filter: True where the normal is within ``max_angle_deg`` of the direction
    toward the viewer (+z); i.e. the normal makes at most that angle with the view axis.

    Parameters
    ----------
    normals : (N, 3) unit normals, oriented outward.

    Returns
    -------
    (N,) bool.
    """
    return np.asarray(normals)[:, 2] >= np.cos(np.radians(max_angle_deg))


def visualize(cloud, radius_mm: float = DEFAULT_RADIUS_MM, ppi: float = DEFAULT_PPI, *,
              max_angle_deg: float = DEFAULT_MAX_ANGLE_DEG, equalize: str = "hist",
              depth: LocalDepth | None = None, method: str = "auto", close_mm: float = 0.3,
              margin_px: int = 4, zbuffer_mm: float = 1.5) -> Visualisation:
    """Orthographic local-depth visualisation of a cloud seen from +z (paper Sec. "3D Fingerprint
    Visualization"; Alg. 1 and the visibility / hole-filling / equalisation steps after it).

    Parameters
    ----------
    cloud : PointCloud or (N, 3) array, mm, in the view frame (viewer at +z).
    radius_mm : neighbourhood radius r for the local depth.
    ppi : output resolution (pixels per inch); the pixel is ``25.4 / ppi`` mm.
    max_angle_deg : visibility limit between a point's normal and the view axis (85 degrees).
    equalize : "hist" (histogram equalisation over the mask, the paper's), "clahe" (OpenCV CLAHE,
        clip 2.0, 8x8 tiles: more local contrast, less faithful grey levels) or "none".
    depth : a precomputed LocalDepth of the same points in this frame (e.g. rotated with
        :meth:`LocalDepth.transformed`); computed when None.
    method : local-depth method when ``depth`` is None (see :func:`local_depth`).
    close_mm : gaps in the sampling up to about twice this size are closed in the mask; holes
        enclosed by the finger are always filled.
    margin_px : empty border around the finger (pixels).
    zbuffer_mm : per pixel, only points within this distance of the front-most one are averaged
        (a closed surface shows only its front).

    Returns
    -------
    Visualisation

    Raises
    ------
    PointCloudError
        Bad cloud (see :func:`local_depth`) or no visible point.
    """
    if equalize not in ("hist", "clahe", "none"):
        raise PointCloudError(f"unknown equalisation {equalize!r}: use 'hist', 'clahe' or 'none'")
    if not (np.isfinite(ppi) and ppi > 0):
        raise PointCloudError(f"the resolution must be a positive number of pixels per inch, got {ppi}")
    points, _ = _validated_points(cloud)
    ld = depth if depth is not None else local_depth(cloud, radius_mm, method=method)
    if len(ld.depth) != len(points):
        raise PointCloudError(f"the given depth has {len(ld.depth)} values for {len(points)} points")
    visible = ld.valid & visible_points(ld.normals, max_angle_deg)
    if not visible.any():
        raise PointCloudError(f"no point faces the viewer within {max_angle_deg} degrees: "
                              "the cloud is seen edge-on or from behind; rotate it")
    pitch = MM_PER_INCH / ppi
    grey_pt = normalise_depth(ld.depth, visible)
    sel = np.flatnonzero(visible)
    px, py, pz = (points[sel, k] for k in range(3))
    x0 = px.min() - margin_px * pitch
    y0 = py.max() + margin_px * pitch
    col = np.rint((px - x0) * (1.0 / pitch)).astype(np.int64)
    row = np.rint((y0 - py) * (1.0 / pitch)).astype(np.int64)
    w = int(col.max()) + margin_px + 1
    h = int(row.max()) + margin_px + 1
    if w * h > 6e7:
        raise PointCloudError(f"the image would be {w} x {h} pixels: the cloud is {w * pitch:.0f} x "
                              f"{h * pitch:.0f} mm, far larger than a finger; check its units")
    flat = row * w + col
    # z-buffer: keep, per pixel, the points near the front-most one
    zfront = np.full(w * h, -np.inf)
    np.maximum.at(zfront, flat, pz)
    front = np.flatnonzero(pz >= zfront[flat] - zbuffer_mm)
    if len(front) < len(sel):
        sel, flat, px, py, pz = sel[front], flat[front], px[front], py[front], pz[front]
    cnt = np.bincount(flat, minlength=w * h).astype(np.float64)
    observed = (cnt > 0).reshape(h, w)
    inv_cnt = 1.0 / np.maximum(cnt, 1)
    chans = (grey_pt[sel], px, py, pz, *(ld.normals[sel, k] for k in range(3)))
    stack = np.stack([np.bincount(flat, weights=c, minlength=w * h) * inv_cnt for c in chans],
                     axis=-1).reshape(h, w, len(chans))
    mask = finger_mask(observed, close_px=max(1, int(round(close_mm / pitch))))
    stack = fill_holes(stack, observed, mask)
    nrm = stack[:, :, 4:7]
    nrm /= np.maximum(np.sqrt(nrm[:, :, 0] ** 2 + nrm[:, :, 1] ** 2 + nrm[:, :, 2] ** 2), 1e-12)[:, :, None]
    stack[~mask] = np.nan
    grey = stack[:, :, 0]
    pixels = equalize_grey(grey, mask, equalize)
    image = FingerImage(pixels, ppi=ppi, modality=ImageModality.VISUALISED_3D, mask=mask,
                        position_map=stack[:, :, 1:4].astype(np.float32),
                        normal_map=nrm.astype(np.float32))
    return Visualisation(image, grey, stack[:, :, 3].copy(), observed,
                         np.array([x0, y0]), pitch, visible, ld)


def finger_mask(observed: np.ndarray, close_px: int = 6) -> np.ndarray:
    """The finger's footprint: observed pixels, closed with a disc of ``close_px`` and with every
    enclosed hole filled; the largest connected component is kept.

    Parameters
    ----------
    observed : (H, W) bool.

    Returns
    -------
    (H, W) bool.
    """
    from scipy.ndimage import binary_fill_holes

    m = observed.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
    # pad so that closing near the border is not clipped
    pad = close_px + 1
    mp = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    mp = cv2.morphologyEx(mp, cv2.MORPH_CLOSE, k)[pad:-pad, pad:-pad]
    filled = binary_fill_holes(mp > 0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(filled.astype(np.uint8), connectivity=8)
    if n <= 2:
        return filled
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest


def fill_holes(values: np.ndarray, known: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Fill ``region & ~known`` by interpolation (the paper's hole filling).

    Narrow gaps (pixels with at least 3 known 8-neighbours around them, two passes) take the
    mean of those neighbours, as do leftover specks of up to 6 pixels; each larger hole takes a
    quadratic least-squares surface through the known pixels around it (exact for linear and
    quadratic fields); what none of these reaches takes the nearest known value.

    Parameters
    ----------
    values : (H, W, C) float64; only entries where ``known`` are used.
    known, region : (H, W) bool.

    Returns
    -------
    (H, W, C) float64: ``values`` where known, interpolated in the rest of ``region``,
    unchanged elsewhere.
    """
    from scipy.ndimage import distance_transform_edt

    out = np.array(values, dtype=np.float64, copy=True)
    have = known & region
    todo = region & ~have
    if not todo.any() or not have.any():
        return out
    # narrow gaps (sampling sparser than the pixels, dropout on the flanks): up to two passes of
    # the mean of the known 8-neighbours (linear interpolation when they surround the gap)
    box = np.ones((3, 3))
    kx = np.array([[-1.0, 0.0, 1.0]] * 3)
    for _ in range(2):
        hv = have.astype(np.float64)
        wk = cv2.filter2D(hv, -1, box, borderType=cv2.BORDER_CONSTANT)
        # the known neighbours must surround the pixel (their mean offset near 0), else the mean
        # would be a one-sided extrapolation
        ox = cv2.filter2D(hv, -1, kx, borderType=cv2.BORDER_CONSTANT) / np.maximum(wk, 1)
        oy = cv2.filter2D(hv, -1, kx.T.copy(), borderType=cv2.BORDER_CONSTANT) / np.maximum(wk, 1)
        sy, sx = np.nonzero(todo & (wk >= 3) & (np.abs(ox) <= 0.34) & (np.abs(oy) <= 0.34))
        if len(sy) == 0:
            break
        r0, r1 = max(sy.min() - 1, 0), sy.max() + 2          # only the rows that need it
        band = out[r0:r1] * hv[r0:r1, :, None]
        acc = cv2.filter2D(band, -1, box, borderType=cv2.BORDER_CONSTANT)
        if acc.ndim == 2:
            acc = acc[:, :, None]
        out[sy, sx] = acc[sy - r0, sx] / wk[sy, sx, None]
        have = have.copy()
        have[sy, sx] = True
        todo = region & ~have
    ty, tx = np.nonzero(todo)
    filled = np.full((len(ty), out.shape[2]), np.nan)
    # what is left in components of a few pixels (dropout along the flanks): plain mean of the
    # known neighbours, then larger holes by a least-squares surface each
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(todo.astype(np.uint8), connectivity=8)
    small_lab = stats[:, cv2.CC_STAT_AREA] <= 6
    small_lab[0] = False
    is_small = small_lab[labels[ty, tx]]
    if is_small.any():
        hv = have.astype(np.float64)
        wk = cv2.filter2D(hv, -1, box, borderType=cv2.BORDER_CONSTANT)
        acc = cv2.filter2D(out * hv[:, :, None], -1, box, borderType=cv2.BORDER_CONSTANT)
        if acc.ndim == 2:
            acc = acc[:, :, None]
        sy, sx = ty[is_small], tx[is_small]
        ok = wk[sy, sx] > 0
        idx = np.flatnonzero(is_small)[ok]
        filled[idx] = acc[sy[ok], sx[ok]] / wk[sy[ok], sx[ok], None]
    big = ~is_small
    if big.any():
        # larger holes, one at a time: a quadratic least-squares surface through the known pixels
        # around the hole (its rim, 2 pixels wide), exact for linear and quadratic fields
        rows_of = np.flatnonzero(big)
        labs = labels[ty[rows_of], tx[rows_of]]
        order = np.argsort(labs, kind="stable")
        rows_of, labs = rows_of[order], labs[order]
        cuts = np.flatnonzero(np.diff(labs)) + 1
        for part in np.split(rows_of, cuts):
            lab = labels[ty[part[0]], tx[part[0]]]
            x0, y0 = stats[lab, cv2.CC_STAT_LEFT], stats[lab, cv2.CC_STAT_TOP]
            x1 = x0 + stats[lab, cv2.CC_STAT_WIDTH]
            y1 = y0 + stats[lab, cv2.CC_STAT_HEIGHT]
            ya, yb, xa, xb = max(y0 - 2, 0), y1 + 2, max(x0 - 2, 0), x1 + 2
            hole = (labels[ya:yb, xa:xb] == lab).astype(np.uint8)
            ring = (cv2.dilate(hole, np.ones((5, 5), np.uint8)) > 0) & have[ya:yb, xa:xb]
            ry, rx = np.nonzero(ring)
            if len(ry) < 3:
                continue
            cx, cy, sc = rx.mean(), ry.mean(), max(float(np.ptp(rx) + np.ptp(ry)), 1.0)

            def design(xx, yy):
                u, w = (xx - cx) / sc, (yy - cy) / sc
                cols = [np.ones_like(u), u, w]
                if len(ry) >= 12:
                    cols += [u * u, u * w, w * w]
                return np.stack(cols, axis=1)

            coef = np.linalg.lstsq(design(rx + xa, ry + ya), out[ry + ya, rx + xa], rcond=None)[0]
            filled[part] = design(tx[part].astype(float), ty[part].astype(float)) @ coef
    miss = ~np.all(np.isfinite(filled), axis=1)
    if miss.any():
        _, (iy, ix) = distance_transform_edt(~have, return_indices=True)
        filled[miss] = out[iy[ty[miss], tx[miss]], ix[ty[miss], tx[miss]]]
    out[ty, tx] = filled
    return out


def equalize_grey(grey: np.ndarray, mask: np.ndarray, how: str = "hist") -> np.ndarray:
    """Grey levels in [0, 1] to uint8 with contrast enhancement over the mask; 0 outside.

    "hist": histogram equalisation computed from the mask pixels only (the background does not
    take grey levels); "clahe": OpenCV CLAHE (clip limit 2, 8x8 tiles) with the background set to
    the mask's median first; "none": linear scaling.

    Parameters
    ----------
    grey : (H, W) float, values in [0, 1] inside ``mask``.
    mask : (H, W) bool.

    Returns
    -------
    (H, W) uint8.
    """
    g = np.where(mask, np.clip(np.nan_to_num(grey, nan=0.5), 0.0, 1.0), 0.0)
    q = np.rint(g * 1023).astype(np.int64)
    out = np.zeros(grey.shape, np.uint8)
    if not mask.any():
        return out
    if how == "none":
        out[mask] = np.rint(g[mask] * 255).astype(np.uint8)
        return out
    if how == "hist":
        hist = np.bincount(q[mask], minlength=1024).astype(np.float64)
        cdf = np.cumsum(hist)
        lo = cdf[hist > 0][0]
        span = max(cdf[-1] - lo, 1.0)
        lut = np.clip(np.rint((cdf - lo) / span * 255), 0, 255).astype(np.uint8)
        out[mask] = lut[q[mask]]
        return out
    u8 = np.rint(g * 255).astype(np.uint8)
    u8[~mask] = int(np.median(u8[mask]))
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
    res = clahe.apply(u8)
    out[mask] = res[mask]
    return out
