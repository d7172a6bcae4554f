"""Pose normalisation as a pipeline stage: ``compute`` (pure) and ``store`` (through db.importer).

Stores the angles and per-angle confidences as a ``result`` row and the normalised cloud as a ``cloud`` artifact.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.pointcloud import PointCloud
from core.posenorm import PoseNormalisation, normalise_pose

__all__ = ["STAGE", "NORMALISED_SUBTYPE", "PoseStageResult", "compute", "store", "store_declined"]

#: ``result.stage`` and ``pipeline_run.stage`` of this stage.
STAGE = "pose"
#: Subtype of the normalised cloud artifact (kind ``cloud``).
NORMALISED_SUBTYPE = "pose-normalised"


@dataclass(frozen=True, eq=False)
class PoseStageResult:
    """What :func:`compute` gives :func:`store`: the normalisation and the cloud it came from.

    Attributes
    ----------
    normalisation : PoseNormalisation (core.posenorm).
    cloud : the input PointCloud (its own frame; the pose maps the finger frame into it).
    """

    normalisation: PoseNormalisation
    cloud: PointCloud

    @property
    def normalised_cloud(self) -> PointCloud:
        """The cloud in the canonical finger frame (tip +y, pad +z), normals rotated too."""
        return self.cloud.transformed(self.normalisation.pose.inverse())


def compute(cloud: PointCloud | np.ndarray, *, method: str = "ams") -> PoseStageResult:
    """Normalise the pose of a fused cloud (or one scan); raises core errors on bad input.

    Parameters
    ----------
    cloud : PointCloud or (N, 3) points, mm.
    method : ellipse fit, ``"ams"`` or ``"direct"``.
    """
    pc = cloud if isinstance(cloud, PointCloud) else PointCloud(np.asarray(cloud, dtype=np.float64))
    return PoseStageResult(normalise_pose(pc, method=method), pc)


def store(database, finger_id: int, result: PoseStageResult, *, session_id: int | None = None,
          pipeline_run_id: int | None = None, source_artifact_id: int | None = None,
          source_capture_id: int | None = None) -> dict:
    """Record the pose (result row) and the normalised cloud (``cloud`` artifact, binary PLY).

    The result row has ``roll_deg``, ``pitch_deg``, ``yaw_deg`` (the finger's pose in the input
    cloud's frame, docs/pose.md), ``roll_confidence``, ``pitch_confidence``, ``yaw_confidence``,
    ``pose_confidence`` (the smallest of the three), ``inliers`` (slices kept by the axis fit),
    ``method`` (``ellipse-ams/breadth`` etc.) and in ``figures`` the pose matrix, the estimated
    standard deviations, the anisotropy, the warnings and the artifact id of the cloud.

    Returns
    -------
    {"result_id": int, "artifact_id": int}
    """
    from core.io.pointcloud_io import ply_bytes
    from db.importer import record_result, store_artifact

    norm = result.normalisation
    artifact = store_artifact(database, finger_id, "cloud", "pose-normalised",
                              ply_bytes(result.normalised_cloud), media="application/x-ply",
                              subtype=NORMALISED_SUBTYPE, pipeline_run_id=pipeline_run_id,
                              source_artifact_id=source_artifact_id, source_capture_id=source_capture_id,
                              meta={"frame": "finger (docs/pose.md)", "pose": norm.pose.to_dict()})
    roll, pitch, yaw = norm.angles_deg
    fits = norm.sections
    figures = {"pose": norm.pose.to_dict(), "roll_std_deg": norm.roll_std_deg,
               "pitch_std_deg": norm.pitch_std_deg, "yaw_std_deg": norm.yaw_std_deg,
               "tip_confidence": norm.tip_confidence, "pad_confidence": norm.pad_confidence,
               "anisotropy": norm.anisotropy, "elongation": norm.elongation,
               "points_used": norm.points_used, "slices": len(fits),
               "band_slices": int(np.count_nonzero(fits.in_band)), "warnings": list(norm.warnings),
               "cloud_artifact_id": artifact}
    result_id = record_result(
        database, finger_id, STAGE, session_id=session_id, pipeline_run_id=pipeline_run_id,
        capture_id=source_capture_id, method=f"ellipse-{norm.method}/{norm.roll_method}",
        inliers=int(np.count_nonzero(fits.line_weights > 0)), figures=figures,
        roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw, roll_confidence=norm.roll_confidence,
        pitch_confidence=norm.pitch_confidence, yaw_confidence=norm.yaw_confidence,
        pose_confidence=min(norm.confidences))
    return {"result_id": result_id, "artifact_id": artifact}


def store_declined(database, finger_id: int, error: Exception, *, session_id: int | None = None,
                   pipeline_run_id: int | None = None, source_capture_id: int | None = None) -> int:
    """Record that the stage declined a cloud (``reason`` = ``"not normalised: <message>"``)."""
    from db.importer import record_result

    return record_result(database, finger_id, STAGE, session_id=session_id,
                         pipeline_run_id=pipeline_run_id, capture_id=source_capture_id,
                         reason=f"not normalised: {error}")
