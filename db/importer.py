"""Ingest recorded sessions (and fpstation exports) into the database and the blob store.

Files are verified, then stored (atomically), then their rows committed in one transaction;
a killed import leaves a resumable session, never a row naming a missing file (docs/database.md).
"""
from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from sqlalchemy import delete, insert, select, update
from sqlalchemy.exc import DBAPIError, IntegrityError

from core.capture import sha256_bytes
from core.errors import SessionError
from core.finger import FingerPosition
from core.session import MANIFEST_NAME, Session, read_session
from db.blobstore import BlobStore, crash_point
from db.engine import Database
from db.errors import DatabaseError, WriteConflictError
from db.models import (Artifact, Blob, CaptureRecord, EnrollmentSession, Finger, PendingBlob,
                       PipelineRun, Result, SessionFile, Subject, utc_now)

MEDIA_TYPES = {".ply": "application/x-ply", ".png": "image/png", ".jpg": "image/jpeg",
               ".jpeg": "image/jpeg", ".tif": "image/tiff", ".tiff": "image/tiff",
               ".json": "application/json", ".npz": "application/x-npz",
               ".npy": "application/x-npy", ".fmr": "application/x-fmr", ".txt": "text/plain",
               ".csv": "text/csv"}


class SessionImportError(DatabaseError):
    """An import could not be done; nothing of the session was committed."""


class ImportRefusedError(SessionImportError):
    """The session is unusable (bad manifest, missing or corrupted file) or clashes with one stored."""


def media_type(path: str) -> str:
    return MEDIA_TYPES.get(Path(path).suffix.lower(), "application/octet-stream")


@dataclass(frozen=True)
class ImportResult:
    """What an import did: ``status`` is ``imported``, ``resumed`` or ``already-imported``."""

    session_uid: str
    status: str
    captures: int
    files_written: int
    bytes_written: int
    subject: str
    #: Rows written by the final unit of work, and the seconds it took (the metadata ingest rate).
    rows: int = 0
    rows_seconds: float = 0.0


def insert_ignore(session, database: Database, table, rows: list[dict], keys: list[str]) -> None:
    """INSERT ... ON CONFLICT (keys) DO NOTHING (SQLite, PostgreSQL; row by row elsewhere)."""
    if not rows:
        return
    if database.backend in ("postgresql", "sqlite"):
        if database.backend == "postgresql":
            from sqlalchemy.dialects.postgresql import insert as dialect_insert
        else:
            from sqlalchemy.dialects.sqlite import insert as dialect_insert
        session.execute(dialect_insert(table).on_conflict_do_nothing(index_elements=keys), rows)
        return
    for row in rows:  # other backends: check, then insert (a race ends in IntegrityError, retried)
        exists = select(*[table.c[k] for k in keys]).filter_by(**{k: row[k] for k in keys})
        if session.execute(exists).first() is None:
            session.execute(insert(table), row)


#: SQLSTATEs of a transaction the server rolled back to resolve a conflict between writers:
#: deadlock detected, serialization failure. Retried; so is a unique violation (23505), which a
#: concurrent insert of the same subject, finger or blob causes.
RETRY_SQLSTATES = frozenset({"40P01", "40001"})
UNIQUE_VIOLATION = "23505"
RETRY_ATTEMPTS = 5
#: First wait before a retry, seconds; doubled each time, with jitter (so that two writers that
#: deadlocked do not meet again at once).
RETRY_BACKOFF_S = 0.05


def sqlstate(exc: BaseException) -> str | None:
    """The SQLSTATE of a database error (psycopg 3 ``sqlstate``, psycopg 2 ``pgcode``), if any."""
    orig = getattr(exc, "orig", None)
    return getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)


def _conflict(exc: DBAPIError) -> bool:
    code = sqlstate(exc)
    if isinstance(exc, IntegrityError):
        return code is None or code == UNIQUE_VIOLATION  # backends without SQLSTATE: retry too
    return code in RETRY_SQLSTATES


def _retrying(action: Callable[[], Any], attempts: int = RETRY_ATTEMPTS,
              backoff_s: float = RETRY_BACKOFF_S, sleep: Callable[[float], None] = time.sleep):
    """Run a unit of work again when a concurrent writer made it conflict (by SQLSTATE: see
    :data:`RETRY_SQLSTATES`), waiting a little longer each time.

    Raises
    ------
    WriteConflictError
        Still conflicting after ``attempts`` tries.
    """
    for attempt in range(attempts):
        try:
            return action()
        except DBAPIError as exc:
            if not _conflict(exc):
                raise
            if attempt == attempts - 1:
                first = (str(exc.orig).strip().splitlines() or [type(exc.orig).__name__])[0]
                raise WriteConflictError(
                    f"gave up after {attempts} attempts: concurrent writers kept conflicting "
                    f"(SQLSTATE {sqlstate(exc) or 'unknown'}: {first}); nothing of this unit of "
                    "work was kept; run the command again") from exc
            sleep(backoff_s * 2 ** attempt * (0.5 + random.random()))


def _lock_session_row(s, database: Database, session_id: int) -> EnrollmentSession:
    stmt = select(EnrollmentSession).where(EnrollmentSession.id == session_id)
    if database.backend == "postgresql":
        stmt = stmt.with_for_update()
    return s.scalars(stmt).one()


class _Plan:
    """What a session import writes: files (with hashes) and the rows that will name them."""

    def __init__(self, session: Session, manifest_bytes: bytes):
        self.session = session
        self.manifest = session.manifest
        self.manifest_bytes = manifest_bytes
        self.manifest_sha256 = sha256_bytes(manifest_bytes)
        self.captures = self.manifest.all_captures()
        self.truth = dict(self.manifest.truth or {})
        files: dict[str, tuple[Path | None, int | None]] = {}
        for c in self.captures:
            files[c.sha256] = (session.path_of(c), c.size)
        for rel, sha in self.truth.items():
            files[sha] = (session.folder / rel, None)
        files[self.manifest_sha256] = (None, len(manifest_bytes))
        self.files = files

    @property
    def subject(self) -> str:
        return self.manifest.subject_pseudonym


def _read(folder: Path) -> _Plan:
    """Read and fully verify the session (every hash) before anything is written."""
    try:
        session = read_session(folder, verify=True)
    except SessionError as exc:
        raise ImportRefusedError(f"{exc}; nothing of the session was imported") from exc
    return _Plan(session, session.manifest_bytes)


def import_session(database: Database, folder: str | os.PathLike, *,
                   progress: Callable[[str], None] | None = None) -> ImportResult:
    """Import the recorded session in ``folder`` with all its captures and truth files.

    Importing a session that is already in the database is a no-op (``already-imported``) when
    its manifest is byte-identical, and refused (:class:`ImportRefusedError`) when it differs. An
    interrupted import is completed by running it again (``resumed``).

    Raises
    ------
    ImportRefusedError
        The folder is not a valid session (the message names the bad file), or a different session
        with the same id is stored. Nothing is written in that case.
    """
    say = progress or (lambda _msg: None)
    folder = Path(folder)
    plan = _read(folder)
    m = plan.manifest
    crash_point("verified")

    # Unit of work 1: the subject, the session row (status "importing"), claims on its files.
    def begin() -> tuple[int, str]:
        with database.session() as s:
            existing = s.scalar(select(EnrollmentSession).where(EnrollmentSession.uid == m.session_id))
            if existing is not None and existing.status == "complete":
                if existing.source_sha256 == plan.manifest_sha256:
                    return existing.id, "already-imported"
                raise ImportRefusedError(
                    f"session {m.session_id} is already in the database with other content "
                    f"(stored manifest sha256 {existing.source_sha256}, {folder / MANIFEST_NAME} "
                    f"has {plan.manifest_sha256}): it was changed after it was imported, or it is "
                    "another session with the same id; nothing was imported")
            subject = s.scalar(select(Subject).where(Subject.pseudonym == m.subject_pseudonym))
            if subject is None:
                subject = Subject(pseudonym=m.subject_pseudonym, consent=None)
                s.add(subject)
                s.flush()
            if existing is None:
                existing = EnrollmentSession(uid=m.session_id, subject_id=subject.id,
                                             status="importing")
                s.add(existing)
                state = "imported"
            else:
                state = "resumed"
                if existing.subject_id != subject.id:
                    existing.subject_id = subject.id
                s.execute(delete(PendingBlob).where(PendingBlob.session_id == existing.id))
            existing.station = m.station.id
            existing.operator = m.operator
            existing.started_at = m.started
            existing.finished_at = m.finished
            existing.source_sha256 = plan.manifest_sha256
            existing.meta = {"software_version": m.station.software_version,
                             "format_version": m.format_version, "source_folder": str(folder)}
            s.flush()
            s.execute(insert(PendingBlob), [{"session_id": existing.id, "sha256": sha}
                                            for sha in sorted(plan.files)])
            crash_point("claims inserted, not committed")
            return existing.id, state

    session_id, state = _retrying(begin)
    if state == "already-imported":  # the caller reports the outcome (ImportResult.status)
        return ImportResult(m.session_id, state, len(plan.captures), 0, 0, plan.subject)
    crash_point("claimed")

    # The files, each written atomically before any row names it.
    store: BlobStore = database.blobs
    written = nbytes = 0
    stored = store.put_bytes(plan.manifest_bytes, plan.manifest_sha256)
    crash_point("manifest stored")
    for sha, (path, size) in plan.files.items():
        if path is None:
            continue
        result = store.put_file(path, sha, expected_size=size)
        written += result.written
        nbytes += result.size if result.written else 0
        crash_point(f"stored {sha[:8]}")
    written += stored.written
    say(f"stored {written} new files ({nbytes} bytes) of session {m.session_id}")

    # Unit of work 2: every row of the session, at once.
    timing = {"rows": 0, "seconds": 0.0}

    def finish() -> str:
        start = time.perf_counter()
        with database.session() as s:
            row = _lock_session_row(s, database, session_id)
            if row.status == "complete":
                return "already-imported"
            timing["rows"] = _insert_session_rows(s, database, row, plan)
            crash_point("rows inserted")
            s.execute(delete(PendingBlob).where(PendingBlob.session_id == session_id))
            row.status = "complete"
            row.imported_at = utc_now()
        timing["seconds"] = time.perf_counter() - start
        return state

    final = _retrying(finish)
    crash_point("committed")
    return ImportResult(m.session_id, final, len(plan.captures), written, nbytes, plan.subject,
                        timing["rows"], timing["seconds"])


def sample_positions(session: Session) -> tuple[dict[str, int], set[str]]:
    """Per capture id: the rank of each sampled frame (0..7) of its finger; and the ids that a
    retake replaced."""
    sample_index: dict[str, int] = {}
    superseded: set[str] = set()
    for finger in session.manifest.fingers:
        for k, c in enumerate(session.sampled_frames(finger.position)):
            if not c.sampled_pages:
                sample_index[c.id] = k
        superseded |= {c.retake_of for c in session.captures(finger.position,
                                                              include_retaken=True)
                       if c.retake_of}
    return sample_index, superseded


def capture_row(c, session_row_id: int, finger_id: int, sample_index: int | None,
                superseded: bool) -> dict:
    """The ``capture`` row of one session capture (without its retake link)."""
    meta = dict(c.meta)
    if c.sampled or c.sampled_pages:
        meta["_session"] = {"sampled": c.sampled, "sampled_pages": list(c.sampled_pages)}
    return {
        "session_id": session_row_id, "finger_id": finger_id,
        "modality": c.modality.value, "step": c.step, "source_id": c.id,
        "frame_index": c.frame_index, "sample_index": sample_index,
        "superseded": superseded, "blob_sha256": c.sha256, "source_path": c.path,
        "size": c.size, "media_type": media_type(c.path), "device_kind": c.device.kind,
        "device_model": c.device.model, "device_serial": c.device.serial,
        "device_firmware": c.device.firmware, "device_url": c.device.url,
        "quality": dict(c.quality), "meta": meta, "captured_at": c.timestamp,
        "stored_at": utc_now()}


def _insert_session_rows(s, database: Database, row: EnrollmentSession, plan: _Plan) -> int:
    """Insert the session's blob, finger, file and capture rows; returns how many rows."""
    m = plan.manifest
    # Blobs first (shared between sessions: insert-or-ignore).
    sizes: dict[str, tuple[int, str]] = {}
    for c in plan.captures:
        sizes[c.sha256] = (c.size, media_type(c.path))
    for rel, sha in plan.truth.items():
        path = plan.session.folder / rel
        sizes.setdefault(sha, (path.stat().st_size, media_type(rel)))
    sizes[plan.manifest_sha256] = (len(plan.manifest_bytes), "application/json")
    insert_ignore(s, database, Blob.__table__,
                  [{"sha256": sha, "size": size, "media_type": mt, "created_at": utc_now()}
                   for sha, (size, mt) in sorted(sizes.items())], ["sha256"])
    # Fingers of the subject (shared between sessions: insert-or-ignore).
    positions = sorted({int(f.position) for f in m.fingers})
    insert_ignore(s, database, Finger.__table__,
                  [{"subject_id": row.subject_id, "position": p,
                    "kind": FingerPosition(p).kind.value if p else None} for p in positions],
                  ["subject_id", "position"])
    finger_ids = {pos: fid for fid, pos in s.execute(
        select(Finger.id, Finger.position).where(Finger.subject_id == row.subject_id))}
    # Files that are not captures.
    s.execute(delete(SessionFile).where(SessionFile.session_id == row.id))
    files = [{"session_id": row.id, "path": MANIFEST_NAME, "role": "manifest",
              "blob_sha256": plan.manifest_sha256}]
    files += [{"session_id": row.id, "path": rel, "role": "truth", "blob_sha256": sha}
              for rel, sha in sorted(plan.truth.items())]
    s.execute(insert(SessionFile), files)
    # Captures, then their retake links.
    sample_index, superseded = sample_positions(plan.session)
    rows = [capture_row(c, row.id, finger_ids[int(c.position)], sample_index.get(c.id),
                        c.id in superseded) for c in plan.captures]
    ids: dict[str, int] = {}
    if rows:
        result = s.execute(insert(CaptureRecord).returning(
            CaptureRecord.id, CaptureRecord.source_id, sort_by_parameter_order=True), rows)
        ids = {source_id: cid for cid, source_id in result}
    links = [{"id": ids[c.id], "retake_of_id": ids[c.retake_of]}
             for c in plan.captures if c.retake_of and c.retake_of in ids]
    if links:
        s.execute(update(CaptureRecord), links)
    return len(sizes) + len(positions) + len(files) + len(rows)


# --------------------------------------------------------------------------------------------
# Derived data: what pipeline stages (and the export round trip) record.
# --------------------------------------------------------------------------------------------

def start_run(database: Database, stage: str, code_version: str, *, session_uid: str | None = None,
              finger_id: int | None = None, parameters: dict | None = None) -> int:
    """Record that a pipeline stage started; returns the run's id."""
    with database.session() as s:
        session_id = None
        if session_uid is not None:
            session_id = s.scalar(select(EnrollmentSession.id)
                                  .where(EnrollmentSession.uid == session_uid))
            if session_id is None:
                raise DatabaseError(f"no session {session_uid!r} in the database; import it first")
        run = PipelineRun(stage=stage, code_version=code_version, session_id=session_id,
                          finger_id=finger_id, parameters=dict(parameters or {}))
        s.add(run)
        s.flush()
        return run.id


def finish_run(database: Database, run_id: int, *, status: str = "ok",
               error_message: str | None = None, duration_s: float | None = None) -> None:
    """Record the end of a pipeline run (``ok`` or ``failed`` with its error message)."""
    if status not in ("ok", "failed"):
        raise DatabaseError(f"a run ends 'ok' or 'failed', not {status!r}")
    with database.session() as s:
        run = s.get(PipelineRun, run_id)
        if run is None:
            raise DatabaseError(f"no pipeline run {run_id}")
        run.status = status
        run.error_message = error_message
        if duration_s is None:
            duration_s = (utc_now() - run.started_at).total_seconds()
        run.duration_s = float(duration_s)


def store_artifact(database: Database, finger_id: int, kind: str, name: str, data: bytes, *,
                   media: str, subtype: str = "", ppi: float | None = None,
                   pipeline_run_id: int | None = None, source_capture_id: int | None = None,
                   source_artifact_id: int | None = None, meta: dict | None = None) -> int:
    """Store a derived file (written atomically first) and its row; returns the artifact id."""
    if kind not in ("image", "cloud", "template", "minutiae", "other"):
        raise DatabaseError(f"artifact kind {kind!r} must be image, cloud, template, minutiae "
                            "or other")
    stored = database.blobs.put_bytes(data)
    with database.session() as s:
        insert_ignore(s, database, Blob.__table__, [{
            "sha256": stored.sha256, "size": stored.size, "media_type": media,
            "created_at": utc_now()}], ["sha256"])
        art = Artifact(finger_id=finger_id, kind=kind, subtype=subtype, name=name,
                       blob_sha256=stored.sha256, media_type=media, ppi=ppi,
                       pipeline_run_id=pipeline_run_id, source_capture_id=source_capture_id,
                       source_artifact_id=source_artifact_id, meta=dict(meta or {}))
        s.add(art)
        s.flush()
        return art.id


def record_result(database: Database, finger_id: int, stage: str, *,
                  session_id: int | None = None, pipeline_run_id: int | None = None,
                  capture_id: int | None = None, method: str | None = None,
                  reason: str | None = None, inliers: int | None = None,
                  figures: dict | None = None, **columns: float | None) -> int:
    """Record a stage's figures for a finger (named columns of :class:`Result`, others in figures).

    ``capture_id`` names the capture a per-capture result belongs to (a contact frame, a photo),
    ``method`` how the stage got it, ``reason`` why it declined (then the figures may be empty).
    """
    from db.models import RESULT_FIGURES
    unknown = set(columns) - set(RESULT_FIGURES)
    if unknown:
        raise DatabaseError(f"unknown result figures {sorted(unknown)}; put them in figures=")
    with database.session() as s:
        res = Result(finger_id=finger_id, stage=stage, session_id=session_id,
                     pipeline_run_id=pipeline_run_id, capture_id=capture_id, method=method,
                     reason=reason, inliers=None if inliers is None else int(inliers),
                     figures=dict(figures or {}), **columns)
        s.add(res)
        s.flush()
        return res.id


def import_sessions(database: Database, folders: Iterable[str | os.PathLike],
                    progress: Callable[[str], None] | None = None) -> list[ImportResult]:
    return [import_session(database, f, progress=progress) for f in folders]


def is_export(folder: str | os.PathLike) -> bool:
    """True when ``folder`` is an fpstation export (see docs/formats/export.md), not a session."""
    return (Path(folder) / "export.json").is_file()


def folder_kind(folder: str | os.PathLike) -> str:
    """``"session"`` or ``"export"``: what an import folder holds (its ``session.json`` or its
    ``export.json``).

    Raises
    ------
    ImportRefusedError
        The folder does not exist, is an export that was never finished ("incomplete export":
        export files but no ``export.json``), or is neither.
    """
    folder = Path(folder)
    if not folder.is_dir():
        what = "is a file" if folder.exists() else "does not exist"
        raise ImportRefusedError(f"{folder} {what}; give the folder of a recorded session or of "
                                 "an fpstation export")
    if is_export(folder):
        return "export"
    if (folder / MANIFEST_NAME).is_file():
        return "session"
    if (folder / "subjects").is_dir() or (folder / "manifest.json").is_file() \
            or folder.name.endswith(".partial"):
        raise ImportRefusedError(
            f"{folder} is an incomplete export: it has export files but no export.json, which an "
            "export writes last, so the export was interrupted (or is still running); export "
            "again and import the new folder")
    raise ImportRefusedError(f"{folder} is neither a recorded session (no {MANIFEST_NAME}) nor an "
                             "fpstation export (no export.json); nothing was imported")
