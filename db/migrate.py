"""Programmatic Alembic: the Config (script_location db/migrations), upgrade at start, version checks.

A database whose schema revision this code does not know (made by a newer fpstation) is refused.
"""
from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine
from sqlalchemy.exc import OperationalError, SQLAlchemyError

from db.errors import DatabaseError

MIGRATIONS = Path(__file__).resolve().parent / "migrations"


class SchemaTooNewError(DatabaseError):
    """The database was made or upgraded by a newer fpstation than this one."""


class MigrationError(DatabaseError):
    """The schema could not be read or upgraded."""


def alembic_config(url: str | None = None) -> Config:
    """An Alembic Config for the project's migrations (no alembic.ini needed)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("path_separator", "os")
    if url:
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def head_revision() -> str:
    """The newest schema revision this code knows."""
    heads = ScriptDirectory.from_config(alembic_config()).get_heads()
    if len(heads) != 1:
        raise MigrationError(f"db/migrations has {len(heads)} heads {heads}; merge them")
    return heads[0]


def _current(connection: Connection) -> tuple[str, ...]:
    return MigrationContext.configure(connection).get_current_heads()


def _describe(engine: Engine) -> str:
    return engine.url.render_as_string(hide_password=True)


def _check_known(engine: Engine, current: tuple[str, ...]) -> None:
    script = ScriptDirectory.from_config(alembic_config())
    for rev in current:
        try:
            known = script.get_revision(rev)
        except Exception:  # alembic raises several kinds for an unknown id
            known = None
        if known is None:
            raise SchemaTooNewError(
                f"the database {_describe(engine)} has schema version {rev}, which this fpstation "
                f"does not know (it knows up to {head_revision()}): it was made by a newer "
                "fpstation; upgrade fpstation, or use another database with --db")


def current_revision(engine: Engine) -> str | None:
    """The database's schema revision, or None for an empty database."""
    try:
        with engine.connect() as conn:
            heads = _current(conn)
    except OperationalError as exc:
        raise MigrationError(f"cannot open the database {_describe(engine)}: {exc.orig}") from exc
    return heads[0] if heads else None


def check_not_newer(engine: Engine) -> None:
    """Raise :class:`SchemaTooNewError` when the database's schema is newer than this code."""
    rev = current_revision(engine)
    if rev is not None:
        _check_known(engine, (rev,))


def upgrade(engine: Engine, target: str = "head") -> tuple[str | None, str]:
    """Apply the migrations up to ``target``; returns (revision before, revision after).

    Refuses (:class:`SchemaTooNewError`) a database of a newer schema than this code knows.
    """
    head = head_revision()
    try:
        with engine.connect() as conn:
            before = _current(conn)
            _check_known(engine, before)
            if target == "head" and before == (head,):
                return head, head
            conn.rollback()
            cfg = alembic_config()
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, target)
            conn.commit()
            after = _current(conn)
    except OperationalError as exc:
        raise MigrationError(
            f"cannot upgrade the database {_describe(engine)}: {exc.orig}") from exc
    except SQLAlchemyError as exc:
        raise MigrationError(f"upgrading {_describe(engine)} failed: {exc}") from exc
    return (before[0] if before else None), (after[0] if after else head)
