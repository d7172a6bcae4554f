"""Stage "contactless registration": each phone photo registered to the 3D finger and bridged.

``compute`` (worker process) estimates every photo's camera and bridged image; ``store`` (main
process) records one result per photo (``capture_id`` = the photo) and its artifacts.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from core.register.contactless import DEFAULT_PARAMS
from station.pipeline import StageDeclined, StageImage
from station.stored_figures import number, reproducible

NAME = "contactless-registration"
TITLE = "register the three photos"
REQUIRES: tuple[str, ...] = ()
USES: tuple[str, ...] = ("fusion",)
PHOTO_STEPS = ("photo-frontal", "photo-left", "photo-right")
#: Recorded with each run: every registration parameter (``DEFAULT_PARAMS``).
PARAMETERS = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(DEFAULT_PARAMS).items()}
#: Artifact subtypes.
BRIDGED_SUBTYPE = "bridged-contactless"
SIDECAR_SUBTYPE = "bridge-sidecar"
PAIRS_SUBTYPE = "registration-pairs"


@dataclass(frozen=True, eq=False)
class PhotoResult:
    """One photo's registration, ready to store (picklable: numbers, dicts, bytes, one image).

    Attributes
    ----------
    step : "photo-frontal", "photo-left" or "photo-right"; capture_id : its session capture id.
    registered, reason : as :class:`core.register.contactless.ContactlessRegistration`.
    model : camera model; camera : ``Camera.to_dict()`` or None.
    inliers : minutia pairs; reprojection_error_px / _periods : their median error.
    checks : name -> {"value", "limit", "passed"}; dense : dense alignment figures.
    timings : seconds per step.
    bridged : the bridged FingerImage (registered photos), else None.
    bridged_png, bridged_sidecar, pairs_jpg : files to store (None when there is none).
    cloud : the cloud the camera refers to ("fusion", "scan-left"); None: the result's cloud.
    """

    step: str
    capture_id: str
    registered: bool
    reason: str | None
    model: str
    camera: dict | None
    inliers: int
    reprojection_error_px: float
    reprojection_error_periods: float
    checks: dict
    dense: dict
    timings: dict
    bridged: object | None = None
    bridged_png: bytes | None = None
    bridged_sidecar: bytes | None = None
    pairs_jpg: bytes | None = None
    cloud: str | None = None

    @property
    def name(self) -> str:
        return f"bridged-{self.step}"


@dataclass(frozen=True, eq=False)
class ContactlessResult:
    """All photos of a finger: which cloud their cameras refer to, and each photo's result."""

    cloud: str
    photos: tuple[PhotoResult, ...]
    reference_seconds: float = 0.0
    skipped: dict = field(default_factory=dict)

    def images(self) -> tuple:
        """The bridged images, for the template stage."""
        return tuple(StageImage(p.name, p.bridged, artifact=p.name) for p in self.photos
                     if p.bridged is not None)


def register_photos(cloud, photos: dict, *, cloud_name: str, params=None, progress=None,
                    fallback=None, fallback_name: str | None = None) -> ContactlessResult:
    """Register photos to a 3D finger (the pure part of the stage).

    Parameters
    ----------
    cloud : PointCloud the cameras are estimated in.
    photos : step -> (session capture id, (H, W, 3) uint8 RGB).
    cloud_name : which cloud this is ("fusion", "scan-left"), stored with the cameras.
    params : RegistrationParams (default: ``DEFAULT_PARAMS``).
    progress : optional ``progress(fraction, message)``.
    fallback, fallback_name : a function returning a second cloud in the same frame (the left
        scan, when ``cloud`` is the fused cloud in its frame), loaded only when needed: a photo
        that ``cloud`` does not register is tried against it, and that result is kept when it
        registers there (``PhotoResult.cloud`` names the cloud used).

    Returns
    -------
    ContactlessResult
    """
    from core.io.image_io import encode_image
    from core.npzfile import npz_bytes
    from core.register.contactless import register_photo
    from core.register.drawing import draw_pairs
    from core.register.finger3d import prepare_reference

    params = params or DEFAULT_PARAMS
    report = progress or (lambda _f, _m: None)
    t0 = time.perf_counter()
    report(0.0, "preparing the 3D finger")
    reference = prepare_reference(cloud)
    t_ref = time.perf_counter() - t0
    out, fallback_ref = [], None
    for k, (step, (capture_id, rgb)) in enumerate(photos.items()):
        report((k + 1) / (len(photos) + 1), f"registering {step}")
        reg, used = register_photo(rgb, reference, params=params), cloud_name
        if not reg.registered and fallback is not None:
            if fallback_ref is None:
                fallback_ref = prepare_reference(fallback())
            second = register_photo(rgb, fallback_ref, params=params)
            if second.registered:
                reg, used = second, fallback_name
        png = sidecar = pairs = None
        bridged = reg.bridged.image if reg.bridged is not None else None
        if bridged is not None:
            png = encode_image(bridged.pixels, "png", ppi=bridged.ppi)
            sidecar = npz_bytes({"mask": bridged.foreground, "position_map": bridged.position_map,
                                 "photo_col": reg.bridged.photo_col, "photo_row": reg.bridged.photo_row,
                                 "ppi": np.array([bridged.ppi], np.float64)})
        if reg.camera is not None:
            pairs = encode_image(draw_pairs(rgb, reg), "jpeg", ppi=None, quality=85)
        s = reg.summary()
        out.append(PhotoResult(step, capture_id, reg.registered, reg.reason, reg.model, s["camera"],
                               reg.inliers, number(reg.reprojection_error_px),
                               number(reg.reprojection_error_periods), s["checks"], dict(reg.dense),
                               dict(reg.timings), bridged, png, sidecar, pairs, used))
    return ContactlessResult(cloud_name, tuple(out), t_ref)


def compute(inputs, upstream: dict, progress) -> ContactlessResult:
    """The runner's entry: the fused cloud when the fusion stage gave one (a photo it does not
    register is tried on the left scan, in the same frame), else the left scan (cameras are then
    in that scan's frame); every photo the finger has."""
    from core.io.image_io import read_image_array

    steps = [s for s in PHOTO_STEPS if s in inputs.photos]
    if not steps:
        raise StageDeclined("not registered: all three photos were skipped")
    fusion = upstream.get("fusion") if upstream else None
    cloud = fusion.cloud if fusion is not None else None      # FusionStageResult: None unless fused
    cloud_name = "fusion"
    if cloud is None:
        scan = next((s for s in ("scan-left", "scan-right") if s in inputs.scans), None)
        if scan is None:
            raise StageDeclined("not registered: no 3D scan of this finger (both scans skipped)")
        cloud, cloud_name = inputs.load_scan(scan), scan
    photos = {}
    for step in steps:
        ref = inputs.photos[step]
        pixels, _ = read_image_array(inputs.check(ref))
        rgb = pixels if pixels.ndim == 3 else np.repeat(pixels[..., None], 3, axis=2)
        photos[step] = (ref.id, rgb)
    fallback = None
    if cloud_name == "fusion" and "scan-left" in inputs.scans:
        # the fused cloud is in the left scan's frame: a photo the fused finger does not
        # register (a seam, blended ridges) is tried on the left scan, in the same frame
        fallback = lambda: inputs.load_scan("scan-left")  # noqa: E731
    return register_photos(cloud, photos, cloud_name=cloud_name, progress=progress,
                           fallback=fallback, fallback_name="scan-left")


def store(ctx, result: ContactlessResult) -> None:
    """One result per photo (columns: inliers, method, reason, reprojection errors; figures:
    camera, checks, dense figures, times) and its artifacts (bridged image, sidecar, pairs)."""
    from db.importer import record_result, store_artifact

    for p in result.photos:
        capture = ctx.capture_id(p.capture_id)
        if p.bridged_png is not None:
            art = store_artifact(ctx.database, ctx.finger_id, "image", p.name, p.bridged_png,
                                 media="image/png", subtype=BRIDGED_SUBTYPE, ppi=float(p.bridged.ppi),
                                 pipeline_run_id=ctx.run_id, source_capture_id=capture,
                                 meta={"cloud": p.cloud or result.cloud, "step": p.step})
            store_artifact(ctx.database, ctx.finger_id, "other", f"{p.name}-maps", p.bridged_sidecar,
                           media="application/x-npz", subtype=SIDECAR_SUBTYPE, pipeline_run_id=ctx.run_id,
                           source_capture_id=capture, source_artifact_id=art)
        if p.pairs_jpg is not None:
            # kind "other": a picture for people, not a print (no template, not exported as one)
            store_artifact(ctx.database, ctx.finger_id, "other", f"pairs-{p.step}", p.pairs_jpg,
                           media="image/jpeg", subtype=PAIRS_SUBTYPE, pipeline_run_id=ctx.run_id,
                           source_capture_id=capture)
        record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                      pipeline_run_id=ctx.run_id, capture_id=capture, method=p.model,
                      reason=None if p.registered else f"not registered: {p.reason}",
                      inliers=p.inliers, reprojection_error_px=number(p.reprojection_error_px),
                      reprojection_error_periods=number(p.reprojection_error_periods),
                      # no times (the runner records the run's duration): a resumed run stores
                      # the same figures as an uninterrupted one
                      figures=reproducible({"step": p.step, "registered": p.registered,
                                            "cloud": p.cloud or result.cloud, "camera": p.camera,
                                            "checks": p.checks, "dense": p.dense}))
