"""The 3D finger as contactless registration sees it: its unwrapped image, minutiae with 3D points.

Made once per cloud (``prepare_reference``) and reused for every photo of the finger.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import PipelineError
from core.minutia import minutiae_to_array
from core.minutiae import build_template, get_extractor
from core.minutiae.mcc import MCCTemplate
from core.minutiae.orientation import orientation_field
from core.minutiae.photo import normalise_contrast
from core.pointcloud import PointCloud
from core.views import Rendering, generic_view

#: Step (pixels of the unwrapped image) along a minutia's direction to the point whose
#: projection gives the minutia's direction in a photo.
DIRECTION_STEP_PX = 4.0


@dataclass(frozen=True, eq=False)
class Reference3D:
    """A 3D finger ready to register photos against.

    Attributes
    ----------
    rendering : Rendering of the cloud (its generic view and unwrapping).
    minutiae : (M, 5) minutiae of the unwrapped image (x, y px at 500 ppi, direction, type,
        quality), only those with a 3D point.
    points : (M, 3) their 3D points, cloud frame, mm.
    ahead : (M, 3) the 3D points :data:`DIRECTION_STEP_PX` along each minutia's direction.
    normals : (M, 3) unit outward surface normals at the minutiae, cloud frame.
    template : MCCTemplate of ``minutiae`` (500 ppi).
    period_px : ridge period of the unwrapped image (pixels at its ppi).
    position_map : (H, W, 3) float32 cloud-frame point of every unwrapped pixel (NaN outside).
    normal_map : (H, W, 3) float32 cloud-frame unit normals (NaN outside).
    mask : (H, W) bool.
    width_mm : the finger's width across its long axis (the cloud's second principal extent).
    ridges : (H, W) float32 the unwrapped image's ridges, shading removed, about unit variance
        (bright ridges), 0 outside the mask.
    coherence : (H, W) float32 ridge orientation coherence of ``ridges``.
    ridge_normal : (H, W, 2) float32 unit vector (col, row) across the ridges.
    """

    rendering: Rendering
    minutiae: np.ndarray
    points: np.ndarray
    ahead: np.ndarray
    normals: np.ndarray
    template: MCCTemplate
    period_px: float
    position_map: np.ndarray
    normal_map: np.ndarray
    mask: np.ndarray
    width_mm: float
    ridges: np.ndarray
    coherence: np.ndarray
    ridge_normal: np.ndarray

    @property
    def image(self):
        """The unwrapped FingerImage (modality UNWRAPPED_3D, bright ridges)."""
        return self.rendering.unwrapped.image

    def subsampled(self, factor: int) -> "_MapView":
        """Every ``factor``-th pixel's mask, position and normal maps (for fast projections)."""
        return _MapView(self.mask[::factor, ::factor], self.position_map[::factor, ::factor],
                        self.normal_map[::factor, ::factor])


@dataclass(frozen=True, eq=False)
class _MapView:
    """The per-pixel maps of a Reference3D on a coarser grid."""

    mask: np.ndarray
    position_map: np.ndarray
    normal_map: np.ndarray


def prepare_reference(cloud, *, rendering: Rendering | None = None, extractor=None) -> Reference3D:
    """Render, unwrap and extract the 3D finger once for all its photos.

    Parameters
    ----------
    cloud : PointCloud (mm) in the frame the cameras are estimated in (a fused finger, or a scan).
    rendering : its generic view when already made (the pipeline's unwrap stage keeps it).
    extractor : minutiae extractor (default ``get_extractor("fpstation")``).

    Returns
    -------
    Reference3D

    Raises
    ------
    PipelineError
        The unwrapped image has fewer than 6 minutiae with a 3D point (nothing to register to).
    """
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud, float))
    rendering = rendering if rendering is not None else generic_view(cloud)
    image = rendering.unwrapped.image
    res = (extractor or get_extractor("fpstation")).extract(image)
    m = minutiae_to_array(res.minutiae)
    pos = rendering.positions_in_cloud_frame(image.position_map).astype(np.float32)
    nrm = (image.normal_map @ rendering.pose.rotation).astype(np.float32)
    mask = image.foreground & np.all(np.isfinite(pos), axis=2)
    h, w = mask.shape

    def at(xy):
        c = np.clip(np.rint(xy[:, 0]).astype(np.int64), 0, w - 1)
        r = np.clip(np.rint(xy[:, 1]).astype(np.int64), 0, h - 1)
        return c, r

    c, r = at(m[:, :2])
    step = np.stack([np.cos(m[:, 2]), -np.sin(m[:, 2])], axis=1) * DIRECTION_STEP_PX
    ca, ra = at(m[:, :2] + step)
    keep = mask[r, c] & mask[ra, ca]
    if keep.sum() < 6:
        raise PipelineError(f"the 3D finger's unwrapped image has {int(keep.sum())} minutiae with a 3D "
                            "point; at least 6 are needed to register a photo (check the cloud)")
    m, c, r, ca, ra = m[keep], c[keep], r[keep], ca[keep], ra[keep]
    pts = cloud.points - cloud.points.mean(axis=0)
    spread = np.sqrt(np.linalg.eigvalsh(np.cov(pts.T)))
    template = build_template(m, ppi=image.ppi)
    period = float(res.period) if np.isfinite(res.period) else 9.25
    ridges = normalise_contrast(image.pixels.astype(np.float32), mask, period)
    theta, coh = orientation_field(ridges, 1.0, 0.7 * period)
    normal = np.stack([np.cos(theta + np.pi / 2), np.sin(theta + np.pi / 2)], axis=-1).astype(np.float32)
    return Reference3D(rendering, m, pos[r, c].astype(np.float64), pos[ra, ca].astype(np.float64),
                       nrm[r, c].astype(np.float64), template, period, pos, nrm, mask,
                       float(4.0 * spread[1]), ridges, coh, normal)
