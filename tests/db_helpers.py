"""Shared fixtures of the database tests: ``db_url`` over SQLite and (when configured) PostgreSQL.

PostgreSQL runs when FPSTATION_TEST_POSTGRES_URL names a server (``source tools/ci_postgres.sh``);
each test gets a fresh database there, dropped afterwards.
"""
from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

REPO = Path(__file__).resolve().parents[1]
POSTGRES_ENV = "FPSTATION_TEST_POSTGRES_URL"


def _postgres_url() -> str | None:
    return os.environ.get(POSTGRES_ENV) or None


BACKENDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.skipif(
    _postgres_url() is None, reason=f"{POSTGRES_ENV} is not set (source tools/ci_postgres.sh)"))]


@pytest.fixture(params=BACKENDS)
def db_url(request, tmp_path) -> str:
    """A URL of an empty database: SQLite in tmp_path, or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'db' / 'fpstation.sqlite3'}"
        return
    base = make_url(_postgres_url())
    if base.drivername == "postgresql":
        base = base.set(drivername="postgresql+psycopg")
    name = f"fpst_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield base.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"), {"n": name})
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture
def data_dir(tmp_path) -> Path:
    path = tmp_path / "data"
    path.mkdir()
    return path


@pytest.fixture
def database(db_url, data_dir):
    from db.engine import connect
    db = connect(db_url, data_dir)
    yield db
    db.close()


def run_cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``python -m station.cli ARGS`` in a fresh process; returns the completed process."""
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO, env=full_env,
                          capture_output=True, text=True, timeout=timeout)
