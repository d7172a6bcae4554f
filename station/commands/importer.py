"""``fpstation import FOLDER...``: ingest recorded sessions (or an fpstation export) into the database.

Importing a session already imported is a no-op; an interrupted import is completed by re-running it.
Every folder is tried: one line per folder (stdout, or an error on stderr); exit 1 if any failed.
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
    from core.errors import FpstationError
    from db.engine import connect
    from db.importer import folder_kind, import_session, unwrap_scans
    from station.wording import count

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[import] {msg}", file=sys.stderr, flush=True)

    def out(msg: str) -> None:
        if not args.quiet:
            print(msg, flush=True)

    failed = 0
    with connect(args.db, args.data_dir) as database:
        say(database.location.describe())
        for folder in args.folders:  # one line per folder; a bad one does not stop the others
            try:
                if folder_kind(folder) == "export":
                    from db.export import import_export
                    summary = import_export(database, folder, progress=say)
                    out(f"{folder}: export with {count(summary['sessions'], 'session')} imported "
                        f"({count(summary['results'], 'result')}, "
                        f"{count(summary['artifacts'], 'artifact')})")
                    continue
                result = import_session(database, folder, progress=say)
                line = (f"{folder}: session {result.session_uid} {result.status} "
                        f"({count(result.captures, 'capture')}, "
                        f"{count(result.files_written, 'file')} written)")
                if args.unwrap:
                    counts = unwrap_scans(database, session_uid=result.session_uid, progress=say)
                    line += (f"; {count(counts['unwrapped'], 'scan')} unwrapped, "
                             f"{counts['failed']} failed")
                out(line)
            except FpstationError as exc:
                failed += 1
                print(f"fpstation import: error: {folder}: not imported: {exc}", file=sys.stderr,
                      flush=True)
    if failed and len(args.folders) > 1:
        print(f"fpstation import: error: {failed} of {len(args.folders)} folders failed; the "
              "others were imported", file=sys.stderr)
    return 1 if failed else 0
