"""Stage "unwrap": visualise and unwrap each 3D scan in its own frame (the generic unwrapping,
DESIGN.md stages 1-2), stored as a 500 ppi PNG and its pixel-to-3D sidecar.

Moved here from ``db.importer.unwrap_scans``: the runner runs stages, ``db`` only stores them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.image import FingerImage
from station.pipeline import FingerInputs, StageDeclined, StageImage, StoreContext

NAME = "unwrap-generic"
TITLE = "visualise and unwrap both scans"
REQUIRES: tuple[str, ...] = ()
PARAMETERS = {"radius_mm": 0.15, "ppi": 500.0, "frame": "cloud"}
#: Subtype of the stored unwrapped images (the export and the TUI look for it).
UNWRAPPED_SUBTYPE = "unwrapped-3d"


@dataclass(frozen=True)
class UnwrappedScan:
    """One scan's generic unwrapping: the image (with its position map) and what is stored."""

    step: str
    capture_id: str
    image: FingerImage
    png: bytes
    sidecar: bytes
    points: int

    @property
    def name(self) -> str:
        return f"unwrapped-{self.step}"


@dataclass(frozen=True)
class UnwrapResult:
    """The scans unwrapped, and those that could not be (step, capture id, why)."""

    scans: tuple[UnwrappedScan, ...]
    failed: tuple[tuple[str, str, str], ...] = ()

    def images(self) -> tuple[StageImage, ...]:
        """The unwrapped images, for the template stage."""
        return tuple(StageImage(s.name, s.image, artifact=s.name) for s in self.scans)


def unwrap_cloud(cloud, *, radius_mm: float = 0.15, ppi: float = 500.0):
    """(unwrapped FingerImage, PNG bytes, npz sidecar bytes) of a point cloud in its own frame."""
    from core.io.image_io import encode_image
    from core.npzfile import npz_bytes
    from core.views import generic_view

    rendering = generic_view(cloud, radius_mm=radius_mm, ppi=ppi)
    image = rendering.unwrapped.image
    png = encode_image(image.pixels, "png", ppi=image.ppi)
    sidecar = npz_bytes({
        "mask": image.foreground,
        "position_map": rendering.positions_in_cloud_frame(image.position_map).astype(np.float32),
        "ppi": np.array([image.ppi], np.float64)})
    return image, png, sidecar


def compute(inputs: FingerInputs, upstream: dict, progress) -> UnwrapResult:
    """Each scan on its own: one that cannot be unwrapped (too sparse, malformed) is listed in
    ``failed`` and the other is still unwrapped; declined when none can be."""
    from core.errors import FpstationError

    steps = [s for s in ("scan-left", "scan-right") if s in inputs.scans]
    if not steps:
        raise StageDeclined("not unwrapped: both scans were skipped")
    out, failed = [], []
    for k, step in enumerate(steps):
        progress(k / len(steps), f"unwrapping {step}")
        ref = inputs.scans[step]
        try:
            cloud = inputs.load_scan(step)
            image, png, sidecar = unwrap_cloud(cloud, radius_mm=PARAMETERS["radius_mm"],
                                               ppi=PARAMETERS["ppi"])
        except FpstationError as exc:
            failed.append((step, ref.id, str(exc)))
            continue
        out.append(UnwrappedScan(step, ref.id, image, png, sidecar, len(cloud)))
    if not out:
        raise StageDeclined("not unwrapped: " + "; ".join(f"{s}: {m}" for s, _c, m in failed))
    return UnwrapResult(tuple(out), tuple(failed))


def store(ctx: StoreContext, result: UnwrapResult) -> None:
    from db.importer import record_result, store_artifact

    for scan in result.scans:
        capture = ctx.capture_id(scan.capture_id)
        art = store_artifact(ctx.database, ctx.finger_id, "image", scan.name, scan.png,
                             media="image/png", subtype=UNWRAPPED_SUBTYPE, ppi=scan.image.ppi,
                             pipeline_run_id=ctx.run_id, source_capture_id=capture)
        store_artifact(ctx.database, ctx.finger_id, "other", f"{scan.name}-maps", scan.sidecar,
                       media="application/x-npz", subtype="unwrap-sidecar",
                       pipeline_run_id=ctx.run_id, source_capture_id=capture,
                       source_artifact_id=art)
        h, w = scan.image.shape
        record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                      pipeline_run_id=ctx.run_id, capture_id=capture, method="generic",
                      figures={"step": scan.step, "width_px": w, "height_px": h,
                               "points": scan.points,
                               "foreground_mm2": round(float(scan.image.foreground.sum())
                                                       * (25.4 / scan.image.ppi) ** 2, 3)})
    for step, capture_id, why in result.failed:
        record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                      pipeline_run_id=ctx.run_id, capture_id=ctx.capture_id(capture_id),
                      method="generic", reason=f"not unwrapped: {why}", figures={"step": step})
