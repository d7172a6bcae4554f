"""What the results screen shows for one finger, read from the database (no Textual here):
the figures of each stage (or why a stage has none) and the stored images to preview.

Figures come from ``station.results.session_results`` (the same reading the headless commands
print); images are the stored artifacts (unwrapped scans, registered photos and frames).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = ["FigureRow", "FingerReport", "finger_report", "IMAGE_SUBTYPES"]

#: Artifact subtypes previewed on the results screen, in this order, with their titles.
IMAGE_SUBTYPES = (("unwrapped-3d", "unwrapped"), ("registered", "registered"),
                  ("rendered", "rendered"))


@dataclass(frozen=True)
class FigureRow:
    """One line of the results table: what, the value (text), and a note (unit, reason)."""

    label: str
    value: str
    note: str = ""


@dataclass(frozen=True)
class FingerReport:
    """The results of one finger: figure rows, previews ``(title, (H, W) uint8)``."""

    position: int
    rows: tuple[FigureRow, ...]
    images: tuple[tuple[str, Any], ...] = ()


def _fmt(value, digits: int = 3, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        text = f"{value:.{digits}g}"
    else:
        text = str(value)
    return f"{text} {unit}".rstrip()


def _status(info, result) -> str | None:
    """Why a stage has no figures: not available, declined, not run (None when it has some)."""
    if info is not None and not info.available:
        return info.note
    if result is None:
        return "not run yet"
    if result.reason and not any(r.get("figures") or r.get("fusion_error_mm") is not None
                                 for r in result.rows):
        return f"declined: {result.reason}"
    return None


def _rows(finger, infos: dict) -> list[FigureRow]:
    def stage(key):
        info = infos.get(key)
        name = info.name if info is not None else key.replace("_", "-")
        return info, finger.stage(name) if finger is not None else None

    rows: list[FigureRow] = []
    info, res = stage("unwrap")
    why = _status(info, res)
    if why:
        rows.append(FigureRow("unwrapped scans", "-", why))
    else:
        sizes = ", ".join(f"{r['figures'].get('step')}: {r['figures'].get('width_px')}x"
                          f"{r['figures'].get('height_px')} px" for r in res.rows)
        rows.append(FigureRow("unwrapped scans", str(len(res.rows)), sizes))
    info, res = stage("fusion")
    why = _status(info, res)
    rows.append(FigureRow("fusion error", "-", why) if why else FigureRow(
        "fusion error", _fmt(res.value("fusion_error_mm"), unit="mm"),
        f"rms {_fmt(res.value('fusion_rms_mm'), unit='mm')}, "
        f"{_fmt(res.value('inliers'))} inliers, {res.value('method') or '-'}"))
    info, res = stage("pose")
    why = _status(info, res)
    if why:
        rows.append(FigureRow("pose roll / pitch / yaw", "-", why))
    else:
        angles = " / ".join(_fmt(res.value(f"{a}_deg"), 3) for a in ("roll", "pitch", "yaw"))
        conf = " / ".join(_fmt(res.value(f"{a}_confidence"), 2) for a in ("roll", "pitch", "yaw"))
        rows.append(FigureRow("pose roll / pitch / yaw", f"{angles} deg", f"confidence {conf}"))
    info, res = stage("contactless_registration")
    why = _status(info, res)
    rows.append(FigureRow("contactless reprojection error", "-", why) if why else FigureRow(
        "contactless reprojection error", _fmt(res.value("reprojection_error_px"), unit="px"),
        f"{_fmt(res.value('reprojection_error_periods'))} ridge periods"))
    info, res = stage("contact_registration")
    why = _status(info, res)
    rows.append(FigureRow("score generic / pose-aware", "-", why) if why else FigureRow(
        "score generic / pose-aware",
        f"{_fmt(res.value('score_generic'))} / {_fmt(res.value('score_pose_aware'))}",
        "contact frames against the 3D finger"))
    info, res = stage("extract")
    why = _status(info, res)
    if why:
        rows.append(FigureRow("templates", "-", why))
    else:
        versus = res.value("image_vs_contact") or {}
        rows.append(FigureRow("templates", _fmt(res.value("templates")),
                              f"median {_fmt(res.value('contact_minutiae_median'))} minutiae "
                              "per contact frame"))
        rows.append(FigureRow("contact genuine score", _fmt(res.value("contact_genuine_median")),
                              "median of consecutive sampled frames"))
        for name, score in versus.items():
            rows.append(FigureRow(f"{name} vs contact", _fmt(score), "genuine score"))
    if finger is not None:
        rows.append(FigureRow("captures", str(finger.captures),
                              f"{finger.retakes} retaken" if finger.retakes else ""))
    return rows


def _images(database, session_uid: str, position: int, limit: int = 4):
    from sqlalchemy import select

    from db.models import Artifact, EnrollmentSession, Finger, PipelineRun

    wanted = [s for s, _t in IMAGE_SUBTYPES]
    with database.read_session() as s:
        rows = s.execute(
            select(Artifact.name, Artifact.subtype, Artifact.blob_sha256)
            .join(PipelineRun, PipelineRun.id == Artifact.pipeline_run_id)
            .join(EnrollmentSession, EnrollmentSession.id == PipelineRun.session_id)
            .join(Finger, Finger.id == Artifact.finger_id)
            .where(EnrollmentSession.uid == session_uid, Finger.position == int(position),
                   Artifact.kind == "image", PipelineRun.status == "ok")
            .order_by(Artifact.id)).all()
    newest: dict[str, tuple[str, str]] = {}
    for name, subtype, sha in rows:
        if any((subtype or "").startswith(w) for w in wanted):
            newest[name] = (subtype, sha)
    order = sorted(newest.items(), key=lambda kv: (
        next(i for i, w in enumerate(wanted) if kv[1][0].startswith(w)), kv[0]))
    out = []
    for name, (_subtype, sha) in order[:limit]:
        grey = _decode(database.blobs.read_bytes(sha))
        if grey is not None:
            out.append((name, grey))
    return tuple(out)


def _decode(data: bytes, size: int = 200) -> np.ndarray | None:
    import cv2
    grey = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        return None
    scale = size / max(grey.shape)
    if scale < 1:
        grey = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return grey


def finger_report(database, session_uid: str, position: int,
                  infos: Sequence = ()) -> FingerReport:
    """Read one finger's results and images (blocking: call it on a worker thread)."""
    from station.results import session_results

    finger = next((f for f in session_results(database, session_uid)
                   if f.position == int(position)), None)
    by_key = {i.key: i for i in infos}
    return FingerReport(int(position), tuple(_rows(finger, by_key)),
                        _images(database, session_uid, position))
