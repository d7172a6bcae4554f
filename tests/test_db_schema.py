"""Schema tests: models and migrations agree, engines are set up right, newer schemas are refused.

Runs on SQLite and, when FPSTATION_TEST_POSTGRES_URL is set, PostgreSQL (see tests/db_helpers.py).
"""
from __future__ import annotations

from datetime import datetime, timezone

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import select, text
from sqlalchemy.exc import IntegrityError

from db_helpers import data_dir, database, db_url, run_cli  # noqa: F401  (fixtures)
from db import migrate
from db.engine import (ENV_DATA_DIR, ENV_URL, connect, default_data_dir, make_engine,
                       resolve_url)
from db.models import Base, Finger, Subject


def test_migrations_match_models(db_url):
    engine = make_engine(db_url)
    try:
        before, after = migrate.upgrade(engine)
        assert before is None and after == migrate.head_revision()
        with engine.connect() as conn:
            diff = compare_metadata(
                MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
        assert diff == [], f"models and migrations disagree: {diff}"
        # A second upgrade is a no-op.
        assert migrate.upgrade(engine) == (after, after)
    finally:
        engine.dispose()


def test_downgrade_to_empty_and_back(db_url):
    from alembic import command
    engine = make_engine(db_url)
    try:
        migrate.upgrade(engine)
        with engine.connect() as conn:
            cfg = migrate.alembic_config()
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "base")
            conn.commit()
        assert migrate.current_revision(engine) is None
        migrate.upgrade(engine)
        assert migrate.current_revision(engine) == migrate.head_revision()
    finally:
        engine.dispose()


def test_newer_schema_is_refused(db_url, data_dir):
    db = connect(db_url, data_dir)
    with db.engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999_from_the_future'"))
    db.close()
    with pytest.raises(migrate.SchemaTooNewError, match="9999_from_the_future.*newer fpstation"):
        connect(db_url, data_dir)
    result = run_cli("db", "info", "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 1
    assert "fpstation db: error:" in result.stderr and "newer fpstation" in result.stderr


def test_sqlite_pragmas(tmp_path):
    db = connect(f"sqlite:///{tmp_path / 'x.sqlite3'}", tmp_path)
    try:
        with db.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 10_000
    finally:
        db.close()


def test_foreign_keys_and_uniques_are_enforced(database):
    with pytest.raises(IntegrityError):
        with database.session() as s:
            s.add(Finger(subject_id=12345, position=2, kind="index"))
    with database.session() as s:
        s.add(Subject(pseudonym="S-1"))
    with pytest.raises(IntegrityError):
        with database.session() as s:
            s.add(Subject(pseudonym="S-1"))


def test_timestamps_round_trip_as_aware_utc(database):
    moment = datetime(2026, 1, 2, 3, 4, 5, 678000, tzinfo=timezone.utc)
    with database.session() as s:
        subject = Subject(pseudonym="S-2", consent=True, consent_at=moment)
        s.add(subject)
    with database.read_session() as s:
        got = s.scalar(select(Subject).where(Subject.pseudonym == "S-2"))
        assert got.consent_at == moment and got.consent_at.tzinfo is not None
        assert got.created_at.tzinfo is not None


def test_url_resolution(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_URL, raising=False)
    monkeypatch.setenv("FPSTATION_CONFIG", str(tmp_path / "none.toml"))
    monkeypatch.setenv(ENV_DATA_DIR, str(tmp_path / "d"))
    assert default_data_dir() == tmp_path / "d"
    assert resolve_url() == f"sqlite:///{tmp_path / 'd' / 'fpstation.sqlite3'}"
    assert resolve_url("postgresql://u@h/db").startswith("postgresql+psycopg://")
    monkeypatch.setenv(ENV_URL, "sqlite:////elsewhere.sqlite3")
    assert resolve_url() == "sqlite:////elsewhere.sqlite3"
    assert resolve_url("sqlite:////flag.sqlite3") == "sqlite:////flag.sqlite3"
    monkeypatch.delenv(ENV_URL)
    cfg = tmp_path / "config.toml"
    cfg.write_text('[database]\nurl = "sqlite:////configured.sqlite3"\n')
    monkeypatch.setenv("FPSTATION_CONFIG", str(cfg))
    assert resolve_url() == "sqlite:////configured.sqlite3"


def test_bad_url_is_a_clear_error():
    from db.engine import ConfigurationError
    with pytest.raises(ConfigurationError, match="not a database URL"):
        resolve_url("no such thing")


def test_db_upgrade_and_info_commands(db_url, data_dir):
    result = run_cli("db", "upgrade", "--db", db_url, "--data-dir", str(data_dir))
    assert result.returncode == 0, result.stderr
    assert f"to {migrate.head_revision()}" in result.stdout
    result = run_cli("db", "upgrade", "--db", db_url, "--data-dir", str(data_dir))
    assert "up to date" in result.stdout
    result = run_cli("db", "info", "--db", db_url, "--data-dir", str(data_dir), "--json")
    assert result.returncode == 0, result.stderr
    import json
    info = json.loads(result.stdout)
    assert info["schema"] == migrate.head_revision() and info["rows"]["capture"] == 0
