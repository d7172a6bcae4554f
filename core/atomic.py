"""Atomic file writes: temporary file in the target folder, fsync, rename, fsync the folder.

A reader never sees a half-written file; a crash leaves at most a ``*.tmp`` file behind.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from core.errors import OutputError

TEMP_SUFFIX = ".tmp"
FILE_MODE = 0o644


def fsync_dir(folder: str | Path) -> None:
    """Make a folder's entries durable (a no-op where folders cannot be opened or synced)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some platforms cannot open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_writer(path: str | Path, mode: str = "wb"):
    """Context manager yielding a file object; on success the file appears at ``path`` whole.

    On an exception the temporary file is removed and ``path`` is untouched. Failing to create,
    finish or rename the file raises :class:`core.errors.OutputError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_SUFFIX, dir=path.parent)
    except OSError as exc:
        raise output_error(path, exc) from exc
    try:
        os.chmod(tmp, FILE_MODE)  # mkstemp creates 0600; data files are meant to be shared
        with os.fdopen(fd, mode) as fh:
            yield fh
            try:
                fh.flush()
                os.fsync(fh.fileno())
            except OSError as exc:
                raise output_error(path, exc) from exc
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise output_error(path, exc) from exc
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def output_error(path: str | Path, exc: OSError) -> OutputError:
    """An :class:`OutputError` saying why ``path`` cannot be written, from the ``OSError``."""
    path = Path(path)
    reason = exc.strerror or str(exc)
    if isinstance(exc, IsADirectoryError) or path.is_dir():
        reason = "it is a folder"
    elif not path.parent.is_dir():
        reason = (f"{path.parent} is a file, not a folder" if path.parent.exists()
                  else f"the folder {path.parent} cannot be created ({reason})")
    error = OutputError(f"cannot write {path}: {reason}")
    error.errno = exc.errno
    return error


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_writer(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))
