"""Crash safety of the import: SIGKILL at 20 random points, then verify, then re-run to completion.

Each kill happens in a forked child at one of the importer's crash points (between any two durable
steps, and in the middle of a blob write); runs on SQLite and (when configured) PostgreSQL.
"""
from __future__ import annotations

import multiprocessing
import os
import random
import signal
from pathlib import Path

from sqlalchemy import select

from db_helpers import data_dir, db_url, make_session  # noqa: F401  (fixtures)
from core.session import read_session
from db import blobstore
from db.engine import connect
from db.importer import import_session
from db.models import Artifact, Blob, CaptureRecord, EnrollmentSession, PendingBlob, SessionFile
from db.verify import verify

KILLS = 20


def _child(url: str, data: str, folder: str, crash_at: int) -> None:
    os.environ[blobstore.CRASH_ENV] = str(crash_at)
    blobstore.reset_crash_points()
    db = connect(url, data)
    import_session(db, folder)
    db.close()
    os._exit(0)


def _count_points(url: str, data: str, folder: str, out: str) -> None:
    os.environ[blobstore.CRASH_ENV] = str(10 ** 9)
    blobstore.reset_crash_points()
    db = connect(url, data)
    import_session(db, folder)
    db.close()
    Path(out).write_text(str(blobstore.crash_points_passed()))
    os._exit(0)


def _assert_consistent(db, data_dir: Path) -> None:
    report = verify(db)
    assert report.ok, "\n".join(report.lines())
    with db.read_session() as s:
        named = set(s.scalars(select(CaptureRecord.blob_sha256)))
        named |= set(s.scalars(select(Artifact.blob_sha256)))
        named |= set(s.scalars(select(SessionFile.blob_sha256)))
        named |= set(s.scalars(select(Blob.sha256)))
    for sha in named:                       # no row points to a missing file
        assert db.blobs.exists(sha), sha
    for path in data_dir.rglob("*"):       # nothing half-written outside tmp/
        rel = path.relative_to(data_dir)
        if path.is_dir() or rel.parts[0] == "tmp":
            continue
        assert rel.parts[0] == "blobs", rel
        assert blobstore.SHA256_RE.match(path.name), rel
        assert db.blobs.hash_of(path.name) == path.name, f"{rel} is half-written or corrupted"


def test_sigkill_during_import_at_random_points(db_url, data_dir, tmp_path):
    ctx = multiprocessing.get_context("fork")
    connect(db_url, data_dir).close()
    probe = make_session(tmp_path / "probe", seed=900, frames=8, photos=True)
    out = tmp_path / "points.txt"
    p = ctx.Process(target=_count_points, args=(db_url, str(data_dir), str(probe), str(out)))
    p.start()
    p.join(timeout=60)
    assert p.exitcode == 0
    total = int(out.read_text())
    assert total >= KILLS, f"only {total} crash points"
    rng = random.Random(20261213)
    points = sorted(rng.sample(range(1, total + 1), KILLS))
    db = connect(db_url, data_dir)
    try:
        for k, point in enumerate(points):
            folder = make_session(tmp_path / f"s{k}", seed=901 + k, frames=8)
            db.engine.dispose()                  # no connection shared with the forked child
            p = ctx.Process(target=_child, args=(db_url, str(data_dir), str(folder), point))
            p.start()
            p.join(timeout=60)
            assert p.exitcode == -signal.SIGKILL, f"crash point {point} of {total} was not reached"
            _assert_consistent(db, data_dir)
            result = import_session(db, folder)          # re-running completes the session
            assert result.status in ("imported", "resumed", "already-imported")
            uid = read_session(folder).manifest.session_id
            with db.read_session() as s:
                row = s.scalar(select(EnrollmentSession).where(EnrollmentSession.uid == uid))
                assert row.status == "complete"
                n = len(s.scalars(select(CaptureRecord.id)
                                  .where(CaptureRecord.session_id == row.id)).all())
                assert n == len(read_session(folder).manifest.all_captures())
                assert s.scalars(select(PendingBlob)).all() == []
            _assert_consistent(db, data_dir)
            assert not verify(db).interrupted
    finally:
        db.close()
