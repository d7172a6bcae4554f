"""Pose normalisation (paper: "Pose Normalization"): a canonical finger pose from cross-sectional ellipses.

``normalise_pose(points)`` returns the Pose (docs/pose.md), the fitted ellipses and a confidence per angle.
"""
from core.posenorm.ellipse import FIT_METHODS, SectionEllipse, fit_section_ellipse
from core.posenorm.normalise import PoseNormalisation, SectionFits, normalise_pose

__all__ = ["normalise_pose", "PoseNormalisation", "SectionFits", "SectionEllipse",
           "fit_section_ellipse", "FIT_METHODS"]
