"""The 3D gallery finger of a contact registration: its depth, generic view, minutiae, and views at a pose.

Local depth once per cloud; the generic unwrapping and its template once per finger; near-contact views per pose.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError, PipelineError
from core.image import DEFAULT_PPI
from core.minutiae import MCCTemplate, build_template, get_extractor
from core.minutiae.blas_threads import single_threaded_blas
from core.minutiae.extractor import ExtractionResult, MinutiaeExtractor
from core.pointcloud import PointCloud
from core.pose import Pose
from core.unwrap import unwrap
from core.views import Rendering, generic_view
from core.visualize import LocalDepth, local_depth, visualize

#: Points farther than this behind the front-most point (along the view axis) are left out of a
#: view at a contact pose: a finger presses 0.3-2.5 mm into the platen, and the unwrapped image
#: needs a margin around the contact region for the final alignment.
NEAR_CONTACT_DEPTH_MM = 3.0
#: The front-most point is this percentile of the heights (one stray point does not move it).
FRONT_PERCENTILE = 99.95


@dataclass(frozen=True, eq=False)
class GalleryFinger:
    """A 3D finger prepared for contact registration.

    Attributes
    ----------
    cloud : PointCloud, mm, in its own frame (the "cloud frame" of every pose here).
    depth : LocalDepth of the cloud in that frame (computed once, carried to every view).
    generic : Rendering of the generic view (core.views.generic_view).
    extraction : ExtractionResult of the generic unwrapped image.
    template : MCCTemplate of those minutiae.
    seconds : wall-clock seconds of ``general_unwrapping`` (local depth + generic view) and
        ``feature_extraction`` (generic minutiae and template).
    cpu_seconds : the same in CPU seconds (time.process_time).
    """

    cloud: PointCloud
    depth: LocalDepth
    generic: Rendering
    extraction: ExtractionResult
    template: MCCTemplate
    seconds: dict = field(default_factory=dict)
    cpu_seconds: dict = field(default_factory=dict)


def prepare_gallery(cloud: PointCloud, *, depth: LocalDepth | None = None, frame: str = "cloud",
                    ppi: float = DEFAULT_PPI, extractor: MinutiaeExtractor | None = None,
                    depth_seconds: tuple[float, float] = (0.0, 0.0)) -> GalleryFinger:
    """Local depth, generic unwrapping and generic minutiae of a 3D finger.

    Parameters
    ----------
    cloud : PointCloud, mm (a fused finger or one scan).
    depth : its LocalDepth when already known (e.g. computed per scan before fusing).
    frame : generic frame, "cloud" or "principal" (core.views.GENERIC_FRAMES).
    ppi : resolution of every image, pixels per inch.
    extractor : minutiae extractor (default: fpstation's).
    depth_seconds : (wall, CPU) seconds already spent on ``depth`` when it is given (counted in
        the general unwrapping's time).

    Raises
    ------
    PipelineError
        The generic unwrapped image has no minutiae.
    """
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud, float))
    with single_threaded_blas():
        return _prepare(cloud, depth, frame, ppi, extractor, depth_seconds)


def _prepare(cloud, depth, frame, ppi, extractor, depth_seconds) -> GalleryFinger:
    """The body of :func:`prepare_gallery`."""
    ex = extractor or get_extractor("fpstation", keep_maps=False)
    t0, c0 = time.perf_counter() - depth_seconds[0], time.process_time() - depth_seconds[1]
    ld = depth if depth is not None else local_depth(cloud)
    generic = generic_view(cloud, frame=frame, depth=ld, ppi=ppi)
    t1, c1 = time.perf_counter(), time.process_time()
    res = ex.extract(generic.unwrapped.image)
    if not res.minutiae:
        raise PipelineError(f"the generic unwrapped image of the 3D finger has no minutiae "
                            f"({res.reason}); check the cloud's resolution and coverage")
    tpl = build_template(res.minutiae, ppi)
    t2, c2 = time.perf_counter(), time.process_time()
    return GalleryFinger(cloud, ld, generic, res, tpl,
                         {"general_unwrapping": t1 - t0, "feature_extraction": t2 - t1},
                         {"general_unwrapping": c1 - c0, "feature_extraction": c2 - c1})


def lift(rendering: Rendering, xy_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3D points and normals (cloud frame) under pixels of a rendering's unwrapped image.

    Parameters
    ----------
    rendering : Rendering.
    xy_px : (N, 2) pixel positions (col, row) in its unwrapped image.

    Returns
    -------
    points (N, 3) mm, normals (N, 3), ok (N,) bool (False outside the image's mask: NaN rows).
    """
    img = rendering.unwrapped.image
    xy = np.asarray(xy_px, float).reshape(-1, 2)
    h, w = img.shape
    c = np.rint(xy[:, 0]).astype(np.int64)
    r = np.rint(xy[:, 1]).astype(np.int64)
    inb = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    c, r = np.clip(c, 0, w - 1), np.clip(r, 0, h - 1)
    pos = img.position_map[r, c].astype(np.float64)
    nrm = img.normal_map[r, c].astype(np.float64)
    ok = inb & np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(nrm), axis=1)
    inv = rendering.pose.inverse()
    pts = np.full((len(xy), 3), np.nan)
    nrs = np.full((len(xy), 3), np.nan)
    pts[ok] = inv.apply(pos[ok])
    nrs[ok] = inv.apply_to_vectors(nrm[ok])
    return pts, nrs, ok


@dataclass(frozen=True, eq=False)
class MovedFinger:
    """The near-contact part of a gallery finger moved to a contact pose (the paper's "3D rigid
    transformation" step).

    Attributes
    ----------
    pose : Pose, the rotation used (translation 0, scale 1), cloud -> view.
    index : (M,) indices of the gallery points kept.
    cloud : PointCloud of those points in the view frame, mm.
    depth : their LocalDepth in the view frame.
    depth_in_cloud : their LocalDepth in the cloud frame.
    """

    pose: Pose
    index: np.ndarray
    cloud: PointCloud
    depth: LocalDepth
    depth_in_cloud: LocalDepth


def near_contact_points(gallery: GalleryFinger, rotation: np.ndarray,
                        depth_mm: float = NEAR_CONTACT_DEPTH_MM) -> np.ndarray:
    """Indices of the cloud points within ``depth_mm`` of the front-most one at a rotation."""
    z = gallery.cloud.points @ np.asarray(rotation, float)[2]
    front = float(np.percentile(z, FRONT_PERCENTILE))
    return np.flatnonzero(z >= front - depth_mm)


def move_to_pose(gallery: GalleryFinger, pose: Pose,
                 depth_mm: float = NEAR_CONTACT_DEPTH_MM) -> MovedFinger:
    """Rotate the gallery cloud to ``pose`` (its rotation only) and keep the part that can
    touch the platen (:func:`near_contact_points`).

    Raises
    ------
    PipelineError
        Almost nothing of the finger faces the platen at that pose.
    """
    rot = Pose(pose.rotation)
    idx = near_contact_points(gallery, rot.rotation, depth_mm)
    if len(idx) < 100:
        raise PipelineError("the 3D finger shows almost nothing to the platen at this pose")
    ld = gallery.depth
    sub = LocalDepth(ld.depth[idx], ld.normals[idx],
                     None if ld.centroids is None else ld.centroids[idx], ld.counts[idx],
                     ld.valid[idx], ld.radius_mm, ld.method)
    return MovedFinger(rot, idx, PointCloud(rot.apply(gallery.cloud.points[idx])),
                       sub.transformed(rot), sub)


def unwrap_moved(moved: MovedFinger, ppi: float = DEFAULT_PPI) -> Rendering:
    """The pose-aware unwrapping: visualise and unwrap a moved finger (its depth carried, not
    recomputed).

    Returns
    -------
    Rendering whose ``pose`` is the rotation used.

    Raises
    ------
    PipelineError
        The finger cannot be seen or unwrapped at that pose.
    """
    try:
        vis = visualize(moved.cloud, moved.depth.radius_mm, ppi, depth=moved.depth)
        unwrapped = unwrap(vis)
    except PipelineError:
        raise
    except InputError as exc:     # e.g. a view edge-on: the pose, not the input, is at fault
        raise PipelineError(f"the 3D finger cannot be unwrapped at this pose: {exc}") from exc
    return Rendering(moved.pose, vis, unwrapped, moved.depth_in_cloud)
