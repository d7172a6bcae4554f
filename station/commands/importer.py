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
    parser.add_argument("--process", "--unwrap", action="store_true", dest="process",
                        help="then run the pipeline on every finger of each imported session "
                             "(the stages that exist: unwrapped scans, templates, ...), storing "
                             "the results; stages already stored are not run again")
    parser.add_argument("--workers", type=int, default=None,
                        help="pipeline worker processes with --process")
    parser.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from core.errors import FpstationError
    from db.engine import connect
    from db.importer import folder_kind, import_session
    from station.wording import count

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[import] {msg}", file=sys.stderr, flush=True)

    def out(msg: str) -> None:
        if not args.quiet:
            print(msg, flush=True)

    failed = 0
    imported = []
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
                imported.append(folder)
                out(line)
            except FpstationError as exc:
                failed += 1
                print(f"fpstation import: error: {folder}: not imported: {exc}", file=sys.stderr,
                      flush=True)
        if args.process and imported:
            failed += _process(database, imported, args.workers, say, out)
    if failed and len(args.folders) > 1:
        print(f"fpstation import: error: {failed} of {len(args.folders)} folders failed; the "
              "others were imported", file=sys.stderr)
    return 1 if failed else 0


def _process(database, folders, workers, say, out) -> int:
    """Run the pipeline runner on every finger of the imported sessions; returns the number of
    sessions with a failed stage."""
    from station.headless import process_session, wait_all
    from station.pipeline import StageState, PipelineRunner

    def report(event) -> None:
        if event.state in StageState.FINAL and event.state != StageState.UNAVAILABLE:
            say(f"finger {event.position:02d} {event.stage}: {event.state}"
                + (f" ({event.message})" if event.message else ""))

    bad = 0
    with PipelineRunner(database, workers=workers) as runner:
        runner.subscribe(report)
        for folder in folders:
            jobs = process_session(runner, folder, every_finger=True)
            wait_all(runner, jobs)
            states = [st for j in jobs for _k, st, _p, _m in runner.job_state(j).stages]
            failed = states.count(StageState.FAILED)
            bad += bool(failed)
            out(f"{folder}: {len(jobs)} fingers processed"
                + (f", {failed} stages failed" if failed else ""))
    return bad
