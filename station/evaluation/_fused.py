"""The fusion stage's cloud of a phantom's two scans, in the phantom's true finger frame: what the
evaluations that measure a later stage on the fused cloud (``eval pose``, ``eval contactless``)
start from.
"""
from __future__ import annotations

import numpy as np


def fused_in_finger_frame(left, right, fuse=None) -> tuple[object, np.ndarray | None]:
    """Fuse two simulated scans and take the fused cloud into the true finger frame.

    The fused cloud is in the left scan's frame; the left scan's true pose maps it into the
    finger frame, so the phantom's truth applies to it.

    Parameters
    ----------
    left, right : core.phantom.scan.SimulatedScan of the left and right side (``cloud`` in the
        scanner frame, ``pose`` finger -> scanner).
    fuse : the fusion function, ``fuse(left_cloud, right_cloud)``; default :func:`core.fusion.fuse`.

    Returns
    -------
    (the FusionResult, the fused points in the finger frame (N, 3) mm, or None when not fused:
    the result's ``reason`` says why)
    """
    if fuse is None:
        from core.fusion import fuse
    result = fuse(left.cloud, right.cloud)
    if result.fused is None:
        return result, None
    return result, left.pose.inverse().apply(np.asarray(result.fused.points))
