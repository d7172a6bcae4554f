"""``fpstation import FOLDER...``: ingest recorded sessions (or an fpstation export) into the database.

Importing a session already imported is a no-op; an interrupted import is completed by re-running it.
"""
from __future__ import annotations

import argparse
import sys

from station.commands.db import add_database_arguments


def register(sub) -> None:
    parser = sub.add_parser(
        "import", help="ingest recorded sessions (or an fpstation export) into the database",
        description=__doc__)
    parser.add_argument("folders", nargs="+", metavar="SESSION_DIR",
                        help="a recorded session folder (holding session.json), or the folder of "
                             "an `fpstation export`")
    add_database_arguments(parser)
    parser.add_argument("--unwrap", action="store_true",
                        help="then store the generic unwrapped image of every imported scan (a "
                             "pipeline run per scan; the export makes templates of them)")
    parser.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from db.engine import connect
    from db.importer import import_session, is_export, unwrap_scans

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[import] {msg}", file=sys.stderr, flush=True)

    with connect(args.db, args.data_dir) as database:
        for folder in args.folders:
            if is_export(folder):
                from db.export import import_export
                summary = import_export(database, folder, progress=say)
                print(f"{folder}: export with {summary['sessions']} sessions imported "
                      f"({summary['results']} results, {summary['artifacts']} artifacts)")
                continue
            result = import_session(database, folder, progress=say)
            print(f"{folder}: session {result.session_uid} {result.status} "
                  f"({result.captures} captures, {result.files_written} files written)")
            if args.unwrap:
                counts = unwrap_scans(database, session_uid=result.session_uid, progress=say)
                print(f"{folder}: {counts['unwrapped']} scans unwrapped, {counts['failed']} failed")
    return 0
