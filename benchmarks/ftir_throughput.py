"""Benchmark: FTIR emulator-to-adapter frame throughput and latency over pyusb (640x640 frames).

Prints frames per second sustained for 120-frame rolling sequences (sensor unpaced, and paced at
its frame period) and per-frame latency from "frame ready in the sensor" to "frame returned".
"""
from __future__ import annotations

# Usage: .venv/bin/python benchmarks/ftir_throughput.py [--frames 120] [--repeat 5]
#            [--period-ms 20] [--seed 0] [--faults SPEC] [--png]
# --faults takes the emulator's fault script (e.g. random:20); unplugs are left out.
# Throughput: capture_sequence(frames) with the sensor unpaced (period 0): everything between
# the emulated device and the caller (pyusb, bulk transfers, reassembly, two CRC32s, frame
# objects); --png also times PNG encoding of those frames (what a recording adds), apart. Latency: read_frame()
# in a loop with the sensor paced at --period-ms (and a 4-frame device buffer); latency is
# time.perf_counter() when read_frame returns minus when the emulator made the frame ready.
import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.record import encode_frames  # noqa: E402
from drivers.usb_sensor.emulator import from_url, parse_faults, phantom_frames  # noqa: E402


def faults(args, seed):
    """The fault script without unplugs (an unplug ends a capture; the supervisor's business)."""
    return [f for f in parse_faults(args.faults, seed=seed, span=args.frames)
            if f.kind != "unplug"]


def throughput(args) -> tuple[list[float], list[float]]:
    """Frames/s of capture_sequence alone, and (with --png) of PNG encoding of its frames."""
    rates, png_rates = [], []
    for k in range(args.repeat):
        sensor = from_url(f"emu://contact?seed={args.seed}&period_ms=0",
                          faults=faults(args, args.seed + k))
        with sensor:
            start = time.perf_counter()
            result = sensor.capture_sequence(args.frames, timeout=120)
            elapsed = time.perf_counter() - start
        assert len(result.frames) == args.frames
        rates.append(args.frames / elapsed)
        if args.png:
            start = time.perf_counter()
            serial = [frame.png() for frame in result.frames]
            one = args.frames / (time.perf_counter() - start)
            start = time.perf_counter()
            pooled = encode_frames(result.frames)
            png_rates.append((one, args.frames / (time.perf_counter() - start)))
            assert pooled == serial
    return rates, png_rates


def latency(args) -> tuple[list[float], float, dict]:
    sensor = from_url(f"emu://contact?seed={args.seed}&period_ms={args.period_ms}",
                      faults=faults(args, args.seed), buffer_frames=4)
    lat = []
    with sensor:
        emu = sensor.emulator
        start = time.perf_counter()
        for _ in range(args.frames):
            frame = sensor.read_frame(timeout=30)
            now = time.perf_counter()
            ready = next(r["ready"] for r in reversed(emu.emitted)
                         if r["sequence"] == frame.header["sequence"])
            lat.append(now - ready)
        elapsed = time.perf_counter() - start
        sensor.stop_streaming()
        stats = sensor.stats
    return lat, args.frames / elapsed, stats


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--period-ms", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--faults", default="", help="fault script, e.g. random:20")
    parser.add_argument("--png", action="store_true", help="also encode every frame as PNG")
    args = parser.parse_args(argv)

    t = time.perf_counter()
    frames = phantom_frames(args.seed)
    print(f"phantom rolling sequence: {frames.shape[0]} frames of {frames.shape[2]}x"
          f"{frames.shape[1]} (simulated in {time.perf_counter() - t:.1f} s, played back and "
          "forth)")
    rates, png_rates = throughput(args)
    print(f"throughput (capture_sequence, sensor unpaced, {args.frames}-frame sequence, "
          f"{args.repeat} runs): median {statistics.median(rates):.0f} frames/s, min "
          f"{min(rates):.0f}, max {max(rates):.0f}  "
          f"[{(640 * 640 * statistics.median(rates)) / 1e6:.0f} MB/s]")
    if png_rates:
        one = statistics.median(r[0] for r in png_rates)
        pooled = statistics.median(r[1] for r in png_rates)
        print(f"PNG encoding of those frames: one thread median {one:.1f} frames/s; the recording "
              f"tap's encoder (drivers.record.encode_frames, {os.cpu_count()} threads) median "
              f"{pooled:.1f} frames/s = {pooled / one:.2f} x one thread")
    lat, fps, stats = latency(args)
    lat_ms = sorted(x * 1000 for x in lat)
    p95 = lat_ms[min(len(lat_ms) - 1, int(0.95 * len(lat_ms)))]
    print(f"paced at {args.period_ms:g} ms ({1000 / args.period_ms if args.period_ms else 0:.0f} "
          f"frames/s): sustained {fps:.1f} frames/s; latency median {statistics.median(lat_ms):.2f}"
          f" ms, p95 {p95:.2f} ms, max {lat_ms[-1]:.2f} ms; dropped {stats['dropped']}, "
          f"corrupt {stats['corrupt']}")
    ok = min(rates) > 30
    print(f"requirement > 30 frames/s sustained: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
