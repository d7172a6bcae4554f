"""Stage "contact registration": pose-aware unwrapping of the 3D finger for each contact frame
(paper: "Registration Between Contact-Based 2D and 3D Fingerprints"; DESIGN.md stage 6).

``compute`` (pure core calls, picklable result) and ``store`` (through ``db.importer``) for the
station's pipeline runner; one result row and one pose-aware image per registered frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import PipelineError
from station.stored_figures import number, reproducible

NAME = "contact-registration"
TITLE = "register the contact frames against the 3D finger"
REQUIRES: tuple[str, ...] = ()
#: The fusion result's ``cloud`` (FusionStageResult.cloud: a PointCloud in the finger's frame) is
#: the gallery when the runner passes one that fused; otherwise the left scan (else the right one).
USES: tuple[str, ...] = ("fusion",)
PARAMETERS = {"method": "pose-aware-unwrapping", "frames": 8, "ppi": 500.0}
#: Subtype of the stored pose-aware images.
POSE_AWARE_SUBTYPE = "pose-aware-contact"


@dataclass(frozen=True)
class ContactFrameResult:
    """The registration of one contact frame (picklable: plain numbers, dicts and bytes).

    Attributes
    ----------
    capture_id : the session's capture id of the frame (links the result to its frame).
    frame_index : index of the frame in the rolling sequence.
    registered : bool; reason : None or "not registered: ...".
    pose : dict (core.pose.Pose.to_dict(), cloud -> platen) or None when not registered.
    inliers, residual_px : the final 2D alignment.
    score_generic, score_pose_aware : matcher scores before and after (NaN when not registered).
    deformation_mm_generic, deformation_mm_pose_aware : mean TPS deformation, mm.
    stage_seconds : seconds per stage.
    png : the pose-aware image as a 500 ppi contact print (PNG bytes), or None.
    """

    capture_id: str
    frame_index: int
    registered: bool
    reason: str | None
    pose: dict | None
    inliers: int
    residual_px: float
    score_generic: float
    score_pose_aware: float
    deformation_mm_generic: float
    deformation_mm_pose_aware: float
    stage_seconds: dict
    png: bytes | None

    @property
    def artifact_name(self) -> str:
        return f"pose-aware-frame-{self.frame_index:03d}"


@dataclass(frozen=True)
class ContactResult:
    """The stage's result for one finger: which 3D cloud was used and one entry per frame."""

    gallery: str
    frames: tuple[ContactFrameResult, ...]

    def images(self) -> tuple:
        """The pose-aware image of each registered frame, for the template stage: decoded from
        the PNG that :func:`store` stores (what the export reads back), at the stored ppi."""
        from core.image import FingerImage, ImageModality
        from core.io.image_io import read_image_pages
        from station.pipeline import StageImage

        out = []
        for fr in self.frames:
            if fr.png is None:
                continue
            ((pixels, _ppi),) = read_image_pages(fr.png, name=f"the pose-aware image of "
                                                 f"{fr.capture_id}")
            image = FingerImage(pixels, PARAMETERS["ppi"], ImageModality.CONTACT)
            out.append(StageImage(fr.artifact_name, image, artifact=fr.artifact_name))
        return tuple(out)


def _declined(reason: str) -> Exception:
    """The runner's StageDeclined when the runner is installed, else a PipelineError."""
    try:
        from station.pipeline import StageDeclined
    except ImportError:
        return PipelineError(reason)
    return StageDeclined(reason)


def _gallery_cloud(inputs, upstream: dict):
    fused = upstream.get("fusion") if upstream else None
    # FusionStageResult.cloud copies the parsed cloud on every read: read it once
    cloud = getattr(fused, "cloud", None) if fused is not None else None
    if cloud is not None:
        return cloud, "fused"
    for step in ("scan-left", "scan-right"):
        if step in inputs.scans:
            return inputs.load_scan(step), step
    raise _declined("not registered: both scans were skipped, there is no 3D finger")


def frame_result(capture_id: str, frame_index: int, reg) -> ContactFrameResult:
    """A ContactRegistration as a ContactFrameResult (the PNG encoded here)."""
    from core.io.image_io import encode_image

    png = encode_image(reg.contact_image(), "png", ppi=reg.image.ppi) if reg.registered else None
    return ContactFrameResult(
        capture_id, int(frame_index), bool(reg.registered), reg.reason,
        reg.pose.to_dict() if reg.registered else None, int(reg.inliers), float(reg.residual_px),
        float(reg.score_generic), float(reg.score_pose_aware),
        float(reg.deformation_generic.mean_mm), float(reg.deformation_pose_aware.mean_mm),
        {k: float(v) for k, v in reg.stage_seconds.items()}, png)


def compute(inputs, upstream: dict, progress) -> ContactResult:
    """Register the finger's contact frames against its 3D cloud.

    ``inputs`` is the runner's FingerInputs (``scans``, ``frames``, ``load_scan``,
    ``load_frames``); when it holds more than eight frames, eight are chosen over the part of
    the roll with contact (core.register.rolling.choose_frames).
    """
    from core.register.contact import register_contact
    from core.register.gallery import prepare_gallery
    from core.register.rolling import choose_frames

    refs = list(getattr(inputs, "frames", ()) or ())
    if not refs:
        raise _declined("not registered: the contact roll was skipped")
    cloud, gallery_name = _gallery_cloud(inputs, upstream)
    progress(0.05, f"preparing the 3D finger ({gallery_name})")
    gallery = prepare_gallery(cloud, ppi=PARAMETERS["ppi"])
    images = inputs.load_frames()
    pick = range(len(images))
    if len(images) > PARAMETERS["frames"]:
        pick = choose_frames(np.stack([im.pixels for im in images]), PARAMETERS["frames"],
                             images[0].ppi).indices
    out = []
    for k, i in enumerate(pick):
        progress(0.1 + 0.9 * k / max(len(pick), 1), f"registering frame {k + 1} of {len(pick)}")
        reg = register_contact(gallery, images[int(i)])
        ref = refs[int(i)]
        out.append(frame_result(ref.id, getattr(ref, "frame_index", int(i)), reg))
    return ContactResult(gallery_name, tuple(out))


def store(ctx, result: ContactResult) -> None:
    """One result row per frame (pose, scores, inliers, reason; ``capture_id`` = the frame) and
    the pose-aware image of each registered frame (artifact kind "image")."""
    from db.importer import record_result, store_artifact

    for fr in result.frames:
        capture = ctx.capture_id(fr.capture_id)
        columns = {"score_generic": fr.score_generic}
        if fr.registered:
            columns.update(score_pose_aware=fr.score_pose_aware, roll_deg=fr.pose["roll_deg"],
                           pitch_deg=fr.pose["pitch_deg"], yaw_deg=fr.pose["yaw_deg"],
                           reprojection_error_px=fr.residual_px)
            store_artifact(ctx.database, ctx.finger_id, "image", fr.artifact_name, fr.png,
                           media="image/png", subtype=POSE_AWARE_SUBTYPE, ppi=PARAMETERS["ppi"],
                           pipeline_run_id=ctx.run_id, source_capture_id=capture,
                           meta={"frame_index": fr.frame_index})
        # no stage times: the runner records the run's duration, and stored figures are the same
        # on every run of the same captures (a resumed run stores what an uninterrupted one does)
        figures = {"gallery": result.gallery, "frame_index": fr.frame_index}
        if fr.registered:
            figures.update(pose=fr.pose, deformation_mm_generic=fr.deformation_mm_generic,
                           deformation_mm_pose_aware=fr.deformation_mm_pose_aware)
        record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                      pipeline_run_id=ctx.run_id, capture_id=capture,
                      method=PARAMETERS["method"],      # the cloud used: figures["gallery"]
                      reason=fr.reason, inliers=fr.inliers,
                      figures=reproducible(figures), **{k: number(v) for k, v in columns.items()})

