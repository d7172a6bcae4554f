"""``fpstation export --out DIR``: templates (ISO/ANSI), 500 ppi PNGs, PLYs and a manifest per finger.

Streaming and reproducible; ``--anonymize`` replaces pseudonyms by codes and drops operators.
"""
from __future__ import annotations

import argparse
import os
import sys

from station.commands.db import add_database_arguments


def register(sub) -> None:
    from db.parts import PARTS
    parser = sub.add_parser("export", help="export the database for an AFIS or for research "
                                           "(docs/formats/export.md)", description=__doc__)
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="new (or empty) output folder; with --zip, the zip file DIR.zip")
    parser.add_argument("--subject", action="append", metavar="PSEUDONYM", default=None,
                        help="export only this subject (repeat, or comma-separate); default all")
    parser.add_argument("--format", default=",".join(PARTS), metavar="PARTS",
                        help=f"comma-separated parts to write, from {', '.join(PARTS)} "
                             "(default all; 'raw' = the recorded session folders, needed to "
                             "re-import the export)")
    parser.add_argument("--anonymize", action="store_true",
                        help="replace pseudonyms with random codes and drop operator names")
    parser.add_argument("--anonymize-key", metavar="SECRET", default=None,
                        help="with --anonymize: derive the codes from this secret (same secret, "
                             "same codes) instead of at random")
    parser.add_argument("--zip", action="store_true", help="write one zip file instead of a folder")
    parser.add_argument("--skip-damaged", action="store_true",
                        help="leave out stored files that are missing or corrupted (listed in the "
                             "summary, manifest.json and export.json) instead of stopping")
    parser.add_argument("--force", action="store_true",
                        help="replace --out if it holds an fpstation export (once the new one is "
                             "complete); anything else is never replaced")
    parser.add_argument("--group-readable", action="store_true",
                        help="let the owner's group read the export (folders 0750, files 0640); "
                             "by default it is private to you (0700, 0600)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="processes that extract the minutiae of images without a stored "
                             "template (default: the CPU count; the export is the same)")
    add_database_arguments(parser)
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="print only warnings and errors (no progress, no summary)")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from db.engine import connect
    from db.export import ExportOptions, export
    from station.errors import UsageError
    from station.stages.extract import image_minutiae
    from station.wording import count

    if args.anonymize_key and not args.anonymize:
        raise UsageError("--anonymize-key needs --anonymize")
    subjects = None
    if args.subject:
        subjects = [p.strip() for item in args.subject for p in item.split(",") if p.strip()]
    parts = tuple(p.strip() for p in args.format.split(",") if p.strip())
    options = ExportOptions(out=args.out, subjects=subjects, parts=parts, anonymize=args.anonymize,
                            anonymize_key=args.anonymize_key, zip=args.zip,
                            skip_damaged=args.skip_damaged, group_readable=args.group_readable,
                            replace=args.force, minutiae=image_minutiae,
                            workers=args.workers or os.cpu_count() or 1)

    def say(msg: str) -> None:
        if not args.quiet:
            print(f"[export] {msg}", file=sys.stderr, flush=True)

    with connect(args.db, args.data_dir, create=False) as database:
        summary = export(database, options, progress=say)
    for problem in summary.problems:
        print(f"fpstation export: warning: {problem}", file=sys.stderr)
    for item in summary.left_out:
        print(f"fpstation export: warning: left out {item['path']}: stored file {item['sha256']} "
              f"({item['what']}) is {item['problem']}", file=sys.stderr)
    if not args.quiet:
        damaged = len({item["sha256"] for item in summary.left_out})
        left = f", {count(damaged, 'damaged stored file')} left out" if damaged else ""
        print(f"{summary.path}: {count(summary.subjects, 'subject')}, "
              f"{count(summary.files, 'file')} ({count(summary.bytes, 'byte')}), "
              f"{count(summary.templates, 'template')} ({count(summary.extracted, 'image')} had "
              f"their minutiae extracted){left}")
    return 0
