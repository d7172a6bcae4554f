"""Blob store and ``db verify``: atomic content-addressed writes; missing, corrupted, orphaned files.

The verify tests run on SQLite and (when configured) PostgreSQL.
"""
from __future__ import annotations

import io
import json

import pytest

from db_helpers import data_dir, database, db_url, run_cli  # noqa: F401  (fixtures)
from core.capture import sha256_bytes
from db.blobstore import BlobHashMismatchError, BlobNotFoundError, BlobStore, BlobStoreError
from db.models import Blob
from db.verify import verify


def test_put_is_content_addressed_and_idempotent(tmp_path):
    store = BlobStore(tmp_path)
    first = store.put_bytes(b"ridge")
    assert first.sha256 == sha256_bytes(b"ridge") and first.written
    assert first.path == tmp_path / "blobs" / first.sha256[:2] / first.sha256
    assert first.path.read_bytes() == b"ridge"
    again = store.put_bytes(b"ridge", expected_sha256=first.sha256)
    assert not again.written and again.path == first.path
    assert store.read_bytes(first.sha256) == b"ridge"
    assert store.tmp_files() == []


def test_hash_mismatch_is_refused_and_leaves_nothing(tmp_path):
    store = BlobStore(tmp_path)
    wrong = sha256_bytes(b"other")
    with pytest.raises(BlobHashMismatchError, match="not the announced"):
        store.put_stream(io.BytesIO(b"valley"), expected_sha256=wrong, what="frame-001.png")
    assert not store.exists(wrong) and not store.exists(sha256_bytes(b"valley"))
    assert store.tmp_files() == []


def test_failed_write_leaves_only_the_target_untouched(tmp_path):
    store = BlobStore(tmp_path)

    class Exploding(io.RawIOBase):
        def __init__(self):
            self.calls = 0

        def read(self, n=-1):
            self.calls += 1
            if self.calls > 1:
                raise OSError("device unplugged")
            return b"x" * 100

    with pytest.raises(OSError, match="unplugged"):
        store.put_stream(Exploding())
    assert store.tmp_files() == [] and store.prefixes() == []


def test_missing_blob_and_bad_names(tmp_path):
    store = BlobStore(tmp_path)
    with pytest.raises(BlobNotFoundError, match="db verify"):
        store.read_bytes("0" * 64)
    with pytest.raises(BlobStoreError, match="not a sha256"):
        store.path("../../etc/passwd")
    with pytest.raises(BlobStoreError, match="does not exist"):
        store.put_file(tmp_path / "nope.png")


def _add(database, data: bytes) -> str:
    stored = database.blobs.put_bytes(data)
    with database.session() as s:
        s.add(Blob(sha256=stored.sha256, size=stored.size))
    return stored.sha256


def test_verify_clean_then_missing_corrupted_orphaned(database, db_url, data_dir):
    a = _add(database, b"a" * 10)
    b = _add(database, b"b" * 10)
    c = _add(database, b"c" * 10)
    report = verify(database)
    assert report.ok and report.checked == 3 and report.unreferenced_rows  # rows no capture names
    store = database.blobs
    store.path(a).unlink()                                   # missing
    store.path(b).write_bytes(b"B" * 10)                     # corrupted, same size
    store.path(c).write_bytes(b"c" * 11)                     # corrupted, other size
    orphan = store.put_bytes(b"nobody names me").sha256     # orphaned
    (store.root / "zz").mkdir()
    (store.root / "zz" / "notes.txt").write_text("?")        # stray
    (store.tmp / "blob.123.tmp").write_bytes(b"half")        # temporary: not an error
    report = verify(database)
    assert not report.ok
    assert report.missing == [store.relpath(a)]
    assert sorted(report.corrupted) == sorted([f"{store.relpath(b)} (content changed)",
                                               f"{store.relpath(c)} (size 11, expected 10)"])
    assert report.orphaned == [store.relpath(orphan)]
    assert report.stray == ["blobs/zz/notes.txt"]
    assert report.temporary == ["tmp/blob.123.tmp"]

    result = run_cli("db", "verify", "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 1
    assert "MISSING files: 1" in result.stdout and store.relpath(a) in result.stdout
    assert "CORRUPTED files: 2" in result.stdout and "ORPHANED files: 1" in result.stdout
    result = run_cli("db", "verify", "--db", db_url, "--data-dir", str(data_dir), "--json")
    assert json.loads(result.stdout)["missing"] == [store.relpath(a)]


def test_verify_command_clean_exit_zero(database, db_url, data_dir):
    _add(database, b"fine")
    result = run_cli("db", "verify", "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.strip().endswith("OK")


def test_verify_of_an_empty_database_says_so(tmp_path):
    (tmp_path / "nothing.sqlite3").touch()  # exists, but holds no schema
    url = f"sqlite:///{tmp_path / 'nothing.sqlite3'}"
    result = run_cli("db", "verify", "--db", url, "--data-dir", str(tmp_path))
    assert result.returncode == 1
    assert "holds no fpstation database" in result.stderr and "Traceback" not in result.stderr


def test_a_truncated_stored_blob_is_replaced_on_the_next_write(tmp_path):
    store = BlobStore(tmp_path)
    data = b"ridge flow" * 100
    sha = store.put_bytes(data).sha256
    store.path(sha).write_bytes(data[:10])                       # damaged after storing
    again = store.put_stream(io.BytesIO(data), sha, expected_size=len(data))
    assert again.written and store.read_bytes(sha) == data
