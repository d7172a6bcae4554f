"""The per-finger results of a stored session, read back from the database (what the results
table of the headless commands and the TUI's results screen show).

Only results of pipeline runs that finished ``ok`` are read; a stage with no such run is
reported as not run (or "not available" when its module does not exist).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from core.finger import FingerPosition

__all__ = ["FingerResults", "StageResult", "session_results", "results_table", "COLUMNS"]


@dataclass(frozen=True)
class StageResult:
    """One stage's stored results for one finger: its rows' named columns and figures."""

    stage: str
    rows: tuple[dict, ...] = ()
    reason: str | None = None

    def value(self, name: str) -> Any:
        """The first non-null value of a result column or figure among the rows."""
        for row in self.rows:
            if row.get(name) is not None:
                return row[name]
            figures = row.get("figures") or {}
            if figures.get(name) is not None:
                return figures[name]
        return None


@dataclass(frozen=True)
class FingerResults:
    position: int
    stages: dict = field(default_factory=dict)        # stage name -> StageResult
    captures: int = 0
    retakes: int = 0
    skipped: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        return FingerPosition(self.position).label

    def stage(self, name: str) -> StageResult | None:
        return self.stages.get(name)


def session_results(database, session_uid: str) -> list[FingerResults]:
    """Results of every finger of a stored session, in finger order."""
    from sqlalchemy import select

    from db.models import RESULT_DETAILS, RESULT_FIGURES, CaptureRecord, EnrollmentSession, \
        Finger, PipelineRun, Result

    with database.read_session() as s:
        sid = s.scalar(select(EnrollmentSession.id).where(EnrollmentSession.uid == session_uid))
        if sid is None:
            return []
        fingers = {fid: pos for fid, pos in s.execute(
            select(Finger.id, Finger.position).join(CaptureRecord,
                                                    CaptureRecord.finger_id == Finger.id)
            .where(CaptureRecord.session_id == sid).distinct())}
        counts: dict[int, list[int]] = {}
        for fid, superseded, modality, step, frame in s.execute(
                select(CaptureRecord.finger_id, CaptureRecord.superseded,
                       CaptureRecord.modality, CaptureRecord.step, CaptureRecord.frame_index)
                .where(CaptureRecord.session_id == sid)):
            c = counts.setdefault(fid, [0, 0])
            if modality != "contact-frame" or frame == 0:
                c[0] += 1
                c[1] += bool(superseded)
        rows = s.execute(select(Result, PipelineRun.stage, PipelineRun.id)
                         .join(PipelineRun, PipelineRun.id == Result.pipeline_run_id)
                         .where(PipelineRun.session_id == sid, PipelineRun.status == "ok")
                         .order_by(Result.id)).all()
        # the newest ok run of each stage and finger (a retake makes the finger run again)
        newest: dict[tuple[int, str], int] = {}
        for res, stage, run_id in rows:
            key = (res.finger_id, stage)
            newest[key] = max(newest.get(key, 0), run_id)
        per: dict[int, dict[str, list]] = {}
        for res, stage, run_id in rows:
            if newest[(res.finger_id, stage)] != run_id:
                continue
            row = {k: getattr(res, k) for k in RESULT_FIGURES + RESULT_DETAILS}
            row["figures"] = dict(res.figures or {})
            row["capture_id"] = res.capture_id
            per.setdefault(res.finger_id, {}).setdefault(stage, []).append(row)
    out = []
    for fid, pos in sorted(fingers.items(), key=lambda kv: kv[1]):
        stages = {}
        for stage, srows in per.get(fid, {}).items():
            reason = next((r["reason"] for r in srows if r.get("reason")), None)
            stages[stage] = StageResult(stage, tuple(srows), reason)
        c = counts.get(fid, [0, 0])
        out.append(FingerResults(pos, stages, c[0], c[1]))
    return out


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


#: Columns of the results table: (header, stage name, how to get the text from a StageResult).
def _unwrap_text(r: StageResult) -> str:
    """``366x589 353x588`` (px, per scan), ``failed`` for a scan that could not be unwrapped."""
    return " ".join("failed" if row.get("reason") else
                    f"{row['figures'].get('width_px')}x{row['figures'].get('height_px')}"
                    for row in r.rows)


def _contactless_text(r: StageResult) -> str:
    """``3/3 1.2`` (photos registered of those offered, median reprojection error px)."""
    registered = [row for row in r.rows if (row.get("figures") or {}).get("registered")]
    errors = sorted(row["reprojection_error_px"] for row in registered
                    if row.get("reprojection_error_px") is not None)
    text = f"{len(registered)}/{len(r.rows)}"
    return text + (f" {_fmt(errors[len(errors) // 2])}" if errors else "")


def _contact_text(r: StageResult) -> str:
    """``0.03/0.06 7/8``: median generic and pose-aware scores over the registered frames, and
    the frames registered of those offered."""
    registered = [row for row in r.rows if row.get("score_pose_aware") is not None]

    def median(name):
        values = sorted(row[name] for row in registered if row.get(name) is not None)
        return values[len(values) // 2] if values else None
    return f"{_fmt(median('score_generic'))}/{_fmt(median('score_pose_aware'))} " \
           f"{len(registered)}/{len(r.rows)}"


COLUMNS = (
    ("unwrap px", "unwrap-generic", _unwrap_text),
    ("fusion mm", "fusion", lambda r: _fmt(r.value("fusion_error_mm"))),
    ("roll/pitch/yaw deg", "pose", lambda r: "/".join(
        _fmt(r.value(k), 2) for k in ("roll_deg", "pitch_deg", "yaw_deg"))
        + (f" ({_fmt(r.value('pose_confidence'), 2)})" if r.value("pose_confidence") is not None
           else "")),
    ("photos reg, px", "contactless-registration", _contactless_text),
    ("generic/pose-aware", "contact-registration", _contact_text),
    ("templates", "extract", lambda r: _fmt(r.value("templates"))),
    ("contact genuine", "extract", lambda r: _fmt(r.value("contact_genuine_median"))),
    ("3D vs contact", "extract", lambda r: ", ".join(
        _fmt(v) for v in (r.value("image_vs_contact") or {}).values()) or "-"),
)


def results_table(results: list[FingerResults], unavailable: dict[str, str] | None = None
                  ) -> list[list[str]]:
    """Rows (header first) of the per-finger table; a stage that is not available shows its
    note ("n/a"), one that declined its reason, one not stored "-"."""
    unavailable = unavailable or {}
    header = ["finger", "captures"] + [c[0] for c in COLUMNS]
    table = [header]
    for fr in results:
        row = [f"{fr.position:02d} {fr.label}",
               f"{fr.captures}" + (f" ({fr.retakes} retaken)" if fr.retakes else "")]
        for _title, stage, get in COLUMNS:
            if stage in unavailable:
                row.append("n/a")
                continue
            res = fr.stage(stage)
            if res is None:
                row.append("-")
            elif res.reason and not any(r.get("figures") for r in res.rows):
                row.append(f"declined: {res.reason}")
            else:
                try:
                    row.append(get(res))
                except (KeyError, TypeError, IndexError):
                    row.append("?")
        table.append(row)
    return table


def format_table(table: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
