"""A pose-conditioned gallery (the paper's "future work"): the 3D finger rendered at K contact poses.

Each pose's near-contact part is unwrapped and its minutiae kept; a query is scored against the best pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import PipelineError
from core.image import DEFAULT_PPI
from core.minutiae import MCCTemplate, build_template, get_extractor
from core.minutiae.extractor import MinutiaeExtractor
from core.minutiae.match import match
from core.pose import Pose
from core.register.gallery import GalleryFinger, move_to_pose, unwrap_moved

#: Depth of the part of the finger a rendered pose shows (a normal press: 1.7 mm, plus margin).
POSE_VIEW_DEPTH_MM = 2.2


@dataclass(frozen=True, eq=False)
class PoseView:
    """One rendered pose of a gallery finger.

    Attributes
    ----------
    pose : Pose (rotation, cloud -> platen).
    template : MCCTemplate of the minutiae of its pose-aware unwrapped image (None when empty).
    n_minutiae : minutiae found.
    """

    pose: Pose
    template: MCCTemplate | None
    n_minutiae: int


def contact_poses(roll_deg=(-60.0, 60.0), n_roll: int = 9, pitch_deg: float = 8.0,
                  yaw_deg: float = 0.0) -> list[Pose]:
    """``n_roll`` poses with rolls spread evenly over ``roll_deg`` (the phantom's rolling
    sequences cover -60..60 degrees at pitch 5-11 and yaw -6..6), at one pitch and yaw."""
    return [Pose.from_euler_deg(r, pitch_deg, yaw_deg)
            for r in np.linspace(roll_deg[0], roll_deg[1], n_roll)]


def build_pose_gallery(gallery: GalleryFinger, poses, *, depth_mm: float = POSE_VIEW_DEPTH_MM,
                       ppi: float = DEFAULT_PPI,
                       extractor: MinutiaeExtractor | None = None) -> tuple[PoseView, ...]:
    """Render and extract the gallery finger at each pose (near-contact part only)."""
    ex = extractor or get_extractor("fpstation", keep_maps=False)
    views = []
    for pose in poses:                      # K renderings, once per finger
        try:
            rendering = unwrap_moved(move_to_pose(gallery, pose, depth_mm), ppi)
        except PipelineError:
            views.append(PoseView(pose, None, 0))
            continue
        res = ex.extract(rendering.unwrapped.image)
        tpl = build_template(res.minutiae, ppi) if res.minutiae else None
        views.append(PoseView(pose, tpl, len(res.minutiae)))
    return tuple(views)


def best_pose_score(views, query: MCCTemplate) -> tuple[float, int]:
    """Highest matcher score of a query template over the rendered poses, and that pose's index
    (-1 when no view has minutiae)."""
    best, at = 0.0, -1
    for k, v in enumerate(views):
        if v.template is None:
            continue
        s = match(v.template, query, correspondences=False).score
        if s > best or at < 0:
            best, at = s, k
    return float(best), at
