"""Database engines: URL resolution, the per-user data folder, SQLite pragmas, unit-of-work sessions.

``connect(url, data_dir)`` returns a :class:`Database` (engine, session factory, blob store).
"""
from __future__ import annotations

import contextlib
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session, sessionmaker

from core.paths import user_folder
from db.errors import DatabaseError

#: Environment variables read by :func:`resolve_url` and :func:`default_data_dir`.
ENV_URL = "FPSTATION_DB_URL"
ENV_DATA_DIR = "FPSTATION_DATA_DIR"
ENV_CONFIG = "FPSTATION_CONFIG"
SQLITE_FILE = "fpstation.sqlite3"
#: How long a SQLite writer waits for another writer before giving up (milliseconds).
SQLITE_BUSY_TIMEOUT_MS = 60_000


class ConfigurationError(DatabaseError):
    """The database URL or the data folder cannot be used; the message says what to change."""


def default_data_dir() -> Path:
    """The per-user data folder: ``$FPSTATION_DATA_DIR``, else the platform's user data folder.

    Linux and other POSIX: ``$XDG_DATA_HOME/fpstation`` (``~/.local/share/fpstation``);
    macOS: ``~/Library/Application Support/fpstation``; Windows: ``%LOCALAPPDATA%\\fpstation``.
    """
    env = os.environ.get(ENV_DATA_DIR)
    if env:
        return Path(env).expanduser()
    return user_folder("data")


def config_path() -> Path:
    """The configuration file: ``$FPSTATION_CONFIG``, else ``config.toml`` in the per-user
    configuration folder (``$XDG_CONFIG_HOME/fpstation``, see :func:`core.paths.user_folder`)."""
    env = os.environ.get(ENV_CONFIG)
    if env:
        return Path(env).expanduser()
    return user_folder("config") / "config.toml"


def _config_database() -> dict:
    path = config_path()
    if not path.is_file():
        return {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigurationError(f"cannot read the configuration file {path}: {exc}") from exc
    section = data.get("database", {})
    if not isinstance(section, dict):
        raise ConfigurationError(f"{path}: [database] must be a table with 'url' and 'data_dir'")
    return section


def resolve_data_dir(data_dir: str | Path | None = None) -> Path:
    """The data folder to use: the argument, else the configuration's ``data_dir``, else the default."""
    if data_dir:
        return Path(data_dir).expanduser()
    configured = _config_database().get("data_dir")
    if configured:
        return Path(str(configured)).expanduser()
    return default_data_dir()


def resolve_url(url: str | None = None, data_dir: str | Path | None = None) -> str:
    """The database URL: ``--db``, else ``$FPSTATION_DB_URL``, else the configuration, else SQLite.

    The default is ``sqlite:///<data dir>/fpstation.sqlite3``. ``postgresql://`` URLs without a
    driver use psycopg (version 3).
    """
    chosen = url or os.environ.get(ENV_URL) or _config_database().get("url")
    if not chosen:
        chosen = f"sqlite:///{resolve_data_dir(data_dir) / SQLITE_FILE}"
    try:
        parsed = make_url(str(chosen))
    except ArgumentError as exc:
        raise ConfigurationError(
            f"{chosen!r} is not a database URL; use e.g. sqlite:////path/to/fpstation.sqlite3 or "
            "postgresql://user@host/dbname") from exc
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed.render_as_string(hide_password=False)


def _install_sqlite_pragmas(engine: Engine) -> None:
    """WAL, foreign keys, busy timeout; writers take the lock at BEGIN (no upgrade deadlocks)."""

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection, _record) -> None:
        dbapi_connection.isolation_level = None  # we issue BEGIN ourselves, below
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys = ON")
            if engine.url.database not in (None, "", ":memory:"):
                cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA synchronous = FULL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn) -> None:
        # BEGIN IMMEDIATE takes the write lock at once and waits for it with the busy timeout; a
        # deferred transaction that later upgrades to a write fails at once with "database is
        # locked" when another process wrote meanwhile. Read-only units of work (see
        # Database.read_session) stay deferred so that long exports do not block imports.
        if conn.get_execution_options().get("fpstation_readonly"):
            conn.exec_driver_sql("BEGIN")
        else:
            conn.exec_driver_sql("BEGIN IMMEDIATE")


def make_engine(url: str) -> Engine:
    """An engine for ``url`` with the project's settings (SQLite pragmas, pool pre-ping)."""
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database
        if database and database != ":memory:" and not database.startswith("file:"):
            Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000})
        _install_sqlite_pragmas(engine)
        return engine
    try:
        return create_engine(url, pool_pre_ping=True)
    except ModuleNotFoundError as exc:
        raise ConfigurationError(
            f"the database driver for {parsed.drivername} is not installed ({exc.name}); for "
            "PostgreSQL install psycopg: pip install 'psycopg[binary]'") from exc


@dataclass
class Database:
    """An open database: its URL, engine, unit-of-work session factory and the blob store."""

    url: str
    engine: Engine
    data_dir: Path
    _factory: sessionmaker = field(repr=False, default=None)  # type: ignore[assignment]
    _read_factory: sessionmaker = field(repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        from db.blobstore import BlobStore
        self._factory = sessionmaker(self.engine, expire_on_commit=False)
        read_options: dict = {"fpstation_readonly": True}
        if self.engine.url.get_backend_name() == "postgresql":
            read_options["isolation_level"] = "REPEATABLE READ"  # one snapshot per unit of work
        self._read_factory = sessionmaker(
            self.engine.execution_options(**read_options), expire_on_commit=False)
        self.blobs = BlobStore(self.data_dir)

    @property
    def backend(self) -> str:
        return self.engine.url.get_backend_name()

    @contextlib.contextmanager
    def session(self) -> Iterator[Session]:
        """One unit of work: commits when the block ends, rolls back on an exception."""
        with self._factory() as session, session.begin():
            yield session

    @contextlib.contextmanager
    def read_session(self) -> Iterator[Session]:
        """A read-only unit of work on one snapshot (SQLite: deferred; PostgreSQL: REPEATABLE READ).

        Objects loaded in it stay readable after the block (closed, not expired).
        """
        with self._read_factory() as session:
            yield session

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "Database":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def connect(url: str | None = None, data_dir: str | Path | None = None, *,
            upgrade: bool = True) -> Database:
    """Open the database at ``url`` (resolved by :func:`resolve_url`) with its blob store.

    With ``upgrade`` (the default) the Alembic migrations are applied first, and a database of a
    newer schema than this code is refused (:class:`db.migrate.SchemaTooNewError`).
    """
    resolved_dir = resolve_data_dir(data_dir)
    resolved_url = resolve_url(url, resolved_dir)
    engine = make_engine(resolved_url)
    database = Database(resolved_url, engine, resolved_dir)
    try:
        from db import migrate
        if upgrade:
            migrate.upgrade(engine)
        else:
            migrate.check_not_newer(engine)
    except BaseException:
        engine.dispose()
        raise
    return database
