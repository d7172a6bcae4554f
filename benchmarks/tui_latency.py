"""Benchmark: key-press-to-screen-update latency of the station TUI while the pipeline is busy.

Prints the median and 99th percentile of the time from a key event entering the app to the
first frame drawn that shows its effect, with the pipeline idle (the reference, same run) and
busy (fingers being processed by the runner's worker processes while the operator works).
"""
from __future__ import annotations

# Usage: .venv/bin/python benchmarks/tui_latency.py [--presses 200] [--idle 60] [--fingers 4]
#            [--profile small] [--workers N] [--gap-ms 60,160] [--json]
# The real app (make_app) on the emulated booth (station.booth.PhantomBooth, real transports),
# run headless by Textual's test driver at 140x44. Fingers are captured through the app's own
# capture action; each finished finger goes to the runner, whose workers process it while the
# benchmark presses keys. A key is posted as a Key event (as the terminal driver posts it);
# the keys alternate F4 (processing screen), F3 (capture screen), n and b (the protocol cursor
# forward and back: the controller call, its notification, the step list's redraw). "Screen
# update" is the first compositor update that the app renders (to terminal escape sequences,
# as for a terminal; only the write to the terminal is left out) after the key's effect is in
# the app's state. Busy samples are those pressed and drawn while a finger was processing.
# Acceptance: busy median <= 50 ms and p99 <= 200 ms. CPU seconds: this process (the UI, the
# devices' emulators) and the worker processes (the pipeline).
import argparse
import asyncio
import json
import random
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MEDIAN_MS, P99_MS = 50.0, 200.0


class FrameClock:
    """Wraps the app's ``_display``: renders each compositor update as the terminal driver
    would and notes when the pending key's effect was first on screen."""

    def __init__(self, app):
        self.app = app
        self.pending = None          # condition() of the key in flight
        self.shown_at: float | None = None
        self.shown_cpu: float | None = None
        original = app._display

        def display(screen, renderable):
            if renderable is not None and hasattr(renderable, "render_segments"):
                renderable.render_segments(app.console)
            if self.pending is not None and self.shown_at is None and self.pending():
                self.shown_at = time.perf_counter()
                self.shown_cpu = time.thread_time()
            return original(screen, renderable)
        app._display = display


async def press(app, clock: FrameClock, key: str, condition,
                timeout: float = 10.0) -> tuple[float, float]:
    """Post ``key``; seconds until a frame shows ``condition()`` true, and the CPU seconds
    the UI's thread (the event loop's) spent meanwhile."""
    from textual import events
    clock.pending, clock.shown_at = condition, None
    cpu = time.thread_time()
    start = time.perf_counter()
    app.post_message(events.Key(key, key if len(key) == 1 else None))
    while clock.shown_at is None:
        if time.perf_counter() - start > timeout:
            raise RuntimeError(f"key {key!r}: no frame showed its effect within {timeout:g} s")
        await asyncio.sleep(0.001)
    clock.pending = None
    return clock.shown_at - start, clock.shown_cpu - cpu


def key_plan(app):
    """(key, condition) pairs, one round: F4, F3, n, b."""
    from station.tui.screens.capture import CaptureScreen
    from station.tui.screens.processing import ProcessingScreen

    def cursor_moved(before):
        return lambda: app.state.protocol.cursor != before

    yield "f4", lambda: isinstance(app.screen, ProcessingScreen)
    yield "f3", lambda: isinstance(app.screen, CaptureScreen)
    snap = app.state.protocol
    before = snap.cursor
    if before is None or (before.position, before.step) == (snap.fingers[-1], "contact-roll"):
        return                      # nothing to move to: screen switches only
    yield "n", cursor_moved(before)
    after = app.state.protocol.cursor
    yield "b", cursor_moved(after)


async def measure(app, clock, count: int, gap_ms, *, busy: bool, capture_more=None):
    """``count`` latencies (s); with ``busy`` only those pressed and drawn while processing
    ran (``capture_more()`` captures another finger when processing has run dry)."""
    out = []
    rng = random.Random(1)
    while len(out) < count:
        if busy and not app.state.processing_active():
            if capture_more is None or not await capture_more():
                break
            continue
        for key, condition in key_plan(app):
            was_busy = bool(app.state.processing_active())
            seconds, cpu = await press(app, clock, key, condition)
            if not busy or (was_busy and app.state.processing_active()):
                out.append((seconds, cpu, key))
            await asyncio.sleep(rng.uniform(*gap_ms) / 1000)
    return out[:count]


async def capture_finger(app, booth) -> bool:
    """The current finger's remaining steps through the app's capture action."""
    snap = app.state.protocol
    if snap is None or snap.cursor is None:
        return False
    position = snap.cursor.position
    while app.state.protocol.cursor is not None and app.state.protocol.cursor.position == position:
        request = app.state.current_request
        done = app.state.protocol.done
        booth.present(request, app.controller.phone_url)
        app.action_capture()
        end = time.monotonic() + 120
        while not (app.state.protocol.done > done and not app.state.capture.busy):
            if time.monotonic() > end:
                raise RuntimeError(f"capture of {request.position} {request.step} timed out")
            await asyncio.sleep(0.02)
    return True


def figures(samples: list[tuple[float, float]]) -> dict:
    """Wall latency and UI-thread CPU per key, in ms."""
    if not samples:
        return {"n": 0}
    ms = np.asarray([s[:2] for s in samples]) * 1000
    wall, cpu = ms[:, 0], ms[:, 1]
    keys = np.asarray([s[2] for s in samples])
    per_key = {k: {"n": int((keys == k).sum()), "median_ms": float(np.median(wall[keys == k])),
                   "ui_cpu_median_ms": float(np.median(cpu[keys == k]))}
               for k in sorted(set(keys.tolist()))}
    return {"n": int(len(ms)), "median_ms": float(np.median(wall)),
            "p90_ms": float(np.percentile(wall, 90)), "p99_ms": float(np.percentile(wall, 99)),
            "max_ms": float(wall.max()), "ui_cpu_median_ms": float(np.median(cpu)),
            "ui_cpu_p99_ms": float(np.percentile(cpu, 99)), "per_key": per_key}


def _profiler(args, phase: str):
    """A running cProfile profiler when ``--profile-out`` asks for ``phase``, else None."""
    if not args.profile_out or args.profile_phase != phase:
        return None
    import cProfile
    profiler = cProfile.Profile()
    profiler.enable()
    return profiler


def _dump(profiler, args) -> None:
    if profiler is not None:
        profiler.disable()
        profiler.dump_stats(args.profile_out)


async def run(args, tmp: Path) -> dict:
    from station.booth import PhantomBooth, simulate_content
    from station.capture import CaptureTimeouts
    from station.tui import TuiConfig, make_app
    from station.tui.screens.subject import SubjectChoice

    positions = tuple(range(2, 2 + args.fingers))
    content = simulate_content(7, 2, args.profile)
    booth = PhantomBooth(7, positions, args.profile, prepared={p: content for p in positions})
    config = TuiConfig(devices=booth.devices(), database=f"sqlite:///{tmp / 'bench.sqlite3'}",
                       data_dir=tmp / "data", sessions_root=tmp / "sessions",
                       operator="bench", station_id="bench", workers=args.workers,
                       roll_frames=10, timeouts=CaptureTimeouts(30.0, 30.0, 30.0, 10.0),
                       preview="halfcell", offer_resume=False, fingers=positions)
    app = make_app(config)
    async with app.run_test(size=(140, 44)) as pilot:
        end = time.monotonic() + 120
        while not (app.runner is not None and app.state.devices and all(
                d.state in ("ready", "busy") for d in app.state.devices.values())):
            if time.monotonic() > end:
                raise RuntimeError("the booth's devices did not open within 120 s")
            await pilot.pause(0.1)
        app.start_session(SubjectChoice("P-bench", True, positions))
        while app.state.protocol is None:
            await pilot.pause(0.05)
        clock = FrameClock(app)
        cpu0 = time.process_time()
        profiler = _profiler(args, "idle")
        idle = await measure(app, clock, args.idle, args.gap_ms, busy=False)
        _dump(profiler, args)
        cpu_idle = time.process_time() - cpu0
        await capture_finger(app, booth)

        async def more():
            return await capture_finger(app, booth)
        cpu0 = time.process_time()
        profiler = _profiler(args, "busy")
        busy = await measure(app, clock, args.presses, args.gap_ms, busy=True,
                             capture_more=more)
        _dump(profiler, args)
        cpu_busy = time.process_time() - cpu0
        await pilot.press("ctrl+q")
        if app.state.processing_active():      # quit asks first while processing runs
            await pilot.pause(0.2)
            app.exit()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = {"idle": figures(idle), "busy": figures(busy),
              "cpu_s": {"ui_idle_phase": cpu_idle, "ui_busy_phase": cpu_busy,
                        "workers": children.ru_utime + children.ru_stime},
              "fingers": args.fingers, "profile": args.profile}
    b, i = result["busy"], result["idle"]
    if b["n"] and i["n"]:
        result["busy_over_idle_median"] = b["median_ms"] / i["median_ms"]
        result["pass"] = b["median_ms"] <= MEDIAN_MS and b["p99_ms"] <= P99_MS
    else:
        result["pass"] = False
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--presses", type=int, default=200, help="busy samples (default 200)")
    parser.add_argument("--idle", type=int, default=60, help="idle reference samples")
    parser.add_argument("--fingers", type=int, default=4,
                        help="fingers captured (each is processed while keys are pressed)")
    parser.add_argument("--profile", default="small", choices=("small", "full"))
    parser.add_argument("--workers", type=int, default=None,
                        help="pipeline worker processes (default: CPU count minus one)")
    parser.add_argument("--gap-ms", default="60,160",
                        help="operator's pause between keys, uniform in MIN,MAX ms")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--profile-out", metavar="FILE", default=None,
                        help="cProfile statistics of one phase (--profile-phase) to FILE: the "
                             "calls made on the UI's thread (the event loop's)")
    parser.add_argument("--profile-phase", choices=("idle", "busy"), default="idle",
                        help="the phase --profile-out profiles (default idle)")
    args = parser.parse_args()
    args.gap_ms = tuple(float(v) for v in args.gap_ms.split(","))
    with tempfile.TemporaryDirectory(prefix="tui-latency-") as tmp:
        result = asyncio.run(run(args, Path(tmp)))
    if args.json:
        print(json.dumps(result))
    else:
        for phase in ("idle", "busy"):
            f = result[phase]
            if f["n"]:
                print(f"{phase:5s} n={f['n']:4d}  median {f['median_ms']:6.1f} ms  "
                      f"p90 {f['p90_ms']:6.1f} ms  p99 {f['p99_ms']:6.1f} ms  "
                      f"max {f['max_ms']:6.1f} ms;  UI-thread CPU per key median "
                      f"{f['ui_cpu_median_ms']:5.1f} ms, p99 {f['ui_cpu_p99_ms']:5.1f} ms")
                print("      per key (median wall / UI CPU ms): " + ", ".join(
                    f"{k} {v['median_ms']:.0f}/{v['ui_cpu_median_ms']:.0f}"
                    for k, v in f["per_key"].items()))
            else:
                print(f"{phase:5s} no samples")
        if "busy_over_idle_median" in result:
            print(f"busy/idle median {result['busy_over_idle_median']:.2f}")
        c = result["cpu_s"]
        print(f"CPU s: UI {c['ui_idle_phase']:.1f} (idle phase) + {c['ui_busy_phase']:.1f} "
              f"(busy phase), workers {c['workers']:.1f}")
        print(f"target busy median <= {MEDIAN_MS:g} ms, p99 <= {P99_MS:g} ms: "
              f"{'PASS' if result['pass'] else 'FAIL'}")
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
