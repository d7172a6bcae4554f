"""Database scale benchmark: ingest 10,000 captures' metadata (rows/s), export 100 subjects (peak RSS).

Usage: ``nice -n 10 .venv/bin/python benchmarks/db_scale.py [--subjects 100] [--db URL] [--work DIR]``
(tiny payloads: 16x16 PNG frames, 8-point PLY scans; 10 fingers x (2 scans + 8 sampled frames)).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from core.capture import DeviceIdentity  # noqa: E402
from core.io.image_io import encode_image  # noqa: E402
from core.io.pointcloud_io import ply_bytes  # noqa: E402
from core.pointcloud import PointCloud  # noqa: E402
from core.session import SessionWriter  # noqa: E402

PEAK_LIMIT_MB = 300.0


def make_sessions(root: Path, subjects: int, fingers: int, png_size: int) -> list[Path]:
    """One session per subject: per finger 2 scans and a roll of 8 sampled frames (10 captures)."""
    rng = np.random.default_rng(2026)
    scanner = DeviceIdentity("scanner", "SL-1", "SN1", "1.0")
    ftir = DeviceIdentity("ftir", "F-3", "FT9", "3.0")
    folders = []
    for i in range(subjects):
        folder = root / f"session-{i:04d}"
        folders.append(folder)
        if (folder / "session.json").is_file():
            continue
        t0 = datetime(2026, 1, 1, tzinfo=timezone.utc) + timedelta(hours=i)
        ticks = iter(range(1, 1 << 30))
        with SessionWriter(folder, session_id=f"bench-{i:04d}", station_id="bench",
                           software_version="bench", operator="bench-operator",
                           subject_pseudonym=f"BENCH-{i:04d}",
                           clock=lambda: t0 + timedelta(seconds=next(ticks))) as w, w.batch():
            for pos in range(1, fingers + 1):
                for step in ("scan-left", "scan-right"):
                    w.add_capture(pos, step, ply_bytes(PointCloud(rng.normal(0, 5, (8, 3)))),
                                  device=scanner, quality={"points": 8.0})
                for f in range(8):
                    px = rng.integers(0, 256, (png_size, png_size), dtype=np.uint8)
                    w.add_capture(pos, "contact-roll", encode_image(px, "png", ppi=500.0),
                                  device=ftir, frame_index=f, sampled=True,
                                  quality={"contact_area": 0.5})
                w.mark_step(pos, "contact-roll", "done")
    return folders


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--subjects", type=int, default=100)
    parser.add_argument("--fingers", type=int, default=10)
    parser.add_argument("--png-size", type=int, default=16)
    parser.add_argument("--db", default=None, help="database URL (default: SQLite in --work)")
    parser.add_argument("--work", default=None, help="work folder (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the work folder")
    args = parser.parse_args(argv)

    work = Path(args.work or tempfile.mkdtemp(prefix="fpstation-dbbench."))
    work.mkdir(parents=True, exist_ok=True)
    data = work / "data"
    url = args.db or f"sqlite:///{data / 'fpstation.sqlite3'}"
    try:
        t = time.perf_counter()
        folders = make_sessions(work / "sessions", args.subjects, args.fingers, args.png_size)
        print(f"sessions recorded: {len(folders)} in {time.perf_counter() - t:.1f} s")

        from db.engine import connect
        from db.importer import import_session
        database = connect(url, data)
        rows = captures = 0
        rows_s = 0.0
        t = time.perf_counter()
        for folder in folders:
            r = import_session(database, folder)
            rows += r.rows
            captures += r.captures
            rows_s += r.rows_seconds
        total_s = time.perf_counter() - t
        database.close()
        print(f"ingest: {captures} captures, {rows} rows in {rows_s:.2f} s of database work "
              f"-> {rows / rows_s:,.0f} rows/s ({captures / rows_s:,.0f} captures/s)")
        print(f"ingest end to end (verify hashes, store files with fsync, rows): {total_s:.1f} s "
              f"-> {captures / total_s:,.0f} captures/s")

        out = work / "export"
        shutil.rmtree(out, ignore_errors=True)
        cmd = [sys.executable, "-m", "station.cli", "export", "--out", str(out), "--db", url,
               "--data-dir", str(data), "-q"]
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        stdout, stderr = proc.stdout.read(), proc.stderr.read()
        export_s = time.perf_counter() - t
        if os.waitstatus_to_exitcode(status) != 0:
            print(stderr, file=sys.stderr)
            return 1
        peak_mb = usage.ru_maxrss / 1024.0  # Linux: kilobytes
        marker = json.loads((out / "export.json").read_text())
        print(f"export: {marker['subjects']} subjects, {marker['files']} files in {export_s:.1f} s;"
              f" peak memory (max RSS of the export process) {peak_mb:.0f} MB "
              f"(limit {PEAK_LIMIT_MB:.0f} MB)")
        print(stdout.strip())
        return 0 if peak_mb < PEAK_LIMIT_MB else 1
    finally:
        if not args.keep and not args.work:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
