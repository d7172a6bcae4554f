"""The database schema as SQLAlchemy 2.x typed declarative models (see docs/database.md).

Every change here needs an Alembic revision in db/migrations/versions (a test compares them).
"""
from __future__ import annotations

from datetime import datetime, timezone
from typing import Any, Optional

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class UTCDateTime(TypeDecorator):
    """A timezone-aware UTC timestamp on every backend (SQLite stores it naive, we re-attach UTC)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("timestamps stored in the database must be timezone-aware (UTC)")
        value = value.astimezone(timezone.utc)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=timezone.utc)
        return value.astimezone(timezone.utc)


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {datetime: UTCDateTime, dict[str, Any]: JSON, str: String(255)}


class Subject(Base):
    """A person enrolled, known only by a pseudonym."""

    __tablename__ = "subject"

    id: Mapped[int] = mapped_column(primary_key=True)
    pseudonym: Mapped[str] = mapped_column(String(64), unique=True)
    #: True (given), False (refused or withdrawn) or None (the source did not record it).
    consent: Mapped[Optional[bool]] = mapped_column(Boolean)
    consent_scope: Mapped[Optional[str]] = mapped_column(String(255))
    consent_at: Mapped[Optional[datetime]]
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    sessions: Mapped[list["EnrollmentSession"]] = relationship(back_populates="subject")
    fingers: Mapped[list["Finger"]] = relationship(back_populates="subject")


class EnrollmentSession(Base):
    """One visit at a booth (a recorded session folder, or a live enrollment)."""

    __tablename__ = "session"

    id: Mapped[int] = mapped_column(primary_key=True)
    uid: Mapped[str] = mapped_column(String(64), unique=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subject.id", ondelete="RESTRICT"), index=True)
    station: Mapped[str] = mapped_column(String(128), default="unknown")
    operator: Mapped[Optional[str]] = mapped_column(String(128))
    started_at: Mapped[Optional[datetime]]
    finished_at: Mapped[Optional[datetime]]
    #: ``importing`` (an import has begun and not committed yet), ``complete``, ``aborted``.
    status: Mapped[str] = mapped_column(String(16), default="importing")
    #: sha256 of the manifest the session was imported from (to tell a re-import from a clash).
    source_sha256: Mapped[Optional[str]] = mapped_column(String(64))
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    imported_at: Mapped[datetime] = mapped_column(default=utc_now)

    subject: Mapped[Subject] = relationship(back_populates="sessions")
    captures: Mapped[list["CaptureRecord"]] = relationship(back_populates="session")


class Finger(Base):
    """One finger of a subject (ISO/IEC 19794-2 position code and finger kind)."""

    __tablename__ = "finger"
    __table_args__ = (UniqueConstraint("subject_id", "position", name="uq_finger_subject_position"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    subject_id: Mapped[int] = mapped_column(ForeignKey("subject.id", ondelete="RESTRICT"))
    position: Mapped[int] = mapped_column(Integer)
    kind: Mapped[Optional[str]] = mapped_column(String(16))

    subject: Mapped[Subject] = relationship(back_populates="fingers")


class Blob(Base):
    """A stored file, named by the sha256 of its bytes (see db/blobstore.py)."""

    __tablename__ = "blob"

    sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    size: Mapped[int] = mapped_column(BigInteger)
    media_type: Mapped[str] = mapped_column(String(64), default="application/octet-stream")
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class PendingBlob(Base):
    """A blob an unfinished import is writing: not yet referenced, but not an orphan either."""

    __tablename__ = "pending_blob"

    session_id: Mapped[int] = mapped_column(
        ForeignKey("session.id", ondelete="CASCADE"), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)


class SessionFile(Base):
    """A file of a recorded session that is not a capture: its manifest and its truth files."""

    __tablename__ = "session_file"

    session_id: Mapped[int] = mapped_column(
        ForeignKey("session.id", ondelete="RESTRICT"), primary_key=True)
    #: Path inside the session folder (``session.json``, ``truth/...``).
    path: Mapped[str] = mapped_column(String(512), primary_key=True)
    #: ``manifest`` or ``truth``.
    role: Mapped[str] = mapped_column(String(16))
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blob.sha256", ondelete="RESTRICT"), index=True)


class CaptureRecord(Base):
    """One raw capture: modality, protocol step, stored file, device identity, quality, time."""

    __tablename__ = "capture"
    __table_args__ = (
        UniqueConstraint("session_id", "source_path", name="uq_capture_session_source_path"),
        Index("ix_capture_finger_modality", "finger_id", "modality"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("session.id", ondelete="RESTRICT"))
    finger_id: Mapped[int] = mapped_column(ForeignKey("finger.id", ondelete="RESTRICT"))
    modality: Mapped[str] = mapped_column(String(32))
    step: Mapped[str] = mapped_column(String(64))
    #: The capture's id in its session (``02-contact-roll-7``).
    source_id: Mapped[str] = mapped_column(String(64))
    #: Contact frames: index in the rolling sequence (None for a multi-page sequence file).
    frame_index: Mapped[Optional[int]] = mapped_column(Integer)
    #: Index of a contact frame among the frames sampled from its rolling sequence, else None.
    sample_index: Mapped[Optional[int]] = mapped_column(Integer)
    #: True when a later capture retakes (replaces) this one.
    superseded: Mapped[bool] = mapped_column(Boolean, default=False)
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blob.sha256", ondelete="RESTRICT"), index=True)
    #: The file's path inside the session folder it was imported from.
    source_path: Mapped[str] = mapped_column(String(512))
    size: Mapped[int] = mapped_column(BigInteger)
    media_type: Mapped[str] = mapped_column(String(64))
    device_kind: Mapped[str] = mapped_column(String(64))
    device_model: Mapped[str] = mapped_column(String(128), default="unknown")
    device_serial: Mapped[str] = mapped_column(String(128), default="unknown")
    device_firmware: Mapped[str] = mapped_column(String(128), default="unknown")
    device_url: Mapped[str] = mapped_column(String(512), default="")
    quality: Mapped[dict[str, Any]] = mapped_column(default=dict)
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    captured_at: Mapped[datetime]
    stored_at: Mapped[datetime] = mapped_column(default=utc_now)
    retake_of_id: Mapped[Optional[int]] = mapped_column(ForeignKey("capture.id", ondelete="SET NULL"))

    session: Mapped[EnrollmentSession] = relationship(back_populates="captures")
    finger: Mapped[Finger] = relationship()
    blob: Mapped[Blob] = relationship()
    retake_of: Mapped[Optional["CaptureRecord"]] = relationship(remote_side=[id])


class PipelineRun(Base):
    """One run of a pipeline stage: code version, parameters, duration, status, error."""

    __tablename__ = "pipeline_run"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("session.id", ondelete="RESTRICT"), index=True)
    finger_id: Mapped[Optional[int]] = mapped_column(ForeignKey("finger.id", ondelete="RESTRICT"))
    stage: Mapped[str] = mapped_column(String(64))
    code_version: Mapped[str] = mapped_column(String(64))
    parameters: Mapped[dict[str, Any]] = mapped_column(default=dict)
    started_at: Mapped[datetime] = mapped_column(default=utc_now)
    duration_s: Mapped[Optional[float]] = mapped_column(Float)
    #: ``running``, ``ok`` or ``failed``.
    status: Mapped[str] = mapped_column(String(16), default="running")
    error_message: Mapped[Optional[str]] = mapped_column(Text)


class Artifact(Base):
    """A derived file (image, point cloud, template) with the run and the inputs that made it."""

    __tablename__ = "artifact"

    id: Mapped[int] = mapped_column(primary_key=True)
    finger_id: Mapped[int] = mapped_column(ForeignKey("finger.id", ondelete="RESTRICT"), index=True)
    pipeline_run_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("pipeline_run.id", ondelete="RESTRICT"))
    source_capture_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("capture.id", ondelete="RESTRICT"), index=True)
    source_artifact_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("artifact.id", ondelete="RESTRICT"), index=True)
    #: ``image`` (2D, e.g. unwrapped-3d), ``cloud``, ``template`` (ISO/ANSI bytes) or ``other``.
    kind: Mapped[str] = mapped_column(String(16))
    #: For images the core.image.ImageModality value; for templates the format (iso, ansi).
    subtype: Mapped[str] = mapped_column(String(32), default="")
    name: Mapped[str] = mapped_column(String(128))
    blob_sha256: Mapped[str] = mapped_column(ForeignKey("blob.sha256", ondelete="RESTRICT"), index=True)
    media_type: Mapped[str] = mapped_column(String(64))
    ppi: Mapped[Optional[float]] = mapped_column(Float)
    meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    finger: Mapped[Finger] = relationship()
    blob: Mapped[Blob] = relationship()
    pipeline_run: Mapped[Optional[PipelineRun]] = relationship()


class Result(Base):
    """The figures one pipeline stage produced for one finger (units in the column names)."""

    __tablename__ = "result"

    id: Mapped[int] = mapped_column(primary_key=True)
    finger_id: Mapped[int] = mapped_column(ForeignKey("finger.id", ondelete="RESTRICT"), index=True)
    session_id: Mapped[Optional[int]] = mapped_column(ForeignKey("session.id", ondelete="RESTRICT"))
    pipeline_run_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("pipeline_run.id", ondelete="RESTRICT"))
    stage: Mapped[str] = mapped_column(String(64))
    fusion_error_mm: Mapped[Optional[float]] = mapped_column(Float)
    fusion_rms_mm: Mapped[Optional[float]] = mapped_column(Float)
    roll_deg: Mapped[Optional[float]] = mapped_column(Float)
    pitch_deg: Mapped[Optional[float]] = mapped_column(Float)
    yaw_deg: Mapped[Optional[float]] = mapped_column(Float)
    pose_confidence: Mapped[Optional[float]] = mapped_column(Float)
    reprojection_error_px: Mapped[Optional[float]] = mapped_column(Float)
    reprojection_error_periods: Mapped[Optional[float]] = mapped_column(Float)
    score_generic: Mapped[Optional[float]] = mapped_column(Float)
    score_pose_aware: Mapped[Optional[float]] = mapped_column(Float)
    #: Confidence (0-1) of each pose angle; ``pose_confidence`` is the overall one.
    roll_confidence: Mapped[Optional[float]] = mapped_column(Float)
    pitch_confidence: Mapped[Optional[float]] = mapped_column(Float)
    yaw_confidence: Mapped[Optional[float]] = mapped_column(Float)
    #: Correspondences the stage's final estimate rests on (fusion, registration).
    inliers: Mapped[Optional[int]] = mapped_column(Integer)
    #: For a result that belongs to one capture (a contact frame, a photo): that capture.
    capture_id: Mapped[Optional[int]] = mapped_column(
        ForeignKey("capture.id", ondelete="RESTRICT"), index=True)
    #: How the stage reached its result (fusion: ``minutiae`` or ``geometry``; camera: ``dlt``...).
    method: Mapped[Optional[str]] = mapped_column(String(32))
    #: Why the stage declined to give a result (not fused, not registered); None when it did.
    reason: Mapped[Optional[str]] = mapped_column(Text)
    #: Any other figure of the stage, by name.
    figures: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utc_now)

    finger: Mapped[Finger] = relationship()
    pipeline_run: Mapped[Optional[PipelineRun]] = relationship()
    capture: Mapped[Optional[CaptureRecord]] = relationship()


#: Result columns holding a figure (exported and compared by name).
RESULT_FIGURES = ("fusion_error_mm", "fusion_rms_mm", "roll_deg", "pitch_deg", "yaw_deg",
                  "pose_confidence", "reprojection_error_px", "reprojection_error_periods",
                  "score_generic", "score_pose_aware", "roll_confidence", "pitch_confidence",
                  "yaw_confidence")
#: Result columns that are not float figures (exported as they are, by name).
RESULT_DETAILS = ("inliers", "method", "reason")
