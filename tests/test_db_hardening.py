"""Storage hardening (issue 10): an export verifies what it copies and is never left half-written,
each SQLite database keeps its own files, a mistyped path is not a new database, a batch import
goes on past a bad folder, exports are private, templates carry the finger quality, and write
conflicts are retried by SQLSTATE.
"""
from __future__ import annotations

import json
import os
import stat
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select, text

from db_helpers import data_dir, database, db_url, make_session, run_cli  # noqa: F401
from db.engine import connect, own_data_dir, resolve_location
from db.errors import WriteConflictError
from db.export import ExportIntegrityError, ExportOptions, export
from db.importer import _retrying, import_session
from db.models import CaptureRecord, EnrollmentSession
from station.stages.extract import image_minutiae


def _clean_env(tmp_path: Path) -> dict:
    """Environment in which the per-user data folder is inside tmp_path and nothing is configured."""
    env = {"XDG_DATA_HOME": str(tmp_path / "xdg"), "FPSTATION_CONFIG": str(tmp_path / "none.toml"),
           "FPSTATION_DATA_DIR": "", "FPSTATION_DB_URL": ""}
    return env


def _frame(database, sample_index: int = 0) -> tuple[str, str, str, str]:
    """(sha256, capture id, source path, session uid) of a sampled contact frame."""
    with database.read_session() as s:
        row = s.execute(select(CaptureRecord.blob_sha256, CaptureRecord.source_id,
                               CaptureRecord.source_path, EnrollmentSession.uid)
                        .join(EnrollmentSession, EnrollmentSession.id == CaptureRecord.session_id)
                        .where(CaptureRecord.sample_index == sample_index)
                        .order_by(CaptureRecord.id)).first()
    return tuple(row)


def _flip_a_byte(path: Path) -> None:
    os.chmod(path, 0o644)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x40
    path.write_bytes(bytes(data))


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------ 1, 2: verified, never partial

@pytest.mark.parametrize("damage", ["corrupted", "missing"])
@pytest.mark.parametrize("as_zip", [False, True])
def test_export_stops_on_a_damaged_blob_naming_it_and_leaves_nothing(db_url, data_dir, tmp_path,
                                                                     damage, as_zip):
    folder = make_session(tmp_path / "s", seed=41, png_size=32)
    with connect(db_url, data_dir) as db:
        import_session(db, folder)
        sha, capture, path, uid = _frame(db)
        blob = db.blobs.path(sha)
    if damage == "missing":
        blob.unlink()
    else:
        _flip_a_byte(blob)
    outdir = tmp_path / "exports"
    outdir.mkdir()
    args = ["export", "--out", str(outdir / "e"), "--db", db_url, "--data-dir", str(data_dir),
            "--format", "raw,png"] + (["--zip"] if as_zip else [])
    result = run_cli(*args)
    assert result.returncode == 1, result.stdout
    assert "Traceback" not in result.stderr
    assert "\nfpstation export: error: stored file " in result.stderr
    assert sha in result.stderr and capture in result.stderr and uid in result.stderr
    assert damage in result.stderr and "--skip-damaged" in result.stderr
    assert _siblings(outdir) == []   # no export, no temporary sibling


def test_skip_damaged_leaves_the_file_out_and_lists_it(db_url, data_dir, tmp_path):
    folder = make_session(tmp_path / "s", seed=42, png_size=32)
    with connect(db_url, data_dir) as db:
        import_session(db, folder)
        sha, capture, path, uid = _frame(db)
        _flip_a_byte(db.blobs.path(sha))
    out = tmp_path / "e"
    result = run_cli("export", "--out", str(out), "--db", db_url, "--data-dir", str(data_dir),
                     "--format", "raw,png", "--skip-damaged")
    assert result.returncode == 0, result.stderr
    assert "1 damaged stored file left out" in result.stdout
    assert f"left out" in result.stderr and sha in result.stderr
    marker = json.loads((out / "export.json").read_text())
    manifest = json.loads((out / "manifest.json").read_text())
    left = manifest["subjects"][0]["left_out"]
    assert marker["left_out"] == left
    assert {e["sha256"] for e in left} == {sha} and all(capture in e["what"] for e in left)
    paths = {e["path"] for e in left}
    raw = [p for p in paths if p.endswith(path)]
    assert len(raw) == 1 and not (out / raw[0]).exists()        # the raw copy is not shipped
    assert any("/images/" in p for p in paths)                 # nor the PNG made from it
    # every file that is shipped has the sha256 the manifest gives it
    import csv
    import hashlib
    with open(out / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(hashlib.sha256((out / r["path"]).read_bytes()).hexdigest() == r["sha256"]
                        for r in rows)
    assert sha not in {r["sha256"] for r in rows}


def test_the_output_folder_appears_only_when_complete(database, tmp_path):
    make_session(tmp_path / "s", seed=43, png_size=32)
    import_session(database, tmp_path / "s")
    out = tmp_path / "out"
    seen = []

    def progress(_msg):
        seen.append(out.exists())

    export(database, ExportOptions(minutiae=image_minutiae, out=out, parts=("raw",)), progress=progress)
    assert seen == [False] and (out / "export.json").is_file()
    # interrupted (here: by the user) -> nothing at --out and no temporary sibling
    out2 = tmp_path / "x" / "out2"

    def interrupt(_msg):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        export(database, ExportOptions(minutiae=image_minutiae, out=out2, parts=("raw",)), progress=interrupt)
    assert _siblings(out2.parent) == []


def test_importing_an_incomplete_or_foreign_folder_says_what_it_is(db_url, data_dir, tmp_path):
    partial = tmp_path / "partial"
    (partial / "subjects" / "S-1" / "sessions").mkdir(parents=True)   # an export cut short
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "a.jpg").write_bytes(b"\xff\xd8\xff\xe0")
    result = run_cli("import", str(partial), str(foreign), "--db", db_url, "--data-dir",
                     str(data_dir))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert f"{partial} is an incomplete export" in result.stderr
    assert f"{foreign} is neither a recorded session" in result.stderr


# ------------------------------------------------------------------ 3: each database its own files

def test_each_sqlite_database_keeps_its_own_files(tmp_path):
    env = _clean_env(tmp_path)
    one, two = tmp_path / "one.sqlite3", tmp_path / "two.sqlite3"
    make_session(tmp_path / "a", seed=44)
    make_session(tmp_path / "b", seed=45)
    result = run_cli("import", str(tmp_path / "a"), "--db", f"sqlite:///{one}", env=env)
    assert result.returncode == 0, result.stderr
    assert f"files in {tmp_path / 'one.sqlite3.data'} (beside the database file)" in result.stderr
    assert run_cli("import", str(tmp_path / "b"), "--db", f"sqlite:///{two}",
                   env=env).returncode == 0
    for db in (one, two):
        result = run_cli("db", "verify", "--db", f"sqlite:///{db}", env=env)
        assert result.returncode == 0, result.stdout
        assert "ORPHANED" not in result.stdout
        assert any((own_data_dir(db) / "blobs").iterdir())
    assert not (tmp_path / "xdg" / "fpstation" / "blobs").exists()   # the shared folder is untouched
    # --data-dir still chooses the folder
    result = run_cli("db", "info", "--db", f"sqlite:///{one}", "--data-dir", str(tmp_path / "d"),
                     "--json", env=env)
    assert json.loads(result.stdout)["data_dir"] == str(tmp_path / "d")


def test_location_rules(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("FPSTATION_CONFIG", str(tmp_path / "none.toml"))
    monkeypatch.delenv("FPSTATION_DATA_DIR", raising=False)
    monkeypatch.delenv("FPSTATION_DB_URL", raising=False)
    user = tmp_path / "xdg" / "fpstation"
    default = resolve_location()
    assert default.data_dir == user and default.file == user / "fpstation.sqlite3"
    assert default.data_dir_source == "per-user default"
    assert resolve_location(f"sqlite:///{user / 'fpstation.sqlite3'}").data_dir == user
    x = resolve_location(f"sqlite:///{tmp_path / 'x.db'}")
    assert x.data_dir == tmp_path / "x.db.data" and x.data_dir_source == "beside the database file"
    assert resolve_location(f"sqlite:///{tmp_path / 'x.db'}", tmp_path / "d").data_dir == tmp_path / "d"
    assert resolve_location("postgresql://u@h/db").data_dir == user
    monkeypatch.setenv("FPSTATION_DATA_DIR", str(tmp_path / "env"))
    # a file named on the command line is more specific than the environment's data folder
    assert resolve_location(f"sqlite:///{tmp_path / 'x.db'}").data_dir == tmp_path / "x.db.data"
    assert resolve_location("postgresql://u@h/db").data_dir == tmp_path / "env"
    monkeypatch.setenv("FPSTATION_DB_URL", f"sqlite:///{tmp_path / 'y.db'}")
    assert resolve_location().data_dir == tmp_path / "env"   # both from the environment
    monkeypatch.delenv("FPSTATION_DATA_DIR")
    assert resolve_location().data_dir == tmp_path / "y.db.data"
    cfg = tmp_path / "config.toml"
    cfg.write_text(f'[database]\nurl = "sqlite:///{tmp_path / "z.db"}"\ndata_dir = "{tmp_path / "c"}"\n')
    monkeypatch.setenv("FPSTATION_CONFIG", str(cfg))
    monkeypatch.delenv("FPSTATION_DB_URL")
    assert resolve_location().data_dir == tmp_path / "c"     # both from the configuration


# ------------------------------------------------------------------ 4: a typo is not a new database

@pytest.mark.parametrize("command", [["db", "info"], ["db", "verify"], ["export", "--out", "OUT"]])
def test_reading_commands_refuse_a_database_that_does_not_exist(tmp_path, command):
    typo = tmp_path / "fpstaton.sqlite3"
    args = [a.replace("OUT", str(tmp_path / "out")) for a in command]
    result = run_cli(*args, "--db", f"sqlite:///{typo}", env=_clean_env(tmp_path))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert f"no database at {typo}: the file does not exist" in result.stderr
    assert not typo.exists() and not (tmp_path / "out").exists()
    assert not own_data_dir(typo).exists()


def test_import_and_upgrade_create_a_database(tmp_path):
    env = _clean_env(tmp_path)
    new = tmp_path / "new" / "fresh.sqlite3"
    assert run_cli("db", "upgrade", "--db", f"sqlite:///{new}", env=env).returncode == 0
    assert new.is_file()
    other = tmp_path / "other.sqlite3"
    make_session(tmp_path / "s", seed=46)
    assert run_cli("import", str(tmp_path / "s"), "--db", f"sqlite:///{other}",
                   env=env).returncode == 0
    assert run_cli("db", "info", "--db", f"sqlite:///{other}", env=env).returncode == 0


# ------------------------------------------------------------------ 5: a batch import goes on

def test_batch_import_goes_on_past_a_bad_folder(db_url, data_dir, tmp_path):
    a = make_session(tmp_path / "a", seed=47)
    b = make_session(tmp_path / "b", seed=48)
    c = make_session(tmp_path / "c", seed=49)
    (b / "session.json").write_text("{ not json")
    result = run_cli("import", str(a), str(b), str(c), "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith(f"{a}: session sess-00047 imported")
    assert lines[1].startswith(f"{c}: session sess-00049 imported")
    assert f"fpstation import: error: {b}: not imported:" in result.stderr
    assert "1 of 3 folders failed" in result.stderr
    with connect(db_url, data_dir) as db, db.read_session() as s:
        uids = s.scalars(select(EnrollmentSession.uid).order_by(EnrollmentSession.uid)).all()
    assert uids == ["sess-00047", "sess-00049"]


# ------------------------------------------------------------------ 10: exports are private

def _modes(root: Path) -> tuple[set[int], set[int]]:
    folders = {stat.S_IMODE(p.stat().st_mode) for p in [root, *root.rglob("*")] if p.is_dir()}
    files = {stat.S_IMODE(p.stat().st_mode) for p in root.rglob("*") if p.is_file()}
    return folders, files


@pytest.mark.parametrize("group", [False, True])
def test_exports_are_private_to_the_owner_by_default(database, tmp_path, group):
    import_session(database, make_session(tmp_path / "s", seed=50, png_size=32))
    old = os.umask(0o022)   # a typical umask would leave files world-readable
    try:
        out = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "out", parts=("raw", "png"),
                                             group_readable=group)).path
        z = export(database, ExportOptions(minutiae=image_minutiae, out=tmp_path / "z", parts=("raw", "png"), zip=True,
                                           group_readable=group)).path
    finally:
        os.umask(old)
    folder_mode, file_mode = (0o750, 0o640) if group else (0o700, 0o600)
    assert _modes(out) == ({folder_mode}, {file_mode})
    assert stat.S_IMODE(z.stat().st_mode) == file_mode
    with zipfile.ZipFile(z) as zf:
        infos = zf.infolist()
    assert {stat.S_IMODE(i.external_attr >> 16) for i in infos if i.is_dir()} == {folder_mode}
    assert {stat.S_IMODE(i.external_attr >> 16) for i in infos if not i.is_dir()} == {file_mode}
    assert {i.filename for i in infos if not i.is_dir()} == \
        {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}


# ------------------------------------------------------------------ 15: real finger quality

def test_exported_templates_carry_the_finger_quality(database, tmp_path):
    from core.minutiae import get_extractor
    from core.image import FingerImage, ImageModality
    from core.io.image_io import read_image
    from core.templates import read_template
    from test_db_export import _ridges
    from core.io.image_io import encode_image
    from core.session import SessionWriter
    from core.capture import DeviceIdentity
    ftir = DeviceIdentity("ftir", "F-3", "FT9", "3.0", "emu://ftir")
    with SessionWriter(tmp_path / "s", session_id="sess-q", station_id="b", software_version="t",
                       operator="o", subject_pseudonym="Q-1") as w:
        with w.batch():
            for i in range(8):
                w.add_capture(2, "contact-roll", encode_image(_ridges(i, 200), "png", ppi=500.0),
                              device=ftir, frame_index=i, sampled=True)
        w.mark_step(2, "contact-roll", "done")
    import_session(database, tmp_path / "s")
    out = tmp_path / "out"
    export(database, ExportOptions(minutiae=image_minutiae, out=out, parts=("png", "iso", "ansi")))
    images = json.loads((out / "manifest.json").read_text())["subjects"][0]["fingers"][0]["images"]
    extractor = get_extractor("fpstation")
    qualities = []
    for image in images:
        expected = extractor.extract(FingerImage(read_image(out / image["png"]["path"]).pixels,
                                                 500.0, ImageModality.CONTACT)).quality
        for part in ("iso", "ansi"):
            view = read_template(out / image[part]["path"]).views[0]
            assert view.finger_quality == int(round(expected))
        qualities.append(int(round(expected)))
    assert len(qualities) == 8 and min(qualities) > 0


# ------------------------------------------------------------------ 16: retry by SQLSTATE

class _Orig(Exception):
    def __init__(self, message: str, sqlstate: str | None):
        super().__init__(message)
        self.sqlstate = sqlstate


def _dbapi(kind, message: str, code: str | None):
    from sqlalchemy import exc
    return getattr(exc, kind)("INSERT ...", {}, _Orig(message, code))


def test_conflicts_are_retried_by_sqlstate_with_a_growing_backoff():
    sleeps: list[float] = []
    calls = {"n": 0}

    def deadlocks_twice():
        calls["n"] += 1
        if calls["n"] <= 2:
            raise _dbapi("OperationalError", "could not serialize access", "40001" if
                         calls["n"] == 1 else "40P01")
        return "done"

    assert _retrying(deadlocks_twice, sleep=sleeps.append, backoff_s=1.0) == "done"
    assert calls["n"] == 3 and len(sleeps) == 2
    # doubling backoff with a random factor of 0.5-1.5 (the two ranges overlap, so the second
    # sleep need not be the longer one)
    assert 0.5 <= sleeps[0] < 1.5 and 1.0 <= sleeps[1] < 3.0
    # the word "deadlock" in another error's message is no reason to retry
    calls["n"] = 0

    def other():
        calls["n"] += 1
        raise _dbapi("OperationalError", "deadlock in the name of a table", "42P01")

    from sqlalchemy.exc import OperationalError
    with pytest.raises(OperationalError):
        _retrying(other, sleep=sleeps.append)
    assert calls["n"] == 1


def test_a_conflict_that_never_ends_is_a_typed_error():
    sleeps: list[float] = []

    def always():
        raise _dbapi("IntegrityError", "duplicate key value violates unique constraint", "23505")

    with pytest.raises(WriteConflictError, match="gave up after 5 attempts.*23505") as info:
        _retrying(always, sleep=sleeps.append)
    assert len(sleeps) == 4 and type(info.value.__cause__).__name__ == "IntegrityError"

    def not_unique():  # a foreign-key violation is a bug, not a race: not retried
        raise _dbapi("IntegrityError", "violates foreign key constraint", "23503")

    from sqlalchemy.exc import IntegrityError
    with pytest.raises(IntegrityError):
        _retrying(not_unique, sleep=sleeps.append)


def test_a_real_postgresql_deadlock_is_retried(db_url, data_dir):
    if not db_url.startswith("postgresql"):
        pytest.skip("deadlock detection is PostgreSQL's")
    with connect(db_url, data_dir) as db:
        with db.session() as s:
            s.execute(text("CREATE TABLE lock_pair (id int primary key, v int)"))
            s.execute(text("INSERT INTO lock_pair VALUES (1, 0), (2, 0)"))
        barrier = threading.Barrier(2)
        attempts = {1: 0, 2: 0}
        errors: list[BaseException] = []

        def worker(first: int, second: int) -> None:
            def action():
                attempts[first] += 1
                with db.session() as s:
                    s.execute(text("SET LOCAL deadlock_timeout = '100ms'"))
                    s.execute(text("UPDATE lock_pair SET v = v + 1 WHERE id = :i"), {"i": first})
                    if attempts[first] == 1:
                        barrier.wait(timeout=10)
                    s.execute(text("UPDATE lock_pair SET v = v + 1 WHERE id = :i"), {"i": second})
            try:
                _retrying(action)
            except BaseException as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        threads = [threading.Thread(target=worker, args=(1, 2)),
                   threading.Thread(target=worker, args=(2, 1))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert not errors, errors
        assert sum(attempts.values()) == 3          # one of the two was retried once
        with db.read_session() as s:
            assert s.execute(text("SELECT sum(v) FROM lock_pair")).scalar() == 4
