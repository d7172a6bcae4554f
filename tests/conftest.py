"""Shared test fixtures: paths to the real data and a guard against leaked threads."""
from __future__ import annotations

import threading
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is not present")
    return SHARED_DATA


@pytest.fixture(autouse=True, scope="session")
def phone_spool_in_a_temporary_folder(tmp_path_factory):
    """Phone endpoints spool accepted photos by default: keep them out of the user's folders."""
    from drivers.phone.adapter import SPOOL_ENV

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(SPOOL_ENV, str(tmp_path_factory.mktemp("phone-spool")))
        yield


@pytest.fixture(autouse=True)
def no_leaked_threads():
    """Fail a test that leaves a non-daemon thread running after it ends."""
    before = set(threading.enumerate())
    yield
    leaked = [t for t in threading.enumerate()
              if t not in before and t.is_alive() and not t.daemon]
    for t in leaked:
        t.join(timeout=2.0)
    still = [t.name for t in leaked if t.is_alive()]
    assert not still, f"test leaked threads: {still}"
