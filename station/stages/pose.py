"""Stage "pose": the canonical finger pose of the fused cloud, or of one scan when there is no
fusion (core.posenorm), stored as a ``result`` row with per-angle confidences and a ``cloud``.

Runner interface (station.pipeline): ``compute(inputs, upstream, progress)`` and ``store(ctx,
result)``; the same work without the runner: :func:`compute_pose` and :func:`store_pose`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.pointcloud import PointCloud
from core.posenorm import PoseNormalisation, normalise_pose
from core.posenorm.normalise import N_SLICES, STABLE_BAND
from station.stored_figures import number, reproducible

__all__ = ["NAME", "STAGE", "TITLE", "REQUIRES", "USES", "PARAMETERS", "NORMALISED_SUBTYPE",
           "PoseStageResult", "compute", "store", "compute_pose", "store_pose", "store_declined"]

#: ``result.stage`` and ``pipeline_run.stage`` of this stage.
NAME = STAGE = "pose"
TITLE = "normalise the pose"
REQUIRES: tuple[str, ...] = ()
#: The fused cloud when the fusion stage gave one; otherwise one side scan.
USES = ("fusion",)
PARAMETERS = {"method": "ams", "n_slices": N_SLICES, "band": list(STABLE_BAND), "roll_from": "auto",
              "input": "fused cloud, else scan-left, else scan-right"}
#: Name and subtype of the normalised cloud artifact (kind ``cloud``).
NORMALISED_NAME = NORMALISED_SUBTYPE = "pose-normalised"


@dataclass(frozen=True, eq=False)
class PoseStageResult:
    """What :func:`compute_pose` gives :func:`store_pose`: the normalisation and its cloud.

    Attributes
    ----------
    normalisation : PoseNormalisation (core.posenorm).
    cloud : the input PointCloud (its own frame; the pose maps the finger frame into it).
    source : what the cloud is: ``"fusion"`` (the fused cloud, in the left scan's frame),
        ``"scan-left"`` or ``"scan-right"`` (one side scan), or ``"cloud"`` (given directly).
    capture : session capture id of the scan whose frame the cloud is in (None when unknown).
    """

    normalisation: PoseNormalisation
    cloud: PointCloud
    source: str = "cloud"
    capture: str | None = None

    @property
    def normalised_cloud(self) -> PointCloud:
        """The cloud in the canonical finger frame (tip +y, pad +z), normals rotated too."""
        return self.cloud.transformed(self.normalisation.pose.inverse())


def compute_pose(cloud: PointCloud | np.ndarray, *, method: str = "ams", source: str = "cloud",
                 capture: str | None = None) -> PoseStageResult:
    """Normalise the pose of a fused cloud (or one scan); raises core errors on bad input.

    Parameters
    ----------
    cloud : PointCloud or (N, 3) points, mm.
    method : ellipse fit, ``"ams"`` or ``"direct"``.
    source, capture : recorded with the result (see :class:`PoseStageResult`).

    Raises
    ------
    core.errors.InputError, core.errors.PipelineError
        A cloud that is not a finger (docs/pipeline/pose.md, "Bad input").
    """
    pc = cloud if isinstance(cloud, PointCloud) else PointCloud(np.asarray(cloud, dtype=np.float64))
    return PoseStageResult(normalise_pose(pc, method=method), pc, source, capture)


def store_pose(database, finger_id: int, result: PoseStageResult, *, session_id: int | None = None,
               pipeline_run_id: int | None = None, source_artifact_id: int | None = None,
               source_capture_id: int | None = None) -> dict:
    """Record the pose (result row) and the normalised cloud (``cloud`` artifact, binary PLY).

    The result row has ``roll_deg``, ``pitch_deg``, ``yaw_deg`` (the finger's pose in the input
    cloud's frame, docs/pose.md), ``roll_confidence``, ``pitch_confidence``, ``yaw_confidence``,
    ``pose_confidence`` (the smallest of the three), ``inliers`` (slices kept by the axis fit),
    ``method`` (``ellipse-ams/breadth`` etc.), ``capture_id`` (the scan whose frame the cloud is
    in) and in ``figures`` the pose matrix, the estimated standard deviations, the anisotropy,
    the warnings, the input (``source``) and the artifact id of the cloud.

    Returns
    -------
    {"result_id": int, "artifact_id": int}
    """
    from core.io.pointcloud_io import ply_bytes
    from db.importer import record_result, store_artifact

    norm = result.normalisation
    artifact = store_artifact(database, finger_id, "cloud", NORMALISED_NAME,
                              ply_bytes(result.normalised_cloud), media="application/x-ply",
                              subtype=NORMALISED_SUBTYPE, pipeline_run_id=pipeline_run_id,
                              source_artifact_id=source_artifact_id, source_capture_id=source_capture_id,
                              meta={"frame": "finger (docs/pose.md)", "pose": norm.pose.to_dict(),
                                    "source": result.source})
    roll, pitch, yaw = norm.angles_deg
    fits = norm.sections
    # stored figures are reproducible (station.stored_figures), as the other stages store them
    figures = reproducible({
        "source": result.source, "pose": norm.pose.to_dict(),
        "roll_std_deg": norm.roll_std_deg, "pitch_std_deg": norm.pitch_std_deg,
        "yaw_std_deg": norm.yaw_std_deg, "tip_confidence": norm.tip_confidence,
        "pad_confidence": norm.pad_confidence, "anisotropy": norm.anisotropy,
        "elongation": norm.elongation, "points_used": norm.points_used,
        "slices": len(fits), "band_slices": int(np.count_nonzero(fits.in_band)),
        "warnings": list(norm.warnings), "cloud_artifact_id": artifact})
    columns = {"roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw,
               "roll_confidence": norm.roll_confidence, "pitch_confidence": norm.pitch_confidence,
               "yaw_confidence": norm.yaw_confidence, "pose_confidence": min(norm.confidences)}
    result_id = record_result(
        database, finger_id, STAGE, session_id=session_id, pipeline_run_id=pipeline_run_id,
        capture_id=source_capture_id, method=f"ellipse-{norm.method}/{norm.roll_method}",
        inliers=int(np.count_nonzero(fits.line_weights > 0)), figures=figures,
        **{k: number(v) for k, v in columns.items()})
    return {"result_id": result_id, "artifact_id": artifact}


def store_declined(database, finger_id: int, error: Exception, *, session_id: int | None = None,
                   pipeline_run_id: int | None = None, source_capture_id: int | None = None) -> int:
    """Record that the stage declined a cloud (``reason`` = ``"not normalised: <message>"``)."""
    from db.importer import record_result

    return record_result(database, finger_id, STAGE, session_id=session_id,
                         pipeline_run_id=pipeline_run_id, capture_id=source_capture_id,
                         reason=f"not normalised: {error}")


# ---- the pipeline runner's interface (station.pipeline) ----------------------------------------

def compute(inputs, upstream: dict, progress) -> PoseStageResult:
    """Runner entry (worker process): the fused cloud when the fusion stage gave one, else the
    left scan (else the right one); declined with the reason when there is none or the cloud
    is not a finger (too short, not elongated, too few sections: docs/pipeline/pose.md)."""
    from core.errors import InputError, PipelineError
    from station.pipeline import StageDeclined

    fusion = upstream.get("fusion")
    progress(0.0, "loading the cloud")
    cloud = fusion.cloud if fusion is not None else None     # FusionStageResult.cloud
    if cloud is not None:
        source = "fusion"
        left = inputs.scans.get("scan-left")
        capture = fusion.capture_ids[0] or (left.id if left else None)
    else:
        steps = [s for s in ("scan-left", "scan-right") if s in inputs.scans]
        if not steps:
            raise StageDeclined("not normalised: no fused cloud and both scans were skipped")
        source = steps[0]
        capture = inputs.scans[source].id
        cloud = inputs.load_scan(source)
    progress(0.2, f"normalising the pose ({source}, {len(cloud)} points)")
    try:
        return compute_pose(cloud, method=PARAMETERS["method"], source=source, capture=capture)
    except (InputError, PipelineError) as exc:
        raise StageDeclined(f"not normalised: {exc}") from None


def store(ctx, result: PoseStageResult) -> None:
    """Runner entry (main process): the result row and the normalised cloud, linked to the scan
    whose frame the pose is in and, for a fused cloud, to the fusion stage's cloud artifact."""
    from station.stages.fusion import ARTIFACT_NAME as FUSED_ARTIFACT

    capture = ctx.capture_id(result.capture) if result.capture else None
    source_artifact = ctx.artifact_id(FUSED_ARTIFACT) if result.source == "fusion" else None
    store_pose(ctx.database, ctx.finger_id, result, session_id=ctx.session_id,
               pipeline_run_id=ctx.run_id, source_artifact_id=source_artifact,
               source_capture_id=capture)
