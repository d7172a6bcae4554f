"""An emulated foot pedal with hidapi's interface: ``EmulatedHidApi().device()`` acts as ``hid.device()``.

Scripted presses with contact bounce, idle repeats and faults as data; ``emu://pedal?...`` opens the
real HID adapter over it. Deterministic: reports carry scripted device times.
"""
from __future__ import annotations

# URL grammar (``emu://pedal``), every option optional:
#   script=SPEC      comma-separated steps: ``press@T[:HOLD][/button]`` (T, HOLD in ms of device
#                    time; HOLD default 120; button main|left|right, default main) and faults
#                    ``unplug@T``, ``no_answer@T:MS``, ``slow@T:MS``, ``garbage@T``, ``short@T``
#   presses=N        N presses every ``every_ms`` (added to the script; default 0)
#   every_ms=INT     spacing of generated presses (default 400)
#   bounces=INT      contact bounces after each edge (default 3)
#   bounce_ms=INT    spacing of the bounces (default 2)
#   idle_ms=INT      repeat of the state while a pedal is held (default 100; 0 = none)
#   realtime=BOOL    deliver reports when the device clock reaches them (default false: at once);
#                    the realtime clock starts at the first open, so T counts from there
#   unplug_polls=INT enumerations while unplugged before it returns (default 2)
#   seed=INT         randomises bounce counts (0..bounces) when given
#   serial=TEXT, debounce_ms=INT, timeout=FLOAT: passed on (serial also names the emulated pedal)
# Faults: ``unplug`` makes the next read raise OSError('read error') like hidapi and the pedal
# vanish; ``no_answer`` gives empty reads for MS ms of device time; ``slow`` delays that report by
# MS real ms; ``garbage`` inserts a report with a wrong ID; ``short`` a truncated report.
import random
import threading
import time
from dataclasses import dataclass, field, replace

from drivers.hid_pedal import protocol as P

__all__ = ["VID", "PID", "Step", "parse_script", "press_steps", "PedalConfig", "EmulatedPedal",
           "EmulatedHidApi", "from_url", "emu_options"]

#: Placeholder IDs from the pid.codes open-source vendor (the real pedal's go in the config).
VID = 0x1209
PID = 0x7F02

STEP_KINDS = ("press", "unplug", "no_answer", "slow", "garbage", "short")


@dataclass(frozen=True)
class Step:
    """One scripted step at device time ``at_ms``: a press (``param`` = hold ms) or a fault."""

    kind: str
    at_ms: int
    param: float | None = None
    button: str = "main"

    def __post_init__(self) -> None:
        if self.kind not in STEP_KINDS:
            raise ValueError(f"unknown pedal step {self.kind!r}; use one of {', '.join(STEP_KINDS)}")
        if self.button not in P.BUTTONS:
            raise ValueError(f"unknown pedal button {self.button!r}; use one of "
                             f"{', '.join(P.BUTTONS)}")
        if self.at_ms < 0:
            raise ValueError(f"pedal step {self.kind}: time must be >= 0 ms, got {self.at_ms}")


def parse_script(text: str) -> list[Step]:
    """Parse ``kind@T[:param][/button],...``; raises ValueError naming the bad item."""
    steps = []
    for item in (t.strip() for t in (text or "").split(",")):
        if not item:
            continue
        body, slash, button = item.partition("/")
        kind, at_sign, rest = body.partition("@")
        if not at_sign:
            raise ValueError(f"pedal step {item!r}: expected kind@T[:param][/button], "
                             "e.g. press@100:150")
        at, colon, param = rest.partition(":")
        try:
            steps.append(Step(kind, int(at), float(param) if colon else None,
                              button if slash else "main"))
        except ValueError as exc:
            raise ValueError(f"pedal step {item!r}: {exc}") from None
    return sorted(steps, key=lambda s: s.at_ms)


def press_steps(n: int, every_ms: int = 400, start_ms: int = 100, hold_ms: int = 120) -> list[Step]:
    return [Step("press", start_ms + k * every_ms, hold_ms) for k in range(n)]


@dataclass
class PedalConfig:
    script: list[Step] = field(default_factory=list)
    bounces: int = 3
    bounce_ms: int = 2
    idle_ms: int = 100
    realtime: bool = False
    unplug_polls: int = 2
    seed: int | None = None
    serial: str = "EMU-PEDAL-0"
    manufacturer: str = "fpstation emulator"
    product: str = "Foot pedal (emulated)"
    vid: int = VID
    pid: int = PID
    permission_denied: bool = False


class EmulatedPedal:
    """The pedal itself: turns the script into timed raw reports and faults (shared by handles)."""

    def __init__(self, config: PedalConfig | None = None):
        self.config = config or PedalConfig()
        self.present = True
        self.generation = 0
        self.unplugs = 0
        self._absent_polls = 0
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._closed = False
        self.delivered: list[bytes] = []
        self.opened = False
        self._build()

    def _build(self) -> None:
        """The timeline of (device ms, kind, payload) from the script, in order."""
        cfg = self.config
        rng = random.Random(f"pedal-{cfg.seed}") if cfg.seed is not None else None
        raw: list[tuple[int, str, object]] = []
        holds: list[tuple[int, int, int]] = []   # (start, end, bit)
        for step in cfg.script:
            if step.kind != "press":
                raw.append((step.at_ms, step.kind, step.param))
                continue
            bit = 1 << P.BUTTONS.index(step.button)
            hold = int(step.param if step.param is not None else 120)
            holds.append((step.at_ms, step.at_ms + hold, bit))
        self._rng = rng
        raw += self._reports(holds)
        raw.sort(key=lambda r: (r[0], r[1] != "report"))
        self._timeline = raw
        self._pos = 0
        self._counter = 0
        self._device_ms = 0           # virtual device clock (non-realtime mode)
        self._boot = time.monotonic()
        self._mute_until_ms = -1
        self._slow_s = 0.0

    def _reports(self, holds) -> list[tuple[int, str, int]]:
        """Raw reports of presses ``(start, end, bit)``: each edge followed by its bounces
        (opposite level, then back), and idle repeats while held."""
        cfg = self.config
        changes: list[tuple[int, int, bool]] = []
        for start, end, bit in holds:
            for t0, level in ((start, True), (end, False)):
                changes.append((t0, bit, level))
                n = cfg.bounces if self._rng is None else self._rng.randint(0, cfg.bounces)
                for k in range(n):
                    changes.append((t0 + (2 * k + 1) * cfg.bounce_ms, bit, not level))
                    changes.append((t0 + (2 * k + 2) * cfg.bounce_ms, bit, level))
            if cfg.idle_ms > 0:
                t = start + cfg.idle_ms
                while t < end:
                    changes.append((t, bit, True))  # idle repeat: state unchanged
                    t += cfg.idle_ms
        changes.sort(key=lambda c: c[0])
        state, out = 0, []
        for t, bit, level in changes:
            state = state | bit if level else state & ~bit
            out.append((t, "report", state))
        return out

    # -- scripted events ----------------------------------------------------------------

    def press(self, button: str = "main", hold_ms: int = 120) -> int:
        """Press a pedal after everything scripted so far; returns the press's device time."""
        bit = 1 << P.BUTTONS.index(button)
        with self._lock:
            last = self._timeline[-1][0] if self._timeline else 0
            start = max(self._now_ms(), last) + max(1, self.config.bounce_ms * 4)
            self._timeline += self._reports([(start, start + int(hold_ms), bit)])
            self._wake.set()
            return start

    def unplug(self) -> None:
        with self._lock:
            if self.present:
                self.present = False
                self.unplugs += 1
                self._absent_polls = 0
            self._wake.set()

    def replug(self) -> None:
        """Plug it back in (a new generation: old handles stay dead); the script goes on."""
        with self._lock:
            if not self.present:
                self.present = True
                self.generation += 1

    def shutdown(self) -> None:
        self._closed = True
        self._wake.set()

    def poll_enumeration(self) -> bool:
        with self._lock:
            if not self.present:
                self._absent_polls += 1
                if self._absent_polls > self.config.unplug_polls:
                    self.replug()
            return self.present

    def current(self, generation: int) -> bytes:
        """GET_REPORT: the current state as an input report (the last change at or before now)."""
        with self._lock:
            if self._closed or not self.present or generation != self.generation:
                raise OSError("get input report failed")
            now = self._now_ms()
            buttons = 0
            limit = self._pos if not self.config.realtime else len(self._timeline)
            for t, kind, param in self._timeline[:limit]:
                if t > now:
                    break
                if kind == "report":
                    buttons = int(param)
            return P.encode_report(buttons, self._counter, now)

    def _now_ms(self) -> int:
        if self.config.realtime:
            return int((time.monotonic() - self._boot) * 1000)
        return self._device_ms

    def _sleep(self, seconds: float) -> None:
        if seconds > 0 and not self._closed:
            self._wake.wait(seconds)
            self._wake.clear()

    def read(self, generation: int, timeout_ms: int) -> bytes | None:
        """The next report for a handle of ``generation``; None = nothing within the timeout.

        Without ``realtime`` the device clock jumps to the next scripted report, and a muted
        pedal (``no_answer``) spends ``timeout_ms`` of device time per empty read, so scripts run
        at full speed; only a finished script waits in real time (a quiet pedal).
        """
        cfg = self.config
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            slow, data, wait_ms = 0.0, None, None
            with self._lock:
                if self._closed or not self.present or generation != self.generation:
                    raise OSError("read error")
                now = self._now_ms()
                if now < self._mute_until_ms:
                    if not cfg.realtime:
                        self._device_ms = min(self._mute_until_ms, now + max(timeout_ms, 1))
                        return None
                    wait_ms = self._mute_until_ms - now
                elif self._pos < len(self._timeline):
                    t, kind, param = self._timeline[self._pos]
                    if cfg.realtime and t > now:
                        wait_ms = t - now
                    else:
                        self._pos += 1
                        if not cfg.realtime:
                            self._device_ms = max(self._device_ms, t)
                        if kind == "unplug":
                            self.unplug()
                            raise OSError("read error")
                        if kind == "no_answer":
                            self._mute_until_ms = t + int(param if param is not None else 200)
                            continue
                        if kind == "slow":
                            self._slow_s = (param if param is not None else 50) / 1000.0
                            continue
                        if kind == "garbage":
                            data = bytes([0x7E, 0xFF, 0, 0, 0, 0, 0, 0])
                        elif kind == "short":
                            data = P.encode_report(0, self._counter, t)[:5]
                        else:
                            data = P.encode_report(int(param), self._counter, t)
                            self._counter = (self._counter + 1) & 0xFF
                        slow, self._slow_s = self._slow_s, 0.0
                        self.delivered.append(data)
            if data is not None:
                self._sleep(slow)
                return data
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._sleep(left if wait_ms is None else min(left, wait_ms / 1000.0))
            if self._closed:
                raise OSError("read error")


class EmulatedHidDevice:
    """An object with ``hid.device``'s interface, connected to an :class:`EmulatedPedal`."""

    def __init__(self, api: "EmulatedHidApi"):
        self._api = api
        self._generation: int | None = None
        self._nonblocking = False

    def _need_open(self) -> EmulatedPedal:
        if self._generation is None:
            raise ValueError("not open")
        return self._api.pedal

    def _need_present(self) -> EmulatedPedal:
        pedal = self._need_open()
        if not pedal.present or pedal.generation != self._generation:
            raise OSError("get string failed")  # hidapi: the device node is gone
        return pedal

    def open(self, vendor_id=0, product_id=0, serial_number=None):
        pedal, cfg = self._api.pedal, self._api.pedal.config
        with pedal._lock:
            if not pedal.present or (vendor_id, product_id) != (cfg.vid, cfg.pid) or \
                    (serial_number is not None and serial_number != cfg.serial):
                raise OSError("open failed")
            if cfg.permission_denied:
                raise OSError("open failed")
            if cfg.realtime and not pedal.opened:
                pedal._boot = time.monotonic()  # realtime scripts count from the first open
            pedal.opened = True
            self._generation = pedal.generation

    def open_path(self, path):
        cfg = self._api.pedal.config
        if bytes(path) != self._api.path:
            raise OSError("open failed")
        self.open(cfg.vid, cfg.pid)

    def close(self):
        self._generation = None

    def read(self, max_length, timeout_ms=0):
        pedal = self._need_open()
        if self._nonblocking:
            timeout_ms = 0
        data = pedal.read(self._generation, int(timeout_ms) if timeout_ms else 60_000)
        return [] if data is None else list(data[:max_length])

    def get_input_report(self, report_num, max_length):
        pedal = self._need_open()
        if report_num != P.REPORT_ID:
            raise OSError("get input report failed")
        return list(pedal.current(self._generation)[:max_length])

    def write(self, buff):
        self._need_open()
        return len(bytes(buff))

    def set_nonblocking(self, v):
        self._need_open()
        self._nonblocking = bool(v)
        return 0

    def get_manufacturer_string(self):
        return self._need_present().config.manufacturer

    def get_product_string(self):
        return self._need_present().config.product

    def get_serial_number_string(self):
        return self._need_present().config.serial

    def get_report_descriptor(self):
        self._need_open()
        # vendor page 0xFF00, usage 1, one 8-byte input report with ID 1
        return [0x06, 0x00, 0xFF, 0x09, 0x01, 0xA1, 0x01, 0x85, 0x01, 0x15, 0x00, 0x26, 0xFF,
                0x00, 0x75, 0x08, 0x95, 0x07, 0x09, 0x01, 0x81, 0x02, 0xC0]

    def error(self):
        return ""


class EmulatedHidApi:
    """Stands in for the ``hid`` module: ``enumerate(vid, pid)`` and ``device()``."""

    def __init__(self, pedal: EmulatedPedal | None = None):
        self.pedal = pedal or EmulatedPedal()
        self.path = b"/dev/hidraw-emulated"

    def enumerate(self, vendor_id=0, product_id=0):
        cfg = self.pedal.config
        if not self.pedal.poll_enumeration():
            return []
        if vendor_id not in (0, cfg.vid) or product_id not in (0, cfg.pid):
            return []
        return [{"path": self.path, "vendor_id": cfg.vid, "product_id": cfg.pid,
                 "serial_number": cfg.serial, "release_number": 0x0100,
                 "manufacturer_string": cfg.manufacturer, "product_string": cfg.product,
                 "usage_page": 0xFF00, "usage": 1, "interface_number": 0}]

    def device(self):
        return EmulatedHidDevice(self)


def emu_options():
    """The ``emu://pedal`` URL options (see the grammar at the top of this module)."""
    from drivers.url import Option
    return [
        Option("script", str, ""),
        Option("presses", int, 0, minimum=0),
        Option("every_ms", int, 400, minimum=1),
        Option("bounces", int, 3, minimum=0),
        Option("bounce_ms", int, 2, minimum=1),
        Option("idle_ms", int, 100, minimum=0),
        Option("realtime", bool, False),
        Option("unplug_polls", int, 2, minimum=0),
        Option("seed", int, None, minimum=0),
        Option("serial", str, "EMU-PEDAL-0"),
        Option("debounce_ms", int, 30, minimum=0),
        Option("timeout", float, 10.0, minimum=0.001),
    ]


def from_url(url="emu://pedal", **kwargs):
    """The ``emu://pedal`` factory: a :class:`~drivers.hid_pedal.adapter.HidPedal` (not opened)
    over a fresh :class:`EmulatedHidApi`, which is its ``.hidapi`` attribute; keyword arguments
    override :class:`PedalConfig` fields."""
    from drivers.errors import DeviceURLError
    from drivers.hid_pedal.adapter import HidPedal
    from drivers.url import format_url, parse_url

    parsed = parse_url(url)
    if parsed.netloc != "pedal":
        raise DeviceURLError(f"{url}: the pedal emulator is emu://pedal, not emu://{parsed.netloc}")
    opts = parsed.options(emu_options())
    try:
        script = parse_script(opts["script"]) + press_steps(opts["presses"], opts["every_ms"])
    except ValueError as exc:
        raise DeviceURLError(f"{url}: {exc}") from None
    config = PedalConfig(script=sorted(script, key=lambda s: s.at_ms), bounces=opts["bounces"],
                         bounce_ms=opts["bounce_ms"], idle_ms=opts["idle_ms"],
                         realtime=opts["realtime"], unplug_polls=opts["unplug_polls"],
                         seed=opts["seed"], serial=opts["serial"])
    unknown = sorted(k for k in kwargs if not hasattr(config, k))
    if unknown:
        raise TypeError(f"emu://pedal: unknown keyword argument(s) {', '.join(unknown)}")
    config = replace(config, **kwargs)
    api = EmulatedHidApi(EmulatedPedal(config))
    hid_url = format_url("hid", f"{config.vid:04x}:{config.pid:04x}", "",
                         {"serial": config.serial, "debounce_ms": opts["debounce_ms"]})
    pedal = HidPedal(hid_url, hidapi=api, timeout=opts["timeout"])
    pedal.hidapi = api
    return pedal
