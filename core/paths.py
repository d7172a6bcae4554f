"""Per-user folders of fpstation on each platform (data, state, configuration).

One place for the platform rules, so the database, the phone spool and the configuration agree.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

#: XDG variable and fallback under the home folder, per kind of folder (Linux and other POSIX).
_XDG = {"data": ("XDG_DATA_HOME", (".local", "share")),
        "state": ("XDG_STATE_HOME", (".local", "state")),
        "config": ("XDG_CONFIG_HOME", (".config",))}


def user_folder(kind: str) -> Path:
    """The platform's per-user folder of ``kind`` ("data", "state" or "config") for fpstation.

    Linux and other POSIX: ``$XDG_DATA_HOME``, ``$XDG_STATE_HOME``, ``$XDG_CONFIG_HOME`` (else
    ``~/.local/share``, ``~/.local/state``, ``~/.config``) followed by ``fpstation``; macOS:
    ``~/Library/Application Support/fpstation``; Windows: ``%LOCALAPPDATA%\\fpstation``.

    Raises
    ------
    ValueError : unknown kind.
    """
    if kind not in _XDG:
        raise ValueError(f"unknown folder kind {kind!r}; use one of {', '.join(_XDG)}")
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        var, fallback = _XDG[kind]
        base = Path(os.environ.get(var) or Path.home().joinpath(*fallback))
    return base / "fpstation"
