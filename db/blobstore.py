"""Content-addressed file store: ``<data dir>/blobs/<sha[:2]>/<sha256>``, written atomically.

A file is written to ``<data dir>/tmp/``, fsynced, renamed into place and its folder fsynced, so
a crash leaves at most a temporary file behind; rows that name a blob are committed afterwards.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

from core.atomic import fsync_dir
from db.errors import DatabaseError

SHA256_RE = re.compile(r"^[0-9a-f]{64}$")
CHUNK = 1 << 20
#: Test hook: ``FPSTATION_TEST_CRASH_AT=N`` SIGKILLs the process at its N-th crash point (the
#: crash-safety test uses it to stop an import between any two of its durable steps).
CRASH_ENV = "FPSTATION_TEST_CRASH_AT"
_crash_count = 0


def crash_point(label: str) -> None:
    """Kill the process here when the crash test asks for it (a no-op otherwise)."""
    global _crash_count
    target = os.environ.get(CRASH_ENV)
    if not target:
        return
    _crash_count += 1
    if _crash_count == int(target):
        os.kill(os.getpid(), signal.SIGKILL)


def crash_points_passed() -> int:
    """How many crash points this process has passed (the crash test sizes its range with it)."""
    return _crash_count


def reset_crash_points() -> None:
    global _crash_count
    _crash_count = 0


class BlobStoreError(DatabaseError):
    """The blob store cannot store or find a file."""


class BlobNotFoundError(BlobStoreError):
    """A blob the database names is not in the store."""


class BlobHashMismatchError(BlobStoreError):
    """A file's bytes do not have the sha256 they were announced with."""


@dataclass(frozen=True)
class StoredBlob:
    sha256: str
    size: int
    path: Path
    #: False when an identical blob was already in the store (nothing was written).
    written: bool


def check_sha256(sha256: str) -> str:
    if not isinstance(sha256, str) or not SHA256_RE.match(sha256):
        raise BlobStoreError(f"{sha256!r} is not a sha256 (64 lowercase hex digits)")
    return sha256


class BlobStore:
    """Files named by the sha256 of their bytes under ``data_dir``."""

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir)
        self.root = self.data_dir / "blobs"
        self.tmp = self.data_dir / "tmp"

    # -- paths -------------------------------------------------------------------------------
    def path(self, sha256: str) -> Path:
        check_sha256(sha256)
        return self.root / sha256[:2] / sha256

    def relpath(self, sha256: str) -> str:
        """The blob's path relative to the data folder, with forward slashes."""
        return f"blobs/{sha256[:2]}/{sha256}"

    def exists(self, sha256: str) -> bool:
        return self.path(sha256).is_file()

    # -- writing -----------------------------------------------------------------------------
    def _ensure_dirs(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            self.tmp.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BlobStoreError(f"cannot create the blob store under {self.data_dir}: {exc}") from exc

    def put_stream(self, source: BinaryIO, expected_sha256: str | None = None,
                   what: str = "the data", expected_size: int | None = None) -> StoredBlob:
        """Store the bytes read from ``source``; refuse them if their sha256 is not the expected one.

        With ``expected_sha256``, a blob already stored under that name (and of ``expected_size``,
        when given) is kept and nothing is read; one of another size is replaced.
        """
        self._ensure_dirs()
        if expected_sha256 is not None:
            check_sha256(expected_sha256)
            existing = self.path(expected_sha256)
            if existing.is_file():
                size = existing.stat().st_size
                if expected_size is None or size == expected_size:
                    return StoredBlob(expected_sha256, size, existing, False)
        fd, tmp_name = tempfile.mkstemp(prefix="blob.", suffix=".tmp", dir=self.tmp)
        tmp = Path(tmp_name)
        try:
            digest = hashlib.sha256()
            size = 0
            with os.fdopen(fd, "wb") as out:
                while block := source.read(CHUNK):
                    digest.update(block)
                    out.write(block)
                    size += len(block)
                    crash_point("blob half written")
                out.flush()
                os.fsync(out.fileno())
            sha = digest.hexdigest()
            if expected_sha256 is not None and sha != expected_sha256:
                raise BlobHashMismatchError(
                    f"{what} has sha256 {sha}, not the announced {expected_sha256}; it is corrupted "
                    "or was changed after it was recorded")
            target = self.path(sha)
            if target.is_file() and target.stat().st_size == size and expected_size is None:
                tmp.unlink()
                return StoredBlob(sha, size, target, False)
            target.parent.mkdir(exist_ok=True)
            crash_point("blob written, not renamed")
            os.replace(tmp, target)
            fsync_dir(target.parent)
            return StoredBlob(sha, size, target, True)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            raise

    def put_file(self, path: str | Path, expected_sha256: str | None = None,
                 expected_size: int | None = None) -> StoredBlob:
        """Store a copy of the file at ``path`` (checked against ``expected_sha256`` if given)."""
        try:
            with open(path, "rb") as fh:
                return self.put_stream(fh, expected_sha256, what=str(path),
                                       expected_size=expected_size)
        except FileNotFoundError as exc:
            raise BlobStoreError(f"cannot store {path}: the file does not exist") from exc
        except OSError as exc:
            raise BlobStoreError(f"cannot store {path}: {exc}") from exc

    def put_bytes(self, data: bytes, expected_sha256: str | None = None) -> StoredBlob:
        import io
        return self.put_stream(io.BytesIO(data), expected_sha256)

    # -- reading -----------------------------------------------------------------------------
    def open(self, sha256: str) -> BinaryIO:
        try:
            return open(self.path(sha256), "rb")
        except FileNotFoundError as exc:
            raise BlobNotFoundError(
                f"blob {sha256} is missing from {self.root}; run `fpstation db verify`") from exc

    def read_bytes(self, sha256: str) -> bytes:
        with self.open(sha256) as fh:
            return fh.read()

    def copy_to(self, sha256: str, out: BinaryIO) -> None:
        with self.open(sha256) as fh:
            shutil.copyfileobj(fh, out, CHUNK)

    def hash_of(self, sha256: str) -> str:
        """The sha256 of the stored file's bytes as they are now."""
        digest = hashlib.sha256()
        with self.open(sha256) as fh:
            while block := fh.read(CHUNK):
                digest.update(block)
        return digest.hexdigest()

    # -- listing -----------------------------------------------------------------------------
    def prefixes(self) -> list[str]:
        """The two-hex-digit folders present, sorted."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir())

    def files_under(self, prefix: str) -> Iterator[Path]:
        folder = self.root / prefix
        if folder.is_dir():
            yield from sorted(folder.iterdir())
        elif folder.exists():
            yield folder

    def tmp_files(self) -> list[Path]:
        if not self.tmp.is_dir():
            return []
        return sorted(p for p in self.tmp.iterdir())

    def clean_tmp(self, older_than_s: float = 3600.0) -> int:
        """Delete temporary files older than ``older_than_s`` (left by killed writers)."""
        now = time.time()
        removed = 0
        for p in self.tmp_files():
            with contextlib.suppress(FileNotFoundError):
                if now - p.stat().st_mtime >= older_than_s:
                    p.unlink()
                    removed += 1
        return removed

    def delete(self, sha256: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path(sha256).unlink()
