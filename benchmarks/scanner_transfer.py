"""Benchmark of the serial scanner's point-cloud transfer: a 500k-point scan through the pty.

Runs the emulator and the real pyserial adapter in one process and times whole captures
(trigger, status polls, chunked transfer with CRCs, sha256 check, release) of a binary PLY of
``--points`` points (xyz float32, 12 bytes a point). The acceptance bound is 2 s per capture.

Usage: ``python benchmarks/scanner_transfer.py [--points N] [--repeat R] [--chunk BYTES ...]
[--faults SPEC] [--json]``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script from anywhere in the checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

BOUND_S = 2.0


def scan_bytes(n_points: int, seed: int = 0) -> bytes:
    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud

    rng = np.random.default_rng(seed)
    return ply_bytes(PointCloud(rng.normal(size=(n_points, 3)) * [8.0, 8.0, 12.0]))


def measure(data: bytes, chunk: int, repeat: int, faults: str) -> dict:
    from drivers.scanner_serial.adapter import EmulatedSerialScanner
    from drivers.scanner_serial.emulator import ScannerEmulator, parse_faults

    emu = ScannerEmulator(seed=1, scans=[data], scan_s=0.0, faults=parse_faults(faults))
    times, transfers = [], []
    with EmulatedSerialScanner(emu, settings={"chunk_size": chunk, "baud": 100_000_000}) as dev:
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = dev.capture(60)
            times.append(time.perf_counter() - t0)
            transfers.append(dev.last_transfer["transfer_s"])
            assert result.data == data
        resends = dev.last_transfer["resends"]
    best = min(times)
    return {"chunk_bytes": chunk, "bytes": len(data), "capture_s": times,
            "median_capture_s": statistics.median(times), "best_capture_s": best,
            "median_transfer_s": statistics.median(transfers),
            "rate_mb_s": len(data) / statistics.median(transfers) / 1e6,
            "resends_last": resends, "under_bound": max(times) < BOUND_S}


def main(argv: list[str] | None = None) -> int:
    from drivers.scanner_serial.protocol import DEFAULT_CHUNK_SIZE

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=500_000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--chunk", type=int, nargs="+",
                   default=sorted({16384, DEFAULT_CHUNK_SIZE, 262144}))
    p.add_argument("--faults", default="", help="emulator faults, e.g. corrupt@10,no-answer@20")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    data = scan_bytes(args.points)
    rows = [measure(data, c, args.repeat, args.faults) for c in args.chunk]
    if args.json:
        print(json.dumps({"points": args.points, "bound_s": BOUND_S, "runs": rows}, indent=2))
    else:
        print(f"{args.points} points, {len(data) / 1e6:.2f} MB binary PLY, {args.repeat} "
              f"captures per chunk size, bound {BOUND_S:g} s per capture")
        for r in rows:
            print(f"  chunk {r['chunk_bytes']:>7} B: capture median {r['median_capture_s']:.3f} s "
                  f"(best {r['best_capture_s']:.3f}, worst {max(r['capture_s']):.3f}), "
                  f"transfer {r['rate_mb_s']:.1f} MB/s, "
                  f"{'OK' if r['under_bound'] else 'OVER THE BOUND'}")
    return 0 if all(r["under_bound"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
