"""db.sync: a session stored while it is recorded, finger by finger; retakes update the
superseded flags and sampled ranks; an interrupted sync is completed by the next; a session
that does not extend the stored one is refused."""
from __future__ import annotations

import pytest
from sqlalchemy import func, select

from db.engine import connect
from db.importer import ImportRefusedError
from db.models import CaptureRecord, EnrollmentSession, PendingBlob
from db.sync import sync_session
from db.verify import verify
from core.capture import sha256_file
from station.protocol import Protocol

from test_station_protocol import Bench


@pytest.fixture
def database(tmp_path):
    db = connect(f"sqlite:///{tmp_path / 'db.sqlite3'}", data_dir=tmp_path / "data")
    yield db
    db.close()


def _rows(database):
    with database.read_session() as s:
        return {r.source_id: r for r in s.scalars(select(CaptureRecord))}


def test_a_session_is_stored_finger_by_finger_and_extended(tmp_path, database):
    folder = tmp_path / "s"
    bench = Bench(folder, [2, 3])
    p = Protocol("P-1", [2, 3])
    for _ in range(6):
        bench.capture(p)
    first = sync_session(database, folder)
    assert first.status == "imported" and first.new_captures == 15
    assert sync_session(database, folder).status == "unchanged"
    # finger 3, plus a retake of finger 2's roll (replaces every frame, new sampled frames)
    for _ in range(6):
        bench.capture(p)
    p.retake(2, "contact-roll")
    bench.capture(p, frames=12)
    p.retake(2, "scan-left")
    bench.capture(p)
    second = sync_session(database, folder)
    assert second.status == "extended" and second.session_db_id == first.session_db_id
    assert second.new_captures == 15 + 12 + 1
    rows = _rows(database)
    manifest = bench.writer.manifest
    assert set(rows) == {c.id for c in manifest.all_captures()}
    in_use = {c.id for f in manifest.fingers for s in f.steps for c in s.current}
    assert {sid for sid, r in rows.items() if not r.superseded} == in_use
    sampled = {c.id: k for k, c in enumerate(
        sorted((c for c in manifest.finger(2).steps[5].current if c.sampled),
               key=lambda c: c.frame_index))}
    assert {sid: rows[sid].sample_index for sid in sampled} == sampled
    assert all(rows[c.id].sample_index is None
               for c in manifest.finger(2).steps[5].captures if c.id not in sampled)
    retake = next(c for c in manifest.finger(2).steps[0].captures if c.retake_of)
    assert rows[retake.id].retake_of_id == rows[retake.retake_of].id
    bench.writer.finish()
    assert sync_session(database, folder).status == "extended"
    with database.read_session() as s:
        row = s.scalar(select(EnrollmentSession))
        assert row.finished_at is not None and row.status == "complete"
    assert verify(database).ok


def test_an_interrupted_sync_is_completed_by_the_next(tmp_path, database, monkeypatch):
    import db.sync as sync

    folder = tmp_path / "s"
    bench = Bench(folder, [2])
    p = Protocol("P-1", [2])
    for _ in range(2):
        bench.capture(p)
    sync_session(database, folder)
    for _ in range(4):
        bench.capture(p)

    def stop(label):
        if label.startswith("sync stored"):
            raise KeyboardInterrupt("killed")      # as a kill after the first new file

    monkeypatch.setattr(sync, "crash_point", stop)
    with pytest.raises(KeyboardInterrupt):
        sync_session(database, folder)
    with database.read_session() as s:
        assert s.scalar(select(func.count()).select_from(CaptureRecord)) == 2
        assert s.scalar(select(func.count()).select_from(PendingBlob)) > 0
    monkeypatch.setattr(sync, "crash_point", lambda label: None)
    assert sync_session(database, folder).status == "extended"
    assert len(_rows(database)) == 2 + 3 + 10
    with database.read_session() as s:
        assert s.scalar(select(func.count()).select_from(PendingBlob)) == 0
    assert verify(database).ok


def test_a_session_that_does_not_extend_the_stored_one_is_refused(tmp_path, database):
    folder = tmp_path / "s"
    bench = Bench(folder, [2])
    p = Protocol("P-1", [2])
    bench.capture(p)
    sync_session(database, folder)
    bench.writer.close()
    other = tmp_path / "other"
    bench2 = Bench(other, [2])               # another recording with the same session id
    q = Protocol("P-1", [2])
    bench2.capture(q)
    bench2.capture(q)
    with pytest.raises(ImportRefusedError, match="does not extend it"):
        sync_session(database, other)
    assert len(_rows(database)) == 1          # nothing of the other recording was stored


@pytest.mark.parametrize("first_sync", [True, False])
def test_a_capture_recorded_while_the_manifest_is_read_waits_for_the_next_sync(
        tmp_path, database, monkeypatch, first_sync):
    import core.session as session_module

    folder = tmp_path / "s"
    bench = Bench(folder, [2])
    p = Protocol("P-1", [2])
    bench.capture(p)
    if not first_sync:
        sync_session(database, folder)
    bench.capture(p)
    check_files = session_module._check_files
    reads, written = [], []
    storing_read = 2 if first_sync else 1    # a first sync is an import, which reads again

    def writer_records_meanwhile(*args, **kwargs):
        reads.append(1)
        if len(reads) == storing_read:       # the station's writer replaces the manifest
            written.append(bench.capture(p))  # just after the read whose bytes are stored
        return check_files(*args, **kwargs)

    monkeypatch.setattr(session_module, "_check_files", writer_records_meanwhile)
    result = sync_session(database, folder)
    assert written and result.status == ("imported" if first_sync else "extended")
    assert len(_rows(database)) == 2          # the manifest as read; the third capture waits
    # what the runner takes a finger's inputs from: the session as read, all of it stored
    assert {c.id for c in result.session.manifest.all_captures()} == set(_rows(database))
    with database.read_session() as s:
        row = s.scalar(select(EnrollmentSession))
        assert row.source_sha256 != sha256_file(folder / "session.json")
    monkeypatch.setattr(session_module, "_check_files", check_files)
    assert sync_session(database, folder).status == "extended"
    assert len(_rows(database)) == 3
    assert verify(database).ok
