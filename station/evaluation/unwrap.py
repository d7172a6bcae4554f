"""``fpstation eval unwrap``: visualisation and nonparametric unwrapping measured on phantom scans.

Figures per scan, against the phantom's truth: agreement with the literal Algorithm 1, ridge
polarity and contrast, distances between true minutiae against true geodesics, and the pixel-to-3D map.
"""
from __future__ import annotations

import time
from functools import lru_cache
from math import gcd

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from core.finger import FingerKind
from station.evaluation import phantom_cases

NAME = "unwrap"
HELP = ("visualise and unwrap phantom scans; depth vs literal Alg. 1, ridge correlation, "
        "geodesic and map errors, times")
#: Pairs of minutiae closer than this on the surface are not scored (a 0.03 mm localisation error
#: would be more than 1 % of their distance).
MIN_PAIR_MM = 3.0
#: A true minutia is "visible" in an image when a pixel maps within this distance of it.
VISIBLE_TOL_MM = 0.08
#: At most this many visible minutiae per scan are paired (a random subset; 300 pairs): each one
#: costs a Dijkstra run on the surface graph.
MAX_MINUTIAE = 25


def add_arguments(parser) -> None:
    """Options of the stage besides the common --seed, --n, --kind, --json."""
    parser.add_argument("--spacing", type=float, default=None,
                        help="scanner grid pitch, mm (default: the FULL phantom profile's, 0.033)")
    parser.add_argument("--radius", type=float, default=0.15, help="local-depth radius, mm (0.15)")
    parser.add_argument("--ppi", type=float, default=500.0, help="image resolution (500)")
    parser.add_argument("--reference-points", type=int, default=2000,
                        help="subsample for the literal Alg. 1 reference (default 2000)")
    parser.add_argument("--pixels", type=int, default=40000,
                        help="unwrapped pixels sampled for ridge_corr and map_err (default 40000)")


# ---------------------------------------------------------------------------- phantoms

def phantom_scans(seed: int, kind, spacing_mm: float | None = None,
                  sides: tuple = ("scan-left", "scan-right")):
    """The phantom's surface, true minutiae and scans, without its photos and contact frames.

    Uses :func:`core.phantom.simulate.phantom_surface` and the same per-part random streams as
    :func:`core.phantom.simulate.simulate_finger`, so the scans are those of
    ``simulate_finger(seed, kind)`` at the same spacing (tests check it); photos and rolls, which
    this stage does not use, are skipped.

    Returns
    -------
    (FingerSurface, SurfaceMinutiae, list of SimulatedScan)
    """
    from core.phantom import simulate as sim
    from core.phantom.scan import simulate_scan

    kind = FingerKind(kind)
    spacing = sim.FULL.scan_spacing_mm if spacing_mm is None else float(spacing_mm)
    surface, rngs = sim.phantom_surface(int(seed), kind)
    scans = [simulate_scan(surface, rngs[name], name=name, spacing_mm=spacing) for name in sides]
    return surface, surface.minutiae_3d(), scans


def _literal():
    """The literal Alg. 1 reference (station.evaluation._literal_depth, part of the package)."""
    from station.evaluation._literal_depth import literal_local_depth
    return literal_local_depth


# ---------------------------------------------------------------------------- geodesics

def _stencil(radius: int = 5) -> np.ndarray:
    """Grid steps (a, b) with gcd 1 and |a|, |b| <= radius, one of each +-pair (40 for radius 5;
    the widest angle between neighbouring directions is 11.3 degrees)."""
    steps = [(a, b) for a in range(0, radius + 1) for b in range(-radius, radius + 1)
             if (a, b) != (0, 0) and gcd(a, abs(b)) == 1 and (a > 0 or b > 0)]
    return np.array(steps, dtype=np.int64)


@lru_cache(maxsize=None)
def stencil_bias(radius: int = 5) -> float:
    """Mean ratio of shortest grid-path length to Euclidean length on a plane with this stencil,
    over uniformly distributed directions (the metrication bias that :func:`grid_geodesics`
    divides out): ~1.001 for radius 5."""
    steps = _stencil(radius).astype(float)
    dirs = np.concatenate([steps, -steps])
    ang = np.arctan2(dirs[:, 1], dirs[:, 0])
    order = np.argsort(ang)
    ang, dirs = ang[order], dirs[order]
    phi = np.linspace(-np.pi, np.pi, 3601)[:-1]
    ratios = []
    for t in phi:
        # the best path to direction t combines the two stencil directions bracketing it
        k = np.searchsorted(ang, t) % len(ang)
        d1, d2 = dirs[k - 1], dirs[k]
        target = np.array([np.cos(t), np.sin(t)])
        coef = np.linalg.solve(np.stack([d1, d2], axis=1), target)
        ratios.append(coef[0] * np.hypot(*d1) + coef[1] * np.hypot(*d2))
    return float(np.mean(ratios))


def grid_geodesics(grid_points: np.ndarray, valid: np.ndarray, nodes: np.ndarray,
                   radius: int = 5) -> np.ndarray:
    """Geodesic distances between nodes of a densely sampled surface grid (Dijkstra).

    The graph joins each valid grid node to the nodes at the steps of :func:`_stencil` (40
    directions), weighted by 3D Euclidean distance; shortest paths overestimate the geodesic by
    the stencil's metrication bias (<= 0.5 %, mean 0.12 %, :func:`stencil_bias`), which is
    divided out. On a cylinder this reproduces helix lengths to within 0.4 % (tests).

    Parameters
    ----------
    grid_points : (H, W, 3) surface points, mm, sampled about isotropically (e.g. a regular
        grid of near-isometric skin coordinates at 0.1 mm).
    valid : (H, W) bool.
    nodes : (K, 2) int (row, col) of the sources/targets.

    Returns
    -------
    (K, K) float64, mm (inf where not connected).
    """
    h, w = valid.shape
    ids = np.full((h, w), -1, np.int64)
    ids[valid] = np.arange(int(valid.sum()))
    flat_pts = grid_points[valid]
    rows, cols, wts = [], [], []
    rr, cc = np.nonzero(valid)
    for a, b in _stencil(radius):
        r2, c2 = rr + a, cc + b
        ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        ok[ok] &= valid[r2[ok], c2[ok]]
        i = ids[rr[ok], cc[ok]]
        j = ids[r2[ok], c2[ok]]
        rows.append(i)
        cols.append(j)
        wts.append(np.linalg.norm(flat_pts[i] - flat_pts[j], axis=1))
    n = len(flat_pts)
    i, j, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    graph = coo_matrix((np.concatenate([wt, wt]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                       shape=(n, n)).tocsr()
    src = ids[nodes[:, 0], nodes[:, 1]]
    dist = dijkstra(graph, directed=True, indices=src)
    return dist[:, src] / stencil_bias(radius)


def surface_geodesics(surface, u: np.ndarray, w: np.ndarray, spacing_mm: float = 0.1,
                      margin_mm: float = 2.0) -> np.ndarray:
    """True geodesic distances (mm) between skin points (u, w) on the phantom's base surface.

    The base (ridge-free) surface is sampled on a regular (u, w) grid of ``spacing_mm`` covering
    the points plus a margin; (u, w) are arc lengths (exact across, first order along the pad),
    so the samples are near-isotropic and :func:`grid_geodesics` applies. The ridge relief is left
    out on purpose: skin distance is measured along the skin, not up and down each ridge (which
    adds 1-2 % that no 2D print shows).
    """
    u0, u1 = u.min() - margin_mm, u.max() + margin_mm
    w0, w1 = max(w.min() - margin_mm, 0.0), w.max() + margin_mm
    uu = np.arange(u0, u1 + spacing_mm, spacing_mm)
    ww = np.arange(w0, w1 + spacing_mm, spacing_mm)
    gu, gw = np.meshgrid(uu, ww)
    valid = surface.on_surface(gu, gw)
    pts = surface.point_at(gu, gw, with_relief=False)
    nodes = np.stack([np.rint((w - w0) / spacing_mm), np.rint((u - u0) / spacing_mm)], 1).astype(np.int64)
    # snap the points onto the grid nodes exactly (their own skin coordinates): <= 0.07 mm shift,
    # measured separately as the rounding of the node; pairs are >= 3 mm apart
    valid[nodes[:, 0], nodes[:, 1]] = True
    return grid_geodesics(pts, valid, nodes)


# ---------------------------------------------------------------------------- images

def locate_in_image(image, points: np.ndarray, tol_mm: float = VISIBLE_TOL_MM) -> np.ndarray:
    """Sub-pixel (col, row) of 3D points in an image through its position map; NaN where no pixel
    maps within ``tol_mm`` (the point is not visible in the image).

    The nearest pixel by 3D position, refined by one least-squares step on the local Jacobian of
    the position map (central differences).

    Parameters
    ----------
    image : FingerImage with a position map (same frame as ``points``).
    points : (M, 3) mm.

    Returns
    -------
    (M, 2) float64.
    """
    pm = image.position_map.astype(np.float64)
    m = image.foreground & np.all(np.isfinite(pm), axis=2)
    rr, cc = np.nonzero(m)
    out = np.full((len(points), 2), np.nan)
    if len(rr) == 0 or len(points) == 0:
        return out
    tree = cKDTree(pm[rr, cc])
    dist, k = tree.query(points)
    h, w = m.shape
    for i in np.flatnonzero(dist < tol_mm):   # a few dozen minutiae
        r, c = rr[k[i]], cc[k[i]]
        if 0 < r < h - 1 and 0 < c < w - 1 and m[r, c - 1] and m[r, c + 1] and m[r - 1, c] and m[r + 1, c]:
            jac = np.stack([(pm[r, c + 1] - pm[r, c - 1]) / 2, (pm[r + 1, c] - pm[r - 1, c]) / 2], axis=1)
            step = np.linalg.lstsq(jac, points[i] - pm[r, c], rcond=None)[0]
            step = np.clip(step, -1.0, 1.0)
            out[i] = (c + step[0], r + step[1])
        else:
            out[i] = (c, r)
    return out


def _pair_errors(img_xy: np.ndarray, pitch_mm: float, geo: np.ndarray) -> np.ndarray:
    """|image distance (mm) - geodesic| / geodesic for the located pairs >= MIN_PAIR_MM apart."""
    d_img = np.hypot(img_xy[:, None, 0] - img_xy[None, :, 0], img_xy[:, None, 1] - img_xy[None, :, 1])
    d_img = d_img * pitch_mm
    iu = np.triu_indices(len(img_xy), k=1)
    d, g = d_img[iu], geo[iu]
    ok = np.isfinite(d) & np.isfinite(g) & (g >= MIN_PAIR_MM)
    return np.abs(d[ok] - g[ok]) / g[ok]


def measure_scan(scan, surface, minutiae, *, radius_mm=0.15, ppi=500.0, reference_points=2000,
                 pixels=40000, seed=0) -> dict:
    """All figures of one scan (see the module docstring)."""
    from core.unwrap import unwrap
    from core.visualize import local_depth, visualize

    cloud = scan.cloud
    t0 = time.perf_counter()
    ld = local_depth(cloud, radius_mm)
    vis = visualize(cloud, radius_mm, ppi, depth=ld)
    t1 = time.perf_counter()
    uw = unwrap(vis)
    t2 = time.perf_counter()
    rng = np.random.default_rng(seed)
    pts = cloud.points
    # agreement with the literal Algorithm 1
    index = rng.choice(len(pts), min(reference_points, len(pts)), replace=False)
    ref = _literal()(pts, radius_mm, index)
    depth_corr = float(np.corrcoef(ref, ld.depth[index])[0, 1])
    # ridge polarity / contrast and the pixel-to-3D map, on sampled unwrapped pixels
    inv = scan.pose.inverse()
    img = uw.image
    rr, cc = np.nonzero(img.foreground)
    pick = rng.choice(len(rr), min(pixels, len(rr)), replace=False)
    p_scan = img.position_map[rr[pick], cc[pick]].astype(np.float64)
    loc = surface.locate(inv.apply(p_scan))
    on = loc.on_surface
    ridge_corr = float(np.corrcoef(img.pixels[rr[pick], cc[pick]][on].astype(float), loc.relief_mm[on])[0, 1])
    map_err = float(np.percentile(np.abs(loc.distance_mm[on]), 95))
    vr, vc = np.nonzero(vis.image.foreground)
    vpick = rng.choice(len(vr), min(pixels, len(vr)), replace=False)
    vloc = surface.locate(inv.apply(vis.image.position_map[vr[vpick], vc[vpick]].astype(np.float64)))
    map_err_view = float(np.percentile(np.abs(vloc.distance_mm[vloc.on_surface]), 95))
    # distances between true minutiae: unwrapped and orthographic images against geodesics
    m_scan = scan.pose.apply(minutiae.positions)
    in_unw = locate_in_image(img, m_scan)
    in_vis = locate_in_image(vis.image, m_scan)
    seen = np.all(np.isfinite(in_unw), axis=1) & np.all(np.isfinite(in_vis), axis=1)
    geo_err = ortho_err = np.array([])
    if seen.sum() >= 2:
        s = np.flatnonzero(seen)
        if len(s) > MAX_MINUTIAE:
            s = np.sort(rng.choice(s, MAX_MINUTIAE, replace=False))
        geo = surface_geodesics(surface, minutiae.u[s], minutiae.w[s])
        geo_err = _pair_errors(in_unw[s], uw.pitch_mm, geo)
        ortho_err = _pair_errors(in_vis[s], vis.pitch_mm, geo)
    med = lambda a: float(np.median(a)) if len(a) else float("nan")  # noqa: E731
    return {
        "points": len(pts),
        "depth_corr_reference": depth_corr,
        "ridge_corr": ridge_corr,
        "geodesic_rel_err_median": med(geo_err),
        "ortho_rel_err_median": med(ortho_err),
        "pairs": int(len(geo_err)),
        "minutiae_visible": int(seen.sum()),
        "map_err_mm_p95": map_err,
        "map_err_view_mm_p95": map_err_view,
        "seconds_visualize": t1 - t0,
        "seconds_unwrap": t2 - t1,
        "view_px": list(vis.image.shape),
        "unwrapped_px": list(img.shape),
        "_geo_errs": geo_err,
        "_ortho_errs": ortho_err,
    }


def run(args, progress) -> dict:
    """Measure both scans of each phantom; medians over scans, pair errors pooled over pairs."""
    per_scan = []
    labels = []
    for seed, kind in phantom_cases(args, progress):
        surface, minutiae, scans = phantom_scans(seed, kind, args.spacing)
        for scan in scans:
            fig = measure_scan(scan, surface, minutiae, radius_mm=args.radius, ppi=args.ppi,
                               reference_points=args.reference_points, pixels=args.pixels, seed=seed)
            progress(f"  {scan.name}: {fig['points']} points, depth corr {fig['depth_corr_reference']:.3f}, "
                     f"ridge corr {fig['ridge_corr']:.3f}, geodesic err {fig['geodesic_rel_err_median']:.4f} "
                     f"(ortho {fig['ortho_rel_err_median']:.4f}), map p95 {fig['map_err_mm_p95']:.4f} mm")
            per_scan.append(fig)
            labels.append(f"{seed}:{kind.value}:{scan.name}")
    # medians over scans, except the pair errors: pooled over all pairs of all scans
    keys = ["depth_corr_reference", "ridge_corr", "map_err_mm_p95", "map_err_view_mm_p95",
            "seconds_visualize", "seconds_unwrap"]
    out = {"scans": len(per_scan), "points": float(np.median([f["points"] for f in per_scan]))}
    geo = np.concatenate([f.pop("_geo_errs") for f in per_scan])
    ortho = np.concatenate([f.pop("_ortho_errs") for f in per_scan])
    out["geodesic_rel_err_median"] = float(np.median(geo)) if len(geo) else float("nan")
    out["ortho_rel_err_median"] = float(np.median(ortho)) if len(ortho) else float("nan")
    out["geodesic_rel_err_p90"] = float(np.percentile(geo, 90)) if len(geo) else float("nan")
    for key in keys:
        vals = np.array([f[key] for f in per_scan], float)
        out[key] = float(np.nanmedian(vals)) if np.isfinite(vals).any() else float("nan")
    out["depth_corr_reference_min"] = float(np.min([f["depth_corr_reference"] for f in per_scan]))
    out["ridge_corr_min"] = float(np.min([f["ridge_corr"] for f in per_scan]))
    out["map_err_mm_p95_max"] = float(np.max([f["map_err_mm_p95"] for f in per_scan]))
    out["pairs_total"] = int(sum(f["pairs"] for f in per_scan))
    out["geodesic_over_ortho"] = out["geodesic_rel_err_median"] / out["ortho_rel_err_median"] \
        if out["ortho_rel_err_median"] > 0 else float("nan")
    out["per_scan"] = {lab: {k: f[k] for k in ("points", "depth_corr_reference", "ridge_corr",
                                                "geodesic_rel_err_median", "ortho_rel_err_median",
                                                "map_err_mm_p95", "pairs")}
                       for lab, f in zip(labels, per_scan)}
    return out
