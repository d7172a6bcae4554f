"""2D minutia correspondences lifted to 3D point pairs (paper: "Minutia Correspondence Extraction").

Each scan is unwrapped, its minutiae extracted and described by MCC cylinders; spectral matching
pairs them, and every pair becomes a 3D pair through the two unwrapped images' pixel-to-3D maps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.image import DEFAULT_PPI
from core.minutia import Minutia, minutiae_to_array
from core.minutiae import MCCTemplate, build_template, get_extractor
from core.minutiae.match import DEFAULT_MATCH, MatchParams, match
from core.pointcloud import PointCloud
from core.pose import Pose
from core.unwrap import unwrap
from core.views import Rendering
from core.visualize import DEFAULT_RADIUS_MM, local_depth, visualize


@dataclass(frozen=True, eq=False)
class ScanFeatures:
    """One scan's generic rendering, its minutiae and their 3D positions.

    Attributes
    ----------
    rendering : core.views.Rendering in the scan's own frame (local depth, visualisation,
        unwrapped image with its pixel-to-3D map).
    minutiae : list of Minutia, pixels of the unwrapped image.
    template : MCCTemplate of those minutiae (at the image's ppi).
    points : (M, 3) float64, scan-frame position of each minutia, mm (NaN where the map has none).
    reason : why the extractor found few or no minutiae, or None.
    """

    rendering: Rendering
    minutiae: list[Minutia]
    template: MCCTemplate
    points: np.ndarray
    reason: str | None


@dataclass(frozen=True, eq=False)
class Correspondences:
    """3D point pairs induced by 2D minutia correspondences (the paper's P and Q).

    Attributes
    ----------
    source : (K, 3) float64, points of the right (moving) scan, its frame, mm.
    target : (K, 3) float64, the corresponding points of the left (reference) scan, mm.
    weights : (K,) float64, spectral-matching weight of each pair (principal eigenvector).
    pairs : (K, 2) int, indices into the left and right minutiae lists.
    score : MCC global similarity of the two templates, [0, 1].
    """

    source: np.ndarray
    target: np.ndarray
    weights: np.ndarray
    pairs: np.ndarray
    score: float

    def __len__(self) -> int:
        return len(self.source)


def sample_position_map(position_map: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W, 3) position map at (M, 2) fractional (x, y) pixels.

    A sample is NaN unless all four surrounding pixels have a position (no blending across the
    border or into a hole).

    Returns
    -------
    (M, 3) float64, mm.
    """
    pm = np.asarray(position_map, np.float64)
    h, w = pm.shape[:2]
    xy = np.asarray(xy, float).reshape(-1, 2)
    x = np.clip(xy[:, 0], 0.0, w - 1.001)
    y = np.clip(xy[:, 1], 0.0, h - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]
    out = ((pm[y0, x0] * (1 - ax) + pm[y0, x0 + 1] * ax) * (1 - ay)
           + (pm[y0 + 1, x0] * (1 - ax) + pm[y0 + 1, x0 + 1] * ax) * ay)
    outside = (xy[:, 0] < 0) | (xy[:, 0] > w - 1) | (xy[:, 1] < 0) | (xy[:, 1] > h - 1)
    out[outside] = np.nan
    return out


def render_scan(cloud: PointCloud, *, radius_mm: float = DEFAULT_RADIUS_MM,
                ppi: float = DEFAULT_PPI) -> Rendering:
    """The generic rendering of a scan in its own frame (local depth, visualisation, unwrapping):
    ``core.views.generic_view(cloud)`` without moving the cloud by the identity pose (which costs
    two (N, 3) matrix products and changes nothing)."""
    depth = local_depth(cloud, radius_mm)
    view = visualize(cloud, radius_mm, ppi, depth=depth)
    return Rendering(Pose(), view, unwrap(view), depth)


def scan_features(rendering: Rendering, *, extractor: str = "fpstation") -> ScanFeatures:
    """Extract the minutiae of a scan's unwrapped image and lift them to 3D.

    Parameters
    ----------
    rendering : core.views.Rendering of one scan (see :func:`render_scan`).
    extractor : name of the minutiae extractor (core.minutiae.get_extractor).

    Returns
    -------
    ScanFeatures
    """
    image = rendering.unwrapped.image
    options = {"keep_maps": False} if extractor == "fpstation" else {}
    result = get_extractor(extractor, **options).extract(image)
    arr = minutiae_to_array(result.minutiae)
    pos = sample_position_map(image.position_map, arr[:, :2])
    points = rendering.positions_in_cloud_frame(pos.reshape(-1, 1, 3)).reshape(-1, 3)
    return ScanFeatures(rendering, list(result.minutiae), build_template(result.minutiae, image.ppi),
                        points, result.reason)


def minutia_correspondences(left: ScanFeatures, right: ScanFeatures,
                            params: MatchParams = DEFAULT_MATCH) -> Correspondences:
    """Match the two scans' templates once (MCC score and spectral correspondences) and keep the
    pairs whose both minutiae have a 3D position.

    Returns
    -------
    Correspondences (source = right scan, target = left scan).
    """
    result = match(left.template, right.template, q=params)
    pairs = np.asarray(result.pairs, np.int64).reshape(-1, 2)
    target = left.points[pairs[:, 0]] if len(pairs) else np.zeros((0, 3))
    source = right.points[pairs[:, 1]] if len(pairs) else np.zeros((0, 3))
    ok = np.all(np.isfinite(source), axis=1) & np.all(np.isfinite(target), axis=1)
    return Correspondences(source[ok], target[ok], np.asarray(result.weights, float)[ok], pairs[ok],
                           float(result.score))
