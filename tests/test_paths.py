"""Per-user folders: the XDG variables on POSIX, their fallbacks, and a clear error."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from core.paths import user_folder

posix = pytest.mark.skipif(sys.platform in ("win32", "darwin"), reason="XDG rules are POSIX's")


@posix
@pytest.mark.parametrize("kind, var", [("data", "XDG_DATA_HOME"), ("state", "XDG_STATE_HOME"),
                                       ("config", "XDG_CONFIG_HOME")])
def test_xdg_variables_choose_the_folder(monkeypatch, tmp_path, kind, var):
    monkeypatch.setenv(var, str(tmp_path / var))
    assert user_folder(kind) == tmp_path / var / "fpstation"


@posix
def test_fallbacks_under_home(monkeypatch, tmp_path):
    for var in ("XDG_DATA_HOME", "XDG_STATE_HOME", "XDG_CONFIG_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert user_folder("data") == tmp_path / ".local" / "share" / "fpstation"
    assert user_folder("state") == tmp_path / ".local" / "state" / "fpstation"
    assert user_folder("config") == tmp_path / ".config" / "fpstation"


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown folder kind 'cache'"):
        user_folder("cache")
    assert isinstance(user_folder("data"), Path)
