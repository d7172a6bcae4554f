"""The commands' one rule for ``--out``: an existing output is refused unless ``--force``.

Checked before any work starts, so that a long run never ends in "cannot write".
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable

from station.errors import UsageError

FORCE_HELP = "replace the output if it exists (default: refuse)"


def check_output_file(path: Path, force: bool, option: str = "--out") -> None:
    """Refuse ``path`` as an output file when it is a folder, or exists and ``force`` is False.

    Raises
    ------
    UsageError
        Naming the option and the path, and saying what to do.
    """
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{option} {path} is a folder; give a file name")
    if path.exists() and not force:
        raise UsageError(f"{option} {path} exists; choose another name, or pass --force to "
                         "replace it")
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise UsageError(f"{option} {path}: {parent} is a file, not a folder")


def prepare_output_folder(path: Path, force: bool, *, ours: Callable[[Path], bool],
                          what: str, option: str = "--out") -> None:
    """Make ``path`` ready to be written as a new folder.

    An empty folder is accepted. An existing folder is replaced only with ``force`` and only when
    ``ours(path)`` says the command itself made it (a folder holding anything else is never
    deleted, with or without ``force``).

    Raises
    ------
    UsageError
        The path is a file, a foreign folder, or an output of the command without ``force``.
    """
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise UsageError(f"{option} {path} is a file; give a folder name")
    if not any(path.iterdir()):
        return
    if not ours(path):
        raise UsageError(f"{option} {path} exists and is not {what}; choose another folder "
                         "(it is not replaced, even with --force)")
    if not force:
        raise UsageError(f"{option} {path} exists ({what}); choose another folder, or pass "
                         "--force to replace it")
    shutil.rmtree(path)


def writable_parent(path: Path, option: str = "--out") -> None:
    """Refuse an output whose folder cannot be created or written (checked up front)."""
    parent = Path(path).parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in {parent} (permission denied)")
