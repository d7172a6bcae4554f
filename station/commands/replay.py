"""``fpstation replay``: run a recorded session again through the protocol state machine
(``replay://`` adapters, the recording tap), the pipeline runner and the database.

The replayed captures are recorded as a new session (same bytes, same hashes) beside the
others; each finger is processed as its steps finish, and the results are stored and printed.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("replay", help="run a recorded session through the protocol, the "
                                      "pipeline and the database again", description=__doc__)
    p.add_argument("session", type=Path, metavar="SESSION_DIR", help="recorded session folder")
    p.add_argument("--db", metavar="URL", default=None,
                   help="database URL (default: the configured one, else the per-user SQLite)")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="blob folder of the database (default: as configured)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where the replayed session is recorded (default: the per-user "
                        "sessions folder)")
    p.add_argument("--workers", type=int, default=None, help="pipeline worker processes")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--tui", action="store_true",
                   help="replay in the operator's Textual interface instead of headless")
    p.set_defaults(func=run)


def replay_devices(folder: Path) -> dict[str, str]:
    """The replay:// device URLs of a recorded session (scanner, contact sensor, phone)."""
    from urllib.parse import quote
    where = quote(str(Path(folder).resolve()))
    return {role: f"replay://{where}?device={kind}" for role, kind in
            (("scanner", "scanner"), ("contact", "contact"), ("phone", "phone"))}


def replay(folder: Path, database, *, out: Path | None = None, workers: int | None = None,
           quiet: bool = False, clock=None):
    """Replay ``folder`` into a new session under ``out``, process and store it; returns
    (new session folder, results, seconds)."""
    from core.capture import utc_now
    from core.session import read_session
    from drivers.registry import make_device
    from station.capture import CaptureController
    from station.headless import ReplayOperator, TerminalProgress, enroll, wait_all
    from station.pipeline import PipelineRunner, stage_infos
    from station.results import session_results

    recorded = read_session(folder, verify=True)
    m = recorded.manifest
    operator = ReplayOperator(recorded)
    positions = [int(f.position) for f in m.fingers]
    devices = {role: make_device(url) for role, url in replay_devices(folder).items()
               if recorded.captures(modality={"scanner": "scan-3d", "contact": "contact-frame",
                                              "phone": "photo"}[role])}
    if out is None:
        from core.paths import user_folder
        out = user_folder("data") / "sessions"
    now = (clock or utc_now)()
    new_id = f"{m.session_id}-replay-{now:%Y%m%d%H%M%S}"
    infos = stage_infos()
    progress = TerminalProgress(6 * len(positions), len(positions), len(infos), quiet=quiet)
    start = time.perf_counter()
    runner = PipelineRunner(database, workers=workers)
    runner.subscribe(progress.on_stage)
    controller = CaptureController(devices, station_id=m.station.id, operator="replay",
                                   sessions_root=out, roll_frames=operator.roll_frames)
    try:
        controller.open_devices()
        for role in devices:
            controller.supervisor(role).wait_ready(30)
        controller.start_session(m.subject_pseudonym, positions, session_id=new_id)
        new_folder = controller.session_folder
        enroll(controller, runner, operator, progress)
        controller.finish_session(force=True)
    finally:
        controller.close()
    try:
        wait_all(runner, runner.jobs())
        from db.sync import sync_session
        sync_session(database, new_folder)
    finally:
        runner.close()
        progress.close()
    return new_folder, session_results(database, new_id), time.perf_counter() - start


def run(args: argparse.Namespace) -> int:
    from db.engine import connect
    from station.pipeline import stage_infos
    from station.results import format_table, results_table

    if args.tui:   # the operator's screens on the replay adapters (station/tui)
        from station.tui.replay import run_replay_tui
        return int(run_replay_tui(args))
    database = connect(args.db, args.data_dir)
    try:
        folder, results, seconds = replay(args.session, database, out=args.out,
                                          workers=args.workers, quiet=args.quiet)
    finally:
        database.close()
    unavailable = {s.name: s.note for s in stage_infos() if not s.available}
    if args.json:
        print(json.dumps({"replayed": str(args.session), "session": str(folder),
                          "session_id": folder.name, "seconds": seconds,
                          "not_available": sorted(unavailable),
                          "results": [{"position": r.position, "captures": r.captures,
                                       "retaken": r.retakes,
                                       "stages": {k: list(v.rows) for k, v in r.stages.items()}}
                                      for r in results]}, default=str))
    else:
        print(f"replayed  {args.session} -> {folder}")
        print()
        print(format_table(results_table(results, unavailable)))
        if unavailable:
            print("\nn/a: " + "; ".join(f"{k} {v}" for k, v in sorted(unavailable.items())))
        print(f"\nseconds   {seconds:.1f}")
    return 0
