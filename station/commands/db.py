"""``fpstation db upgrade|verify|info``: apply migrations, check integrity, describe the database.

Every sub-command takes ``--db URL`` and ``--data-dir DIR`` (see docs/database.md for defaults).
"""
from __future__ import annotations

import argparse
import json
import sys


def add_database_arguments(parser: argparse.ArgumentParser) -> None:
    """``--db`` and ``--data-dir``, shared by the db, import and export commands."""
    parser.add_argument("--db", metavar="URL", default=None,
                        help="SQLAlchemy database URL (default: $FPSTATION_DB_URL, the configuration, "
                             "else SQLite in the data folder)")
    parser.add_argument("--data-dir", metavar="DIR", default=None,
                        help="folder of the blob store (default: $FPSTATION_DATA_DIR, else "
                             "~/.local/share/fpstation, which also holds the default SQLite "
                             "database; a SQLite file given by --db keeps its files in FILE.data "
                             "beside it)")


def register(sub) -> None:
    parser = sub.add_parser("db", help="database maintenance: upgrade, verify, info",
                            description=__doc__)
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = actions.add_parser("upgrade", help="apply the schema migrations (the station does it at start)")
    add_database_arguments(p)
    p.set_defaults(func=_upgrade)

    p = actions.add_parser("verify", help="re-hash every stored file; report missing, corrupted and "
                                          "orphaned files (exit 1 when anything is wrong)")
    add_database_arguments(p)
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--no-rehash", action="store_true",
                   help="check presence and sizes only (fast), not the contents")
    p.add_argument("--clean-tmp", action="store_true",
                   help="delete temporary files older than an hour (left by interrupted writes)")
    p.set_defaults(func=_verify)

    p = actions.add_parser("info", help="print the URL, data folder, schema version and row counts")
    add_database_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_info)


def _upgrade(args: argparse.Namespace) -> int:
    from db import migrate
    from db.engine import make_engine, resolve_location

    location = resolve_location(args.db, args.data_dir)
    engine = make_engine(location.url)
    try:
        before, after = migrate.upgrade(engine)
    finally:
        engine.dispose()
    if before == after:
        print(f"schema is up to date (revision {after})")
    else:
        print(f"schema upgraded from {before or 'empty'} to {after}")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from db.engine import connect
    from db.verify import verify

    with connect(args.db, args.data_dir, create=False) as database:
        if args.clean_tmp:
            removed = database.blobs.clean_tmp()
            print(f"removed {removed} temporary file{'' if removed == 1 else 's'}", file=sys.stderr)
        report = verify(database, rehash=not args.no_rehash)
    if args.json:
        json.dump(report.to_dict(), sys.stdout)
        sys.stdout.write("\n")
    else:
        print("\n".join(report.lines()))
    return 0 if report.ok else 1


def _info(args: argparse.Namespace) -> int:
    from sqlalchemy import func, select

    from db import migrate
    from db.engine import connect, require_existing, resolve_location
    from db.models import (Artifact, Blob, CaptureRecord, EnrollmentSession, Finger, PipelineRun,
                           Result, Subject)

    require_existing(resolve_location(args.db, args.data_dir))  # an empty schema is reported
    with connect(args.db, args.data_dir, upgrade=False) as database:
        info = {"url": database.engine.url.render_as_string(hide_password=True),
                "data_dir": str(database.data_dir),
                "data_dir_source": database.location.data_dir_source,
                "schema": migrate.current_revision(database.engine),
                "code_schema": migrate.head_revision(), "rows": {}}
        if info["schema"] is not None:
            with database.read_session() as s:
                for model in (Subject, EnrollmentSession, Finger, CaptureRecord, Blob, Artifact,
                              Result, PipelineRun):
                    info["rows"][model.__tablename__] = s.scalar(select(func.count()).select_from(model))
    if args.json:
        json.dump(info, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"database      {info['url']}")
        print(f"data dir      {info['data_dir']} ({info['data_dir_source']})")
        print(f"schema        {info['schema'] or 'empty (run fpstation db upgrade)'}"
              f" (this fpstation: {info['code_schema']})")
        for name, count in info["rows"].items():
            print(f"{name:<14}{count}")
    return 0
