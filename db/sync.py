"""Storing a session that is still being recorded: each sync adds what was captured since.

The station stores its session after each finger so that the pipeline's results (which name
capture rows) can be stored while the next finger is captured; docs/database.md ("Sessions in
progress").
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from sqlalchemy import delete, insert, select, update

from core.errors import SessionError
from core.finger import FingerPosition
from core.session import MANIFEST_NAME, Session, read_session
from core.session_manifest import SessionManifest
from db.blobstore import crash_point
from db.engine import Database
from db.importer import (ImportRefusedError, _lock_session_row, _retrying, capture_row,
                         import_session, insert_ignore, media_type, sample_positions)
from db.models import (Blob, CaptureRecord, EnrollmentSession, Finger, PendingBlob, SessionFile,
                       utc_now)

__all__ = ["SyncResult", "sync_session"]


@dataclass(frozen=True)
class SyncResult:
    """What a sync did: ``status`` is ``imported`` (first time), ``extended`` (new captures
    added), ``unchanged``, or the import's ``resumed`` / ``already-imported``.

    ``session`` is the session as this sync read it: every capture it lists is in the database
    (the runner takes a finger's inputs from it rather than reading the folder again, when the
    writer may have recorded more meanwhile)."""

    session_uid: str
    session_db_id: int
    status: str
    new_captures: int
    session: Session | None = field(default=None, compare=False, repr=False)


def sync_session(database: Database, folder: str | os.PathLike) -> SyncResult:
    """Store the session in ``folder`` as it stands now, adding to an earlier sync of it.

    The first sync is an ordinary :func:`db.importer.import_session` (every file verified). A
    later one accepts a manifest that *extends* the stored one: the stored manifest was not
    finished, the header is the same, and every stored capture is still listed with the same
    file and hash (a session writer only appends). Its new files are stored (each checked
    against its hash while copied), then in one transaction the new capture rows, their retake
    links, the superseded flags and sampled ranks of the whole session, the manifest and the
    finish time. A crash leaves the previous sync intact; syncing again completes it.

    Raises
    ------
    ImportRefusedError
        Not a session, or a session stored with other content that this one does not extend.
    """
    folder = Path(folder)
    try:
        # One read of the manifest (the writer replaces it atomically): the bytes stored are
        # the ones parsed, even while the station records the next finger.
        session = read_session(folder, verify=False)
    except SessionError as exc:
        raise ImportRefusedError(f"{exc}; nothing of the session was stored") from exc
    m = session.manifest
    manifest_bytes = session.manifest_bytes
    from core.capture import sha256_bytes
    manifest_sha = sha256_bytes(manifest_bytes)

    with database.read_session() as s:
        row = s.scalar(select(EnrollmentSession).where(EnrollmentSession.uid == m.session_id))
        stored = None
        if row is not None and row.status == "complete":
            if row.source_sha256 == manifest_sha:
                return SyncResult(m.session_id, row.id, "unchanged", 0, session)
            stored_sha = s.scalar(select(SessionFile.blob_sha256).where(
                SessionFile.session_id == row.id, SessionFile.role == "manifest"))
            stored = SessionManifest.from_json(database.blobs.read_bytes(stored_sha),
                                               source=f"stored manifest of {m.session_id}")
            known = {source_id: (path, sha) for source_id, path, sha in s.execute(
                select(CaptureRecord.source_id, CaptureRecord.source_path,
                       CaptureRecord.blob_sha256).where(CaptureRecord.session_id == row.id))}
            session_db_id = row.id
    if stored is None:
        result = import_session(database, folder)
        with database.read_session() as s:
            sid = s.scalar(select(EnrollmentSession.id)
                           .where(EnrollmentSession.uid == m.session_id))
        return SyncResult(m.session_id, sid, result.status, result.captures, session)

    problem = _extension_problem(stored, m, known)
    if problem:
        raise ImportRefusedError(
            f"session {m.session_id} is already in the database with other content and "
            f"{folder / MANIFEST_NAME} does not extend it ({problem}); nothing was stored")
    new = [c for c in m.all_captures() if c.id not in known]
    files = {c.sha256: (session.path_of(c), c.size) for c in new}

    def claim() -> None:
        with database.session() as s:
            s.execute(delete(PendingBlob).where(PendingBlob.session_id == session_db_id))
            claims = sorted(set(files) | {manifest_sha})
            s.execute(insert(PendingBlob), [{"session_id": session_db_id, "sha256": sha}
                                            for sha in claims])

    _retrying(claim)
    crash_point("sync claimed")
    database.blobs.put_bytes(manifest_bytes, manifest_sha)
    for sha, (path, size) in files.items():
        database.blobs.put_file(path, sha, expected_size=size)
        crash_point(f"sync stored {sha[:8]}")

    def commit() -> None:
        with database.session() as s:
            srow = _lock_session_row(s, database, session_db_id)
            present = set(s.scalars(select(CaptureRecord.source_id)
                                    .where(CaptureRecord.session_id == session_db_id)))
            todo = [c for c in new if c.id not in present]
            sizes = {c.sha256: (c.size, media_type(c.path)) for c in todo}
            sizes[manifest_sha] = (len(manifest_bytes), "application/json")
            insert_ignore(s, database, Blob.__table__,
                          [{"sha256": sha, "size": size, "media_type": mt,
                            "created_at": utc_now()} for sha, (size, mt) in sorted(sizes.items())],
                          ["sha256"])
            positions = sorted({int(f.position) for f in m.fingers})
            insert_ignore(s, database, Finger.__table__,
                          [{"subject_id": srow.subject_id, "position": p,
                            "kind": FingerPosition(p).kind.value} for p in positions],
                          ["subject_id", "position"])
            finger_ids = {pos: fid for fid, pos in s.execute(
                select(Finger.id, Finger.position).where(Finger.subject_id == srow.subject_id))}
            sample_index, superseded = sample_positions(session)
            rows = [capture_row(c, session_db_id, finger_ids[int(c.position)],
                                sample_index.get(c.id), c.id in superseded) for c in todo]
            if rows:
                s.execute(insert(CaptureRecord), rows)
            ids = {source_id: cid for cid, source_id in s.execute(
                select(CaptureRecord.id, CaptureRecord.source_id)
                .where(CaptureRecord.session_id == session_db_id))}
            links = [{"id": ids[c.id], "retake_of_id": ids[c.retake_of]}
                     for c in todo if c.retake_of and c.retake_of in ids]
            flags = [{"id": cid, "superseded": sid in superseded,
                      "sample_index": sample_index.get(sid)} for sid, cid in ids.items()]
            for batch in (links, flags):
                if batch:
                    s.execute(update(CaptureRecord), batch)
            s.execute(update(SessionFile)
                      .where(SessionFile.session_id == session_db_id,
                             SessionFile.role == "manifest")
                      .values(blob_sha256=manifest_sha))
            s.execute(delete(PendingBlob).where(PendingBlob.session_id == session_db_id))
            srow.finished_at = m.finished
            srow.source_sha256 = manifest_sha
            srow.meta = {**(srow.meta or {}), "source_folder": str(folder)}

    _retrying(commit)
    crash_point("sync committed")
    return SyncResult(m.session_id, session_db_id, "extended", len(new), session)


def _extension_problem(stored: SessionManifest, new: SessionManifest,
                       known: dict[str, tuple[str, str]]) -> str | None:
    """Why ``new`` is not ``stored`` with more captures appended (None if it is)."""
    if stored.finished is not None:
        return "the stored session was finished"
    for name in ("session_id", "operator", "subject_pseudonym", "started", "station"):
        if getattr(stored, name) != getattr(new, name):
            return f"{name} differs"
    if stored.truth != new.truth and stored.truth:
        return "the truth files differ"
    listed = {c.id: (c.path, c.sha256) for c in new.all_captures()}
    for source_id, (path, sha) in known.items():
        if listed.get(source_id) != (path, sha):
            return f"capture {source_id} is no longer listed as stored"
    return None
