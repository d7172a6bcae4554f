"""Views of a 3D finger for visualisation and unwrapping: the generic view and a view at a pose.

Both compute the local depth once in the cloud's own frame (it is rotation-invariant), rotate the
cloud (and its normals) into the view frame, then visualise (viewer at +z) and unwrap.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import PointCloudError
from core.image import DEFAULT_PPI
from core.pointcloud import PointCloud
from core.pose import Pose
from core.unwrap import Unwrapping, unwrap
from core.visualize import DEFAULT_RADIUS_MM, LocalDepth, Visualisation, local_depth, visualize

#: Frames of the generic view: "cloud" (the cloud's own frame; for a scan, its scanner frame,
#: which already looks along -z) or "principal" (axes from PCA, see :func:`principal_pose`).
GENERIC_FRAMES = ("cloud", "principal")


@dataclass
class Rendering:
    """A cloud seen in one view: the pose used, the orthographic visualisation, the unwrapping.

    Attributes
    ----------
    pose : Pose, cloud frame -> view frame (the viewer at +z of the view frame).
    view : Visualisation (modality VISUALISED_3D); its position map is in the *view* frame.
    unwrapped : Unwrapping (modality UNWRAPPED_3D); position map in the view frame.
    depth : LocalDepth in the cloud frame.
    """

    pose: Pose
    view: Visualisation
    unwrapped: Unwrapping
    depth: LocalDepth

    def positions_in_cloud_frame(self, position_map: np.ndarray) -> np.ndarray:
        """Map a (H, W, 3) view-frame position map back to the cloud frame (NaN kept)."""
        flat = np.asarray(position_map, np.float64).reshape(-1, 3)
        back = self.pose.inverse().apply(np.nan_to_num(flat))
        back[~np.all(np.isfinite(flat), axis=1)] = np.nan
        return back.reshape(position_map.shape)


def principal_pose(cloud: PointCloud) -> Pose:
    """Rotation onto the cloud's principal axes: +y along the largest spread (the finger's long
    axis), +z along the smallest (the mean view direction of a partial scan), +x = y x z.

    Signs: +z keeps the side of the cloud's own +z (the viewer stays in front), +y keeps the side
    of the cloud's own +y. Translation moves the centroid to the origin.

    Returns
    -------
    Pose, cloud frame -> principal frame.
    """
    pts = cloud.require_points(3, "the principal frame").points
    c = pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((pts - c).T))
    ez = vecs[:, 0] * (1.0 if vecs[2, 0] >= 0 else -1.0)
    ey = vecs[:, 2] * (1.0 if vecs[1, 2] >= 0 else -1.0)
    ex = np.cross(ey, ez)
    rot = np.stack([ex, ey, ez])         # rows: new axes in cloud coordinates
    return Pose(rot, -rot @ c)


def render(cloud: PointCloud, pose: Pose | None = None, *, radius_mm: float = DEFAULT_RADIUS_MM,
           ppi: float = DEFAULT_PPI, depth: LocalDepth | None = None, equalize: str = "hist",
           method: str = "auto") -> Rendering:
    """Visualise and unwrap ``cloud`` as seen from +z after applying ``pose`` (identity if None).

    Parameters
    ----------
    cloud : PointCloud, mm.
    pose : Pose mapping the cloud into the view frame (only its rotation matters to the images;
        the translation shifts the position maps).
    radius_mm, ppi, equalize, method : see :func:`core.visualize.visualize`.
    depth : LocalDepth of ``cloud`` in its own frame, to reuse (a later stage re-unwraps the same
        cloud at an estimated pose); computed when None.

    Returns
    -------
    Rendering
    """
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud, float))
    pose = Pose() if pose is None else pose
    ld = depth if depth is not None else local_depth(cloud, radius_mm, method=method)
    if len(ld.depth) != len(cloud):
        raise PointCloudError(f"the given depth has {len(ld.depth)} values for {len(cloud)} points")
    moved = cloud.transformed(pose)
    vis = visualize(moved, radius_mm, ppi, depth=ld.transformed(pose), equalize=equalize)
    return Rendering(pose, vis, unwrap(vis), ld)


def generic_view(cloud: PointCloud, *, frame: str = "cloud", **kwargs) -> Rendering:
    """The canonical view: ``frame="cloud"`` renders the cloud in its own frame (a scan's scanner
    frame, looking along -z; a pose-normalised finger's frame, pad toward +z);
    ``frame="principal"`` renders it on its principal axes (:func:`principal_pose`)."""
    if frame not in GENERIC_FRAMES:
        raise PointCloudError(f"unknown generic frame {frame!r}: use one of {GENERIC_FRAMES}")
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud, float))
    pose = principal_pose(cloud) if frame == "principal" else Pose()
    return render(cloud, pose, **kwargs)


def view_at_pose(cloud: PointCloud, pose: Pose, **kwargs) -> Rendering:
    """The cloud rotated by ``pose`` (a :class:`core.pose.Pose`, cloud -> view), then visualised and
    unwrapped; pass ``depth=`` to reuse the local depth of an earlier rendering."""
    return render(cloud, pose, **kwargs)
