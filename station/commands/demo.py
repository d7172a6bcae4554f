"""``fpstation demo``: a complete headless enrollment of a phantom subject at an emulated booth.

The emulators run on their real transports (serial pty, injected USB backend, HID, HTTP
upload); the real protocol state machine records every capture through the recording tap;
each finger is processed by the pipeline runner while the next is captured; results go to
the database, which is then verified and exported. A killed demo resumes where it stopped.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

from station.errors import UsageError

MARKER = "demo.json"


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="headless enrollment of a phantom subject at an emulated booth: capture, "
                     "process, store, verify, export", description=__doc__)
    p.add_argument("--fingers", type=int, default=10, metavar="N",
                   help="fingers to enroll, the first N in ISO order (default 10)")
    p.add_argument("--out", type=Path, default=Path("demo-output"),
                   help="folder for everything the demo makes (default ./demo-output)")
    p.add_argument("--db", metavar="URL", default=None,
                   help="database URL (default: SQLite in the output folder)")
    p.add_argument("--seed", type=int, default=1, help="phantom subject seed (default 1)")
    p.add_argument("--profile", default="full", choices=["full", "small"],
                   help="phantom profile (default full; small is quick and coarse)")
    p.add_argument("--workers", type=int, default=None,
                   help="pipeline worker processes (default: the CPU count; the demo has no "
                        "screen to keep responsive)")
    p.add_argument("--no-export", action="store_true", help="skip the export at the end")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it holds a finished demo (default: refuse; an "
                        "interrupted demo there is resumed without it)")
    p.set_defaults(func=run)


def _prepare_out(out: Path, force: bool) -> Path | None:
    """The session of an interrupted demo in ``out`` (to resume), or None after making ``out``
    ready for a new demo (a finished demo's output is replaced only with ``force``, a folder
    that is not a demo's never)."""
    from core.session import MANIFEST_NAME
    from station.outputs import prepare_output_folder
    marker = out / MARKER
    if marker.is_file():
        try:
            state = json.loads(marker.read_text() or "{}")
        except ValueError:
            state = {}
        if state.get("state") != "done":
            found = sorted(p for p in (out / "sessions").glob("*")
                           if (p / MANIFEST_NAME).is_file())
            if found:
                return found[-1]
    prepare_output_folder(out, force, ours=lambda p: (p / MARKER).is_file(),
                          what="a demo output folder")
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    marker.write_text(json.dumps({"state": "running"}) + "\n")
    return None


def run(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    from core.session import read_session
    from db.engine import connect
    from db.verify import verify
    from station.booth import PhantomBooth
    from station.capture import CaptureController, CaptureTimeouts
    from station.headless import ScriptedOperator, TerminalProgress, enroll, process_session, \
        wait_all
    from station.pipeline import PipelineRunner, prepare_worker_process, stage_infos
    from station.results import format_table, results_table, session_results

    if not 1 <= args.fingers <= 10:
        raise UsageError(f"--fingers must be 1..10, not {args.fingers}")
    out: Path = args.out
    start, cpu0 = time.perf_counter(), time.process_time()
    resume = _prepare_out(out, args.force)
    positions = list(range(1, args.fingers + 1))
    captured = False
    if resume is not None:
        earlier = read_session(resume, verify=False).manifest
        positions = [int(f.position) for f in earlier.fingers]
        captured = earlier.finished is not None
    url = args.db or f"sqlite:///{(out / 'fpstation.sqlite3').resolve()}"
    # no data folder given: the database file keeps its files beside it (fpstation.sqlite3.data),
    # so a later `fpstation export --db URL` (or db verify) finds them with the URL alone
    database = connect(url)
    infos = stage_infos()
    available = [s for s in infos if s.available]
    progress = TerminalProgress(6 * len(positions), len(positions), len(infos),
                                quiet=args.quiet)
    timings: dict[str, float] = {}
    # the phantom booth's simulation stands in for the devices' own hardware: it shares the
    # CPU with the pipeline's workers, not with the station
    sim_pool = ProcessPoolExecutor(1 if args.profile == "small" else 2,
                                   mp_context=mp.get_context("spawn"),
                                   initializer=prepare_worker_process)
    try:
        booth = PhantomBooth(args.seed, positions, args.profile, executor=sim_pool,
                             phone_spool=str((out / "phone-spool").resolve()))
        runner = PipelineRunner(database, workers=args.workers or os.cpu_count() or 2)
        runner.subscribe(progress.on_stage)
        controller = CaptureController(booth.devices(), station_id="demo-booth",
                                       operator="demo", sessions_root=out / "sessions",
                                       roll_frames=80 if args.profile == "full" else 10,
                                       timeouts=CaptureTimeouts(photo_s=30.0))
        try:
            if not captured:
                controller.open_devices()
            for role in ("scanner", "contact", "phone", "trigger"):
                if not captured and not controller.supervisor(role).wait_ready(20):
                    raise UsageError(f"the emulated {role} did not open: "
                                     f"{controller.device_states()[role].last_error}")
            if captured:
                progress.say(f"session {resume.name} was captured; processing what is left")
            elif resume is not None:
                snap = controller.resume_session(resume)
                progress.say(f"resuming session {controller.session_id} at "
                             f"{snap.cursor or 'its end'} ({snap.done} steps done, "
                             f"{snap.skipped} skipped)")
                for p in snap.fingers:
                    if snap.finger_complete(p):
                        runner.submit(resume, p)
            else:
                controller.start_session(f"PHANTOM-{args.seed:04d}", positions)
            folder = resume if captured else controller.session_folder
            (out / MARKER).write_text(json.dumps({"state": "running",
                                                  "session": str(folder)}) + "\n")
            if not captured:
                operator = ScriptedOperator(
                    lambda req, c: booth.present(req, c.phone_url), pedal=booth.press_pedal)
                t = time.perf_counter()
                enroll(controller, runner, operator, progress)
                controller.finish_session(force=True)
                timings["capture"] = time.perf_counter() - t
        finally:
            controller.close()
        t = time.perf_counter()
        submitted = {runner.job_state(j).position for j in runner.jobs()}
        process_session(runner, folder,
                        positions=[p for p in positions if p not in submitted])
        wait_all(runner, runner.jobs())
        # the finished manifest (finish time) goes to the database too
        from db.sync import sync_session
        sync_session(database, folder)
        runner.close()
        timings["processing_after_capture"] = time.perf_counter() - t
        progress.close()
        t = time.perf_counter()
        report = verify(database)
        timings["verify"] = time.perf_counter() - t
        session = read_session(folder, verify=True)
        sid = session.manifest.session_id
        export_summary = None
        if not args.no_export:
            from db.export import ExportOptions, export
            t = time.perf_counter()
            target = out / "export"
            if target.exists():
                shutil.rmtree(target)
            from station.stages.extract import image_minutiae
            export_summary = export(database, ExportOptions(
                out=target, minutiae=image_minutiae, workers=args.workers or os.cpu_count() or 2))
            timings["export"] = time.perf_counter() - t
        results = session_results(database, sid)
    finally:
        sim_pool.shutdown(cancel_futures=True)
        progress.close()
        database.close()
    unavailable = {s.name: s.note for s in infos if not s.available}
    table = results_table(results, unavailable)
    timings["total"] = time.perf_counter() - start
    summary = {
        "output": str(out), "session": str(folder), "session_id": sid, "database": url,
        "fingers": positions, "captures": len(session.manifest.all_captures()),
        "stages": [s.name for s in available],
        "not_available": sorted(unavailable),
        "results": [{"position": r.position, "captures": r.captures, "retaken": r.retakes,
                     "stages": {k: [dict(row, figures=row["figures"]) for row in v.rows]
                                for k, v in r.stages.items()}} for r in results],
        "verify_ok": report.ok,
        "export": None if export_summary is None else str(out / "export"),
        "export_templates": None if export_summary is None else export_summary.templates,
        # images the export found no stored template for (extracted at export time): 0 when
        # the extract stage ran on every finger
        "export_extracted": None if export_summary is None else export_summary.extracted,
        "seconds": timings,
        "cpu_seconds_main_process": time.process_time() - cpu0,
    }
    (out / MARKER).write_text(json.dumps({"state": "done", **summary}, indent=1,
                                         default=str) + "\n")
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(f"session   {folder} ({summary['captures']} captures, verified)")
        print(f"database  {url} (db verify: {'ok' if report.ok else 'PROBLEMS'})")
        if export_summary is not None:
            print(f"export    {out / 'export'} ({export_summary.templates} templates, "
                  f"{export_summary.extracted} images extracted at export)")
        print()
        print(format_table(table))
        if unavailable:
            print("\nn/a: " + "; ".join(f"{k} {v}" for k, v in sorted(unavailable.items())))
        print("\nseconds   " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    if not report.ok:
        print("\n".join(report.lines()), file=sys.stderr)
        return 1
    return 0
