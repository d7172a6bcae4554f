"""``fpstation import``: sessions ingested whole, idempotently; bad input refused; concurrent imports.

Runs on SQLite and, when FPSTATION_TEST_POSTGRES_URL is set, PostgreSQL.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from sqlalchemy import func, select

from db_helpers import REPO, data_dir, database, db_url, make_session, run_cli  # noqa: F401
from core.capture import sha256_file
from core.session import read_session
from db.engine import connect
from db.importer import ImportRefusedError, import_session
from db.models import (Blob, CaptureRecord, EnrollmentSession, Finger, PendingBlob, SessionFile,
                       Subject)
from db.verify import verify


def _count(database, model) -> int:
    with database.read_session() as s:
        return s.scalar(select(func.count()).select_from(model))


def test_import_stores_every_capture_and_file(database, tmp_path):
    folder = make_session(tmp_path / "s1", seed=1, fingers=(2, 7), frames=10, retake=True)
    session = read_session(folder)
    result = import_session(database, folder)
    assert result.status == "imported"
    all_caps = session.manifest.all_captures()
    assert result.captures == len(all_caps) == 2 * (2 + 1 + 3 + 10)
    with database.read_session() as s:
        row = s.scalar(select(EnrollmentSession))
        assert row.uid == "sess-00001" and row.status == "complete"
        assert row.operator == "operator-1" and row.station == "booth-1"
        assert s.scalar(select(Subject.pseudonym)) == "SUBJ-00001"
        assert sorted(s.scalars(select(Finger.position))) == [2, 7]
        caps = {c.source_id: c for c in s.scalars(select(CaptureRecord))}
        for c in all_caps:
            rec = caps[c.id]
            assert rec.blob_sha256 == c.sha256 and rec.source_path == c.path
            assert rec.step == c.step and rec.modality == c.modality.value
            assert rec.captured_at == c.timestamp and rec.quality == c.quality
            assert rec.device_serial == c.device.serial
            assert database.blobs.hash_of(rec.blob_sha256) == sha256_file(session.path_of(c))
        # retake link, superseded flag, the eight sampled frames numbered 0..7
        retakes = [r for r in caps.values() if r.retake_of_id is not None]
        assert len(retakes) == 2
        for r in retakes:
            assert s.get(CaptureRecord, r.retake_of_id).superseded
        sampled = sorted(r.sample_index for r in caps.values()
                         if r.sample_index is not None and r.finger.position == 2)
        assert sampled == list(range(8))
        files = {f.path: f.role for f in s.scalars(select(SessionFile))}
        assert files == {"session.json": "manifest", "truth/poses.json": "truth"}
    assert _count(database, PendingBlob) == 0
    report = verify(database)
    assert report.ok and not report.interrupted and not report.temporary


def test_importing_twice_is_a_no_op(database, tmp_path):
    folder = make_session(tmp_path / "s1", seed=3)
    import_session(database, folder)
    n = _count(database, CaptureRecord)
    again = import_session(database, folder)
    assert again.status == "already-imported" and again.files_written == 0
    assert _count(database, CaptureRecord) == n and _count(database, EnrollmentSession) == 1


def test_same_id_with_other_content_is_refused(database, tmp_path):
    import_session(database, make_session(tmp_path / "a", seed=4))
    other = make_session(tmp_path / "b", seed=4, frames=9)   # same session id, other captures
    with pytest.raises(ImportRefusedError, match="already in the database with other content"):
        import_session(database, other)


@pytest.mark.parametrize("damage", ["hash", "missing"])
def test_bad_session_is_refused_naming_the_file_and_nothing_is_written(database, tmp_path, damage):
    folder = make_session(tmp_path / "bad", seed=5)
    victim = read_session(folder).captures(2, "contact-roll")[3]
    path = folder / victim.path
    if damage == "hash":
        data = bytearray(path.read_bytes())
        data[-5] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        path.unlink()
    with pytest.raises(ImportRefusedError) as info:
        import_session(database, folder)
    assert victim.path in str(info.value) and "nothing" in str(info.value)
    for model in (Subject, EnrollmentSession, CaptureRecord, Blob, PendingBlob):
        assert _count(database, model) == 0
    assert database.blobs.prefixes() == [] and database.blobs.tmp_files() == []


def test_import_command(db_url, data_dir, tmp_path):
    folder = make_session(tmp_path / "s", seed=6)
    result = run_cli("import", str(folder), "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 0, result.stderr
    assert "sess-00006 imported" in result.stdout
    result = run_cli("import", str(folder), "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 0 and "already-imported" in result.stdout
    (folder / "session.json").write_text("{ not json")
    result = run_cli("import", str(folder), "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 1
    assert "fpstation import: error:" in result.stderr and "session.json" in result.stderr


_CONCURRENT = """
import json, os, sys, time
from db.engine import connect
from db.importer import import_session
db = connect(sys.argv[1], sys.argv[2])
ready, go = sys.argv[3], sys.argv[4]
open(ready, "w").close()
while not os.path.exists(go):
    time.sleep(0.005)
start = time.time()
for folder in sys.argv[5:]:
    import_session(db, folder)
print(json.dumps([start, time.time()]))
"""


def test_two_processes_import_at_once(db_url, data_dir, tmp_path):
    """Two processes, different sessions (one subject shared), same database: both succeed."""
    connect(db_url, data_dir).close()   # schema first, as the station does at start
    groups = [[make_session(tmp_path / f"p{g}-{i}", seed=100 + 10 * g + i, frames=12,
                            subject="SHARED" if i == 0 else None) for i in range(4)]
              for g in range(2)]
    go = tmp_path / "go"
    ready = [tmp_path / f"ready{g}" for g in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", _CONCURRENT, db_url, str(data_dir),
                               str(ready[g]), str(go), *map(str, folders)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for g, folders in enumerate(groups)]
    deadline = time.monotonic() + 60
    while not all(r.exists() for r in ready) and time.monotonic() < deadline:
        time.sleep(0.01)
    go.touch()                          # both start importing at the same moment
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "locked" not in err
    (s0, e0), (s1, e1) = (json.loads(out) for out, _ in outs)
    assert max(s0, s1) < min(e0, e1), "the two imports did not overlap"
    db = connect(db_url, data_dir)
    try:
        assert _count(db, EnrollmentSession) == 8 and _count(db, Subject) == 7
        expected = sum(len(read_session(f).manifest.all_captures()) for g in groups for f in g)
        assert _count(db, CaptureRecord) == expected
        assert verify(db).ok
    finally:
        db.close()
