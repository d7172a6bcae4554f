"""Database engines: URL resolution, the per-user data folder, SQLite pragmas, unit-of-work sessions.

``connect(url, data_dir)`` returns a :class:`Database` (engine, session factory, blob store);
a SQLite file without a data folder set keeps its blobs beside it (:func:`resolve_location`).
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
from sqlalchemy.exc import ArgumentError, OperationalError
from sqlalchemy.orm import Session, sessionmaker

from core.paths import user_folder
from db.errors import DatabaseError

#: Environment variables read by :func:`resolve_url` and :func:`default_data_dir`.
ENV_URL = "FPSTATION_DB_URL"
ENV_DATA_DIR = "FPSTATION_DATA_DIR"
ENV_CONFIG = "FPSTATION_CONFIG"
SQLITE_FILE = "fpstation.sqlite3"
#: A SQLite file without a data folder set keeps its files in ``<file>`` + this, beside it.
DATA_SUFFIX = ".data"
#: How long a SQLite writer waits for another writer before giving up (milliseconds).
SQLITE_BUSY_TIMEOUT_MS = 60_000


class ConfigurationError(DatabaseError):
    """The database URL or the data folder cannot be used; the message says what to change."""


class DatabaseNotFoundError(ConfigurationError):
    """A command that only reads was pointed at a database that does not exist (or is empty)."""


class DatabaseConnectionError(DatabaseError):
    """The database server cannot be reached or refuses the connection."""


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


def _data_dir_setting(data_dir: str | Path | None) -> tuple[Path | None, int, str]:
    """The data folder asked for, its level (3 argument, 2 environment, 1 configuration, 0 none)
    and where it came from."""
    if data_dir:
        return Path(data_dir).expanduser(), 3, "--data-dir"
    env = os.environ.get(ENV_DATA_DIR)
    if env:
        return Path(env).expanduser(), 2, f"${ENV_DATA_DIR}"
    configured = _config_database().get("data_dir")
    if configured:
        return Path(str(configured)).expanduser(), 1, f"data_dir in {config_path()}"
    return None, 0, ""


def resolve_data_dir(data_dir: str | Path | None = None) -> Path:
    """The data folder set by the argument, the environment or the configuration, else the
    per-user default (the folder of the default database; see :func:`resolve_location`)."""
    chosen, _level, _source = _data_dir_setting(data_dir)
    return chosen if chosen is not None else default_data_dir()


def _parse_url(chosen: str):
    try:
        parsed = make_url(str(chosen))
    except ArgumentError as exc:
        raise ConfigurationError(
            f"{chosen!r} is not a database URL; use e.g. sqlite:////path/to/fpstation.sqlite3 or "
            "postgresql://user@host/dbname") from exc
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed


def sqlite_file(url: str) -> Path | None:
    """The file of a file-backed SQLite URL, or None (in-memory, URI form, other backends)."""
    parsed = _parse_url(url)
    database = parsed.database
    if parsed.get_backend_name() != "sqlite" or not database or database == ":memory:" \
            or database.startswith("file:") or parsed.query.get("uri"):
        return None
    return Path(database).expanduser()


def own_data_dir(database_file: str | Path) -> Path:
    """The data folder of a SQLite database file that has no data folder set: ``<file>.data``
    beside it (``/srv/x.db`` -> ``/srv/x.db.data``)."""
    path = Path(os.path.abspath(database_file))
    return path.with_name(path.name + DATA_SUFFIX)


@dataclass(frozen=True)
class Location:
    """Where a database is: its URL, its data folder, and why that folder (for messages)."""

    url: str
    data_dir: Path
    #: "--data-dir", "$FPSTATION_DATA_DIR", "data_dir in <config>", "beside the database file"
    #: or "per-user default".
    data_dir_source: str
    #: The SQLite database file, or None (PostgreSQL, in-memory SQLite).
    file: Path | None

    def describe(self) -> str:
        """The URL (password hidden) and the data folder, in one line."""
        shown = make_url(self.url).render_as_string(hide_password=True)
        return f"database {shown}, files in {self.data_dir} ({self.data_dir_source})"


def resolve_location(url: str | None = None, data_dir: str | Path | None = None) -> Location:
    """The database URL and its data folder (docs/database.md, "Where the data is").

    The URL is ``url``, else ``$FPSTATION_DB_URL``, else the configuration's ``url``, else the
    default SQLite file ``fpstation.sqlite3`` in the data folder. The data folder is
    ``data_dir``, else ``$FPSTATION_DATA_DIR``, else the configuration's ``data_dir``, else the
    per-user folder, except for a SQLite file named at a more specific level than any data
    folder setting (``--db`` over the environment over the configuration): that database keeps
    its files in its own folder beside it (:func:`own_data_dir`), so two databases never share
    a blob store. The default database file of the data folder keeps the data folder.
    """
    folder, folder_level, folder_source = _data_dir_setting(data_dir)
    if folder is None:
        folder, folder_source = default_data_dir(), "per-user default"
    if url:
        chosen, url_level = str(url), 3
    elif os.environ.get(ENV_URL):
        chosen, url_level = os.environ[ENV_URL], 2
    elif _config_database().get("url"):
        chosen, url_level = str(_config_database()["url"]), 1
    else:
        chosen, url_level = f"sqlite:///{folder / SQLITE_FILE}", 0
    parsed = _parse_url(chosen)
    rendered = parsed.render_as_string(hide_password=False)
    file = sqlite_file(rendered)
    if file is not None and url_level > folder_level \
            and not _same_file(file, folder / SQLITE_FILE):
        folder, folder_source = own_data_dir(file), "beside the database file"
    return Location(rendered, folder, folder_source, file)


def _same_file(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def resolve_url(url: str | None = None, data_dir: str | Path | None = None) -> str:
    """The database URL: ``--db``, else ``$FPSTATION_DB_URL``, else the configuration, else SQLite.

    The default is ``sqlite:///<data dir>/fpstation.sqlite3``. ``postgresql://`` URLs without a
    driver use psycopg (version 3).
    """
    return resolve_location(url, data_dir).url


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
    #: Where the URL and the data folder came from (None when the Database was made by hand).
    location: Location | None = None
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
            upgrade: bool = True, create: bool = True) -> Database:
    """Open the database at ``url`` with its blob store (both resolved by :func:`resolve_location`).

    With ``upgrade`` (the default) the Alembic migrations are applied first, and a database of a
    newer schema than this code is refused (:class:`db.migrate.SchemaTooNewError`). With
    ``create=False`` (the commands that only read) a SQLite file that does not exist, or a
    database without the fpstation schema, is refused (:class:`DatabaseNotFoundError`) instead of
    being created empty.
    """
    location = resolve_location(url, data_dir)
    if not create:
        require_existing(location)
    engine = make_engine(location.url)
    database = Database(location.url, engine, location.data_dir, location)
    try:
        from db import migrate
        if not create and migrate.current_revision(engine) is None:
            raise DatabaseNotFoundError(
                f"{_shown(location)} holds no fpstation database (no schema); check --db and "
                "--data-dir, or create one with `fpstation import` or `fpstation db upgrade`")
        if upgrade:
            migrate.upgrade(engine)
        else:
            migrate.check_not_newer(engine)
    except OperationalError as exc:
        engine.dispose()
        raise DatabaseConnectionError(
            f"cannot open {_shown(location)}: {_first_line(exc.orig or exc)}; check --db (or "
            f"${ENV_URL}, the configuration) and that the server is running") from exc
    except BaseException:
        engine.dispose()
        raise
    return database


def require_existing(location: Location) -> None:
    """Refuse a SQLite database file that does not exist (a mistyped ``--db`` is not a new one)."""
    if location.file is not None and not location.file.is_file():
        what = "is a folder, not a database file" if location.file.is_dir() else "does not exist"
        raise DatabaseNotFoundError(
            f"no database at {location.file}: the file {what}; check --db (or ${ENV_URL}, the "
            "configuration), or create a database with `fpstation import` or `fpstation db "
            "upgrade`")


def _shown(location: Location) -> str:
    return make_url(location.url).render_as_string(hide_password=True)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
