"""Stage "fusion": fuse a finger's left and right scans into one cloud (DESIGN.md stage 4) and store it.

``compute_fusion`` / ``store_fusion`` are the stage's pure computation and its storage through
``db.importer``; ``compute`` / ``store`` adapt them to the pipeline runner (station.pipeline).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from core.fusion import FusionParams, FusionResult, fuse
from core.pointcloud import PointCloud
from station.stored_figures import number, reproducible

NAME = "fusion"
TITLE = "fuse the two scans"
REQUIRES: tuple[str, ...] = ()
PARAMETERS = {"radius_mm": 0.15, "ppi": 500.0, "grid_mm": 0.1, "lambda": 0.1, "band_mm": 0.3,
              "fallback": ["ridge", "fpfh-ransac"]}
#: Name and subtype of the stored fused cloud (a binary PLY in the left scan's frame).
ARTIFACT_NAME = "fused-cloud"
CLOUD_SUBTYPE = "fused-3d"


@dataclass(frozen=True)
class FusionStageResult:
    """What the fusion stage stores for a finger (picklable: it travels back from a worker).

    Attributes
    ----------
    fused : bool; reason : None, or "not fused: ..." (then nothing else but the figures).
    ply : the fused cloud as binary PLY bytes (attributes ``source``, ``depth``), or None.
    method : "minutiae", "ridge", "fpfh-ransac" or "none".
    inliers : inlier pairs of the accepted fit.
    fusion_error_mm : mean absolute depth discrepancy in the overlap, mm.
    fusion_rms_mm : ICP residual RMS (point to plane) between the aligned scans, mm.
    figures : JSON-ready details (transform, acceptance checks, points), floats to 9 decimals.
    capture_ids : session capture ids of the left and right scans (None when unknown).
    """

    fused: bool
    reason: str | None
    ply: bytes | None
    method: str
    inliers: int
    fusion_error_mm: float | None
    fusion_rms_mm: float | None
    figures: dict = field(default_factory=dict)
    capture_ids: tuple = (None, None)

    @property
    def cloud(self):
        """The fused cloud as a :class:`core.pointcloud.PointCloud` (None when not fused): what
        the later stages (pose, contact and contactless registration) read from ``upstream``.

        The PLY is parsed once (60 ms for a full-profile finger) and each read gets its own copy
        of the arrays (8 ms), so a stage that changes its cloud changes no other stage's."""
        if not self.fused or not self.ply:
            return None
        parsed = self.__dict__.get("_parsed_cloud")
        if parsed is None:
            from core.io.pointcloud_io import parse_point_cloud
            parsed = parse_point_cloud(self.ply, "ply", name="the fused cloud")
            object.__setattr__(self, "_parsed_cloud", parsed)   # frozen: a cache, not a field
        return PointCloud(parsed.points.copy(),
                          None if parsed.normals is None else parsed.normals.copy(),
                          {k: v.copy() for k, v in parsed.attributes.items()})

    def __getstate__(self) -> dict:
        """Pickled without the parsed cloud (the result travels back from a worker as PLY)."""
        return {k: v for k, v in self.__dict__.items() if k != "_parsed_cloud"}


def stage_result(result: FusionResult, capture_ids: tuple = (None, None)) -> FusionStageResult:
    """The storable form of a :class:`core.fusion.FusionResult`."""
    from core.io.pointcloud_io import ply_bytes

    summary = result.summary()
    # no stage times: the runner records the run's duration, and stored figures are reproducible
    figures = reproducible({k: summary[k] for k in ("transform", "checks", "correspondences", "mosaicked",
                                                "note", "points", "seam_pixels")})
    return FusionStageResult(result.ok, result.reason,
                             ply_bytes(result.fused) if result.ok else None, result.method,
                             int(result.inliers), number(result.fusion_error_mm),
                             number(result.residual_rms_mm), figures, tuple(capture_ids))


def compute_fusion(left: PointCloud, right: PointCloud, *, params: FusionParams | None = None,
                   capture_ids: tuple = (None, None)) -> FusionStageResult:
    """Fuse the left and right scans (:func:`core.fusion.fuse`) into a storable result."""
    return stage_result(fuse(left, right, params or FusionParams()), capture_ids)


def store_fusion(database, finger_id: int, result: FusionStageResult, *, session_id: int | None = None,
                 pipeline_run_id: int | None = None, left_capture_id: int | None = None) -> int:
    """Store a fusion: the fused cloud as a ``cloud`` artifact (when fused) and one result row
    (``fusion_error_mm``, ``fusion_rms_mm``, ``method``, ``inliers``, ``reason``, figures).

    Parameters
    ----------
    database : db.engine.Database.
    finger_id : the finger's row id.
    result : FusionStageResult.
    session_id, pipeline_run_id : rows the result belongs to.
    left_capture_id : database id of the left scan's capture (the frame of the fused cloud).

    Returns
    -------
    The result row's id.
    """
    from db.importer import record_result, store_artifact

    if result.fused and result.ply is not None:
        store_artifact(
            database, finger_id, "cloud", ARTIFACT_NAME, result.ply, media="application/x-ply",
            subtype=CLOUD_SUBTYPE, pipeline_run_id=pipeline_run_id, source_capture_id=left_capture_id,
            meta={"frame": "scan-left", "method": result.method})
    return record_result(database, finger_id, NAME, session_id=session_id, pipeline_run_id=pipeline_run_id,
                         method=result.method, reason=result.reason, inliers=result.inliers,
                         figures=dict(result.figures), fusion_error_mm=result.fusion_error_mm,
                         fusion_rms_mm=result.fusion_rms_mm)


# ---- the pipeline runner's interface (station.pipeline, issue 11) ------------------------------

def compute(inputs, upstream: dict, progress) -> FusionStageResult:
    """Runner entry (worker process): load both scans and fuse them; a finger without both scans,
    or whose scans are not fused, is declined with the reason."""
    from station.pipeline import StageDeclined

    missing = [s for s in ("scan-left", "scan-right") if s not in inputs.scans]
    if missing:
        raise StageDeclined(f"not fused: {' and '.join(missing)} {'was' if len(missing) == 1 else 'were'} "
                            "skipped")
    progress(0.0, "loading the scans")
    left, right = inputs.load_scan("scan-left"), inputs.load_scan("scan-right")
    progress(0.1, "fusing")
    result = compute_fusion(left, right, capture_ids=(inputs.scans["scan-left"].id,
                                                      inputs.scans["scan-right"].id))
    if not result.fused:
        raise StageDeclined(result.reason)
    return result


def store(ctx, result: FusionStageResult) -> None:
    """Runner entry (main process): store through ``db.importer``."""
    left = ctx.capture_id(result.capture_ids[0]) if result.capture_ids[0] else None
    store_fusion(ctx.database, ctx.finger_id, result, session_id=ctx.session_id,
                 pipeline_run_id=ctx.run_id, left_capture_id=left)
