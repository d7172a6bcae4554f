"""Stage "extract": minutiae and ISO/IEC 19794-2 templates of every 2D image of the finger (the
eight sampled contact frames, and what earlier stages rendered: unwrapped scans, pose-aware
images of the contact frames, bridged photos), stored as template artifacts, with genuine
scores between them.

The export writes these stored templates (``db.export`` extracts nothing itself).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from station.pipeline import FingerInputs, StageDeclined, StageImage, StoreContext

NAME = "extract"
TITLE = "extract and store templates"
REQUIRES: tuple[str, ...] = ()
#: Earlier stages whose images (``result.images()``) get templates too, when they ran.
USES = ("unwrap", "fusion", "pose", "contact_registration", "contactless_registration")
#: Stages whose images are not scored against the middle sampled frame (``image_vs_contact``):
#: each pose-aware image is its own frame's registration, which that stage scores already.
NOT_VERSUS_CONTACT = ("contact_registration",)
PARAMETERS = {"extractor": "fpstation", "template": "iso-19794-2-2005"}
TEMPLATE_SUBTYPE = "iso-19794-2"


@dataclass(frozen=True)
class ExtractedTemplate:
    """One image's minutiae as an ISO record, and where the image came from."""

    name: str
    minutiae: int
    iso: bytes
    ppi: float
    capture: str | None
    artifact: str | None


@dataclass(frozen=True)
class ExtractResult:
    templates: tuple[ExtractedTemplate, ...]
    #: Median genuine score of consecutive sampled contact frames (None with < 2 frames).
    contact_genuine_median: float | None
    #: Each unwrapped/rendered image against the middle sampled frame: genuine score (not the
    #: pose-aware images, see NOT_VERSUS_CONTACT).
    image_vs_contact: dict


_EXTRACTOR = None


def _extractor():
    global _EXTRACTOR
    if _EXTRACTOR is None:
        from core.minutiae import get_extractor
        _EXTRACTOR = get_extractor(PARAMETERS["extractor"])
    return _EXTRACTOR


def image_minutiae(image) -> tuple[list, int]:
    """(minutiae, finger quality 0-100) of a FingerImage with the stage's extractor: what the
    export uses for an image that has no stored template."""
    result = _extractor().extract(image)
    return list(result.minutiae), int(round(result.quality))


def _template(item: StageImage, position: int, extractor) -> tuple[ExtractedTemplate, list]:
    """The image's ISO record, and the minutiae as that record gives them back (whole pixels,
    2-degree directions): scores are computed from what is stored, so the exported templates
    give the same scores to any tool that reads them."""
    from core.templates import fit_view, read_template, template_from_minutiae, write_iso

    image = item.image
    result = extractor.extract(image)
    h, w = image.shape
    minutiae = fit_view(result.minutiae, w, h)
    # impression 0 (live-scan plain) for every image, as the export writes it: ISO/IEC
    # 19794-2:2005 has no code for contactless or 3D-rendered images
    record = template_from_minutiae(minutiae, width=w, height=h, ppi=image.ppi,
                                    finger_position=position, impression_type=0,
                                    finger_quality=int(round(result.quality)))
    iso = write_iso(record)
    back = read_template(iso)
    ppi = float(back.x_ppi or image.ppi)       # the record keeps pixels per cm
    return ExtractedTemplate(item.name, len(minutiae), iso, ppi, item.capture, item.artifact), \
        list(back.views[0].minutiae)


def compute(inputs: FingerInputs, upstream: dict, progress) -> ExtractResult:
    from core.minutiae.match import match

    images = [StageImage(f"frame-{ref.frame_index:03d}", img, capture=ref.id)
              for ref, img in zip(inputs.frames, inputs.load_frames())]
    n_frames = len(images)
    versus_contact = []           # indices of the images scored against the middle frame
    for key in USES:
        result = upstream.get(key)
        if result is not None and hasattr(result, "images"):
            offered = result.images()
            if key not in NOT_VERSUS_CONTACT:
                versus_contact.extend(range(len(images), len(images) + len(offered)))
            images.extend(offered)
    if not images:
        raise StageDeclined("no template: no contact frame and no rendered image")
    extractor = _extractor()
    templates, minutiae = [], []
    for k, item in enumerate(images):
        progress(0.8 * k / len(images), f"minutiae of {item.name}")
        t, m = _template(item, inputs.position, extractor)
        templates.append(t)
        minutiae.append(m)
    progress(0.8, "genuine scores")
    scores = [match(minutiae[i], minutiae[i + 1], templates[i].ppi, templates[i + 1].ppi,
                    correspondences=False).score for i in range(n_frames - 1)]
    middle = n_frames // 2
    versus = {}
    if n_frames:
        for i in versus_contact:
            versus[templates[i].name] = round(float(match(
                minutiae[i], minutiae[middle], templates[i].ppi, templates[middle].ppi,
                correspondences=False).score), 6)
    return ExtractResult(tuple(templates),
                         round(float(np.median(scores)), 6) if scores else None, versus)


def store(ctx: StoreContext, result: ExtractResult) -> None:
    from db.importer import record_result, store_artifact

    for t in result.templates:
        store_artifact(ctx.database, ctx.finger_id, "template", f"template-{t.name}", t.iso,
                       media="application/x-fmr", subtype=TEMPLATE_SUBTYPE, ppi=t.ppi,
                       pipeline_run_id=ctx.run_id,
                       source_capture_id=ctx.capture_id(t.capture) if t.capture else None,
                       source_artifact_id=ctx.artifact_id(t.artifact) if t.artifact else None,
                       meta={"minutiae": t.minutiae})
    contact = [t.minutiae for t in result.templates if t.capture]
    record_result(ctx.database, ctx.finger_id, ctx.stage, session_id=ctx.session_id,
                  pipeline_run_id=ctx.run_id, method=PARAMETERS["extractor"],
                  figures={"templates": len(result.templates),
                           "minutiae": {t.name: t.minutiae for t in result.templates},
                           "contact_minutiae_median": float(np.median(contact)) if contact
                           else None,
                           "contact_genuine_median": result.contact_genuine_median,
                           "image_vs_contact": result.image_vs_contact})
