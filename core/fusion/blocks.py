"""Correspondences from ridge blocks: after a rough alignment, blocks of one scan's relief are
found in the other's by correlation in the mosaic view and lifted to 3D pairs.

Used by the fallback after its global step (and it tolerates a rough fit off by 1-2 mm and a few
degrees); the pairs go through the same RANSAC + Kabsch fit as minutia pairs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fusion.coarse import RigidFit, coarse_rigid_fit
from core.fusion.correspondences import Correspondences, sample_position_map
from core.fusion.projection import bisector_frame, project, shared_grid
from core.fusion.ridges import RIDGE_SMOOTH_MM, RIDGE_WINDOW_MM, fill_gaps, match_blocks, normalise_ridges
from core.fusion import transforms
from core.pose import Pose

#: Block matching grid: pixel size, block size, grid step (mm); the relief is normalised over
#: a window of 0.3 mm.
BLOCK_PITCH_MM = 0.05
BLOCK_MM = 3.2
STRIDE_MM = 1.2
#: Blocks whose correlation peak is below this are not used.
MIN_BLOCK_NCC = 0.15


@dataclass(frozen=True)
class ScanGeometry:
    """What the fallback needs of one scan: points, unit normals, local depth (its own frame, mm)."""

    points: np.ndarray
    normals: np.ndarray
    depth: np.ndarray


def block_correspondences(left: ScanGeometry, right: ScanGeometry, init: Pose, *,
                          search_mm: float = 1.5) -> Correspondences:
    """3D pairs of ridge blocks of the left scan found in the right one, after ``init``.

    Both scans are projected in the mosaic view of ``init`` (pixel 0.05 mm); the left scan's
    normalised relief is cut in 3.2 mm blocks every 1.2 mm and each is searched within
    ``search_mm`` in the right scan's relief; a block's centre and its match become a 3D pair
    through the two position maps.

    Returns
    -------
    Correspondences (source = right frame, target = left frame; weights = peak NCC).
    """
    view = bisector_frame(init, left.points.mean(axis=0))
    view_r = view @ init
    pa, pb = transforms.apply(view, left.points), transforms.apply(view_r, right.points)
    grid = shared_grid([pa, pb], BLOCK_PITCH_MM)
    ma = project(pa, transforms.rotate(view, left.normals), left.depth, grid)
    mb = project(pb, transforms.rotate(view_r, right.normals), right.depth, grid)
    da, ka = fill_gaps(ma.depth, ma.observed)
    db, kb = fill_gaps(mb.depth, mb.observed)
    pos_a, _ = fill_gaps(ma.position, ma.observed)
    pos_b, _ = fill_gaps(mb.position, mb.observed)
    sigma, smooth = RIDGE_WINDOW_MM / BLOCK_PITCH_MM, RIDGE_SMOOTH_MM / BLOCK_PITCH_MM
    centres, matches, peak = match_blocks(
        normalise_ridges(da, ka, sigma, smooth), ka, normalise_ridges(db, kb, sigma, smooth), kb,
        block_px=int(round(BLOCK_MM / BLOCK_PITCH_MM)), stride_px=int(round(STRIDE_MM / BLOCK_PITCH_MM)),
        search_px=int(round(search_mm / BLOCK_PITCH_MM)))
    good = peak >= MIN_BLOCK_NCC
    a3 = sample_position_map(pos_a, centres[good])
    b3 = sample_position_map(pos_b, matches[good])
    ok = np.all(np.isfinite(a3), axis=1) & np.all(np.isfinite(b3), axis=1)
    target = transforms.apply(view.inverse(), a3[ok])
    source = transforms.apply(view_r.inverse(), b3[ok])
    return Correspondences(source, target, peak[good][ok], np.zeros((int(ok.sum()), 2), np.int64), 0.0)


def refine_with_blocks(left: ScanGeometry, right: ScanGeometry, init: Pose, *, method: str,
                       searches_mm=(1.5, 0.6), threshold_mm: float = 0.25, seed: int = 0) -> RigidFit | None:
    """Improve a rough alignment by ridge blocks: match, fit (RANSAC + Kabsch), repeat with a
    smaller search.

    Parameters
    ----------
    left, right : ScanGeometry of the two scans.
    init : Pose, the rough right -> left alignment.
    method : name the returned fit carries (e.g. "ridge", "fpfh-ransac").
    searches_mm : search radius of each round, mm.
    threshold_mm : RANSAC inlier distance, mm.

    Returns
    -------
    RigidFit (its inliers are those of the last round), or None when a round finds no fit.
    """
    pose, fit = init, None
    for search in searches_mm:
        corr = block_correspondences(left, right, pose, search_mm=search)
        fit = coarse_rigid_fit(corr, threshold_mm=threshold_mm, seed=seed)
        if fit is None:
            return None
        pose = fit.pose
    return RigidFit(fit.pose, fit.inliers, fit.residual_mm, method)
