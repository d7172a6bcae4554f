"""Emulator of the serial structured-light scanner: phantom scans served over a pseudo-terminal.

URL (through the registry, the real pyserial adapter on the emulator's tty)::

    emu://scanner?seed=3&faults=crc@4,unplug@9:0.3&random_faults=50&fault_span=400
                 &spacing_mm=0.2&kind=index&scan_s=0.02&slow_s=0.5&down_s=0.3
                 &response_timeout=0.2&resends=10&chunk_size=65536&timeout=10&retries=0
                 &serial=SL-123   (the emulator reports this serial; the adapter expects it)

Faults are data: ``kind@N[:param]``, N counting the requests the emulator receives (1-based):
``no-answer`` (drop the response), ``slow`` (answer after ``param`` or ``slow_s`` seconds),
``corrupt`` (flip one payload byte), ``bad-crc`` (wrong payload CRC), ``garbage`` (``param`` or 64
random bytes before the response), ``truncate`` (send only the first ``param`` fraction, default
0.5, of the response), ``unplug`` (close the pty; replug after ``param`` or ``down_s`` seconds)
and ``retry`` (N counts scans: the N-th scan ends as an operator retry). Deterministic by seed.
"""
from __future__ import annotations

import functools
import logging
import os
import random
import select
import tempfile
import threading
import time
import tty
from pathlib import Path
from typing import Sequence

from core.capture import sha256_bytes
from drivers.errors import DeviceURLError
from drivers.faults import ScriptedFault
from drivers.scanner_serial import protocol as P
from drivers.url import DeviceURL, Option

log = logging.getLogger(__name__)

FAULT_KINDS = ("no-answer", "slow", "corrupt", "bad-crc", "garbage", "truncate", "unplug",
               "retry")
#: Faults drawn by :func:`random_faults` (``retry`` is an operator outcome, not a fault).
RANDOM_KINDS = ("no-answer", "slow", "corrupt", "bad-crc", "garbage", "truncate", "unplug")

EMU_MODEL = "SL-EMU structured-light scanner"
EMU_FIRMWARE = "1.4.0-emu"


class Fault(ScriptedFault):
    """One scripted fault: what happens at the ``at``-th request (``retry``: the ``at``-th scan)."""

    KINDS = FAULT_KINDS
    FIRST = 1
    UNIT = "request"


def parse_faults(text: str) -> tuple[Fault, ...]:
    """``"crc@3,slow@5:0.4"`` -> faults (``crc`` is accepted for ``bad-crc``)."""
    faults = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        kind, at_sign, rest = item.partition("@")
        if not at_sign:
            raise ValueError(f"fault {item!r} must be kind@N or kind@N:param")
        at, colon, param = rest.partition(":")
        kind = {"crc": "bad-crc", "noanswer": "no-answer", "no_answer": "no-answer",
                "bad_crc": "bad-crc"}.get(kind, kind)
        try:
            faults.append(Fault(kind, int(at), float(param) if colon else None))
        except ValueError as exc:
            raise ValueError(f"fault {item!r}: {exc}") from None
    return tuple(faults)


def random_faults(n: int, seed: int, span: int, *, kinds: Sequence[str] = RANDOM_KINDS,
                  first: int = 2) -> tuple[Fault, ...]:
    """``n`` faults at distinct random requests in ``first..span`` (deterministic by seed)."""
    if n > span - first + 1:
        raise ValueError(f"cannot place {n} faults on requests {first}..{span}")
    rng = random.Random(seed * 7919 + 17)
    where = sorted(rng.sample(range(first, span + 1), n))
    return tuple(Fault(rng.choice(list(kinds)), at) for at in where)


@functools.lru_cache(maxsize=8)
def phantom_scans(seed: int, kind: str = "index", spacing_mm: float = 0.1) -> tuple[bytes, ...]:
    """The two phantom scans (left, right) of a seed, as PLY bytes (cached per process)."""
    from core.io.pointcloud_io import ply_bytes
    from core.phantom.scan import simulate_scan
    from core.phantom.simulate import phantom_surface

    surface, rngs = phantom_surface(seed, kind)
    return tuple(ply_bytes(simulate_scan(surface, rngs[name], name=name,
                                         spacing_mm=spacing_mm).cloud)
                 for name in ("scan-left", "scan-right"))


def _ply_points(data: bytes) -> int:
    head = data[:4096].split(b"end_header", 1)[0]
    for line in head.splitlines():
        parts = line.split()
        if parts[:2] == [b"element", b"vertex"] and len(parts) == 3 and parts[2].isdigit():
            return int(parts[2])
    return 0


class ScannerEmulator:
    """A scanner on a pseudo-terminal: ``port`` is a stable path (a symlink to the pty slave).

    Parameters
    ----------
    seed : int
        Identity (serial ``EMU-SL-<seed>``), phantom scans and random choices derive from it.
    scans : sequence of bytes, optional
        PLY payloads served in turn (default: the seed's two phantom scans).
    faults : sequence of Fault
        Scripted faults (see the module docstring).
    scan_s, slow_s, down_s : float
        Time from trigger to ready; delay of a ``slow`` answer; time unplugged.
    link_dir : path, optional
        Folder for the ``ttySLEMU`` symlink (default: a new temporary folder, removed by
        :meth:`stop`).
    """

    def __init__(self, *, seed: int = 0, scans: Sequence[bytes] | None = None,
                 faults: Sequence[Fault] = (), kind: str = "index", spacing_mm: float = 0.1,
                 scan_s: float = 0.02, slow_s: float = 0.5, down_s: float = 0.3,
                 link_dir: str | os.PathLike | None = None, serial: str | None = None,
                 poll_s: float = 0.02):
        self.seed = int(seed)
        self._scans = tuple(scans) if scans is not None else None
        self._scan_args = (self.seed, kind, float(spacing_mm))
        self.faults = tuple(faults)
        self._by_request = {f.at: f for f in self.faults if f.kind != "retry"}
        self._retry_scans = {f.at for f in self.faults if f.kind == "retry"}
        self.scan_s, self.slow_s, self.down_s, self.poll_s = scan_s, slow_s, down_s, poll_s
        self.identity = P.Identity(EMU_MODEL, serial or f"EMU-SL-{self.seed:04d}", EMU_FIRMWARE)
        self.config = P.Config()
        self._own_dir = link_dir is None
        self._dir = Path(link_dir) if link_dir is not None else None
        self._rng = random.Random(self.seed)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._replugged = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._unplug_until: float | None = None
        # device state
        self._next_scan_id = 1
        self._turn = 1                        # scan id that serves scans()[0]
        self._scan: dict | None = None
        self._last: tuple[int, bytes, bytes] | None = None   # (seq, request frame, response)
        # what happened (tests read these)
        self.requests = 0
        self.fired: list[Fault] = []
        self.served: dict[int, str] = {}          # scan id -> sha256 of the PLY served
        self.unplugs = 0
        self._sha_cache: dict[int, tuple[bytes, str]] = {}

    # -- life cycle ----------------------------------------------------------------------

    @property
    def port(self) -> str:
        if self._dir is None:
            raise RuntimeError("the emulator is not started")
        return str(self._dir / "ttySLEMU")

    def scans(self) -> tuple[bytes, ...]:
        if self._scans is None:
            self._scans = phantom_scans(*self._scan_args)
        return self._scans

    def load_scans(self, scans: Sequence[bytes]) -> None:
        """Serve these PLY payloads from the next scan on, in turn from the first (another
        finger in the cradle); a scan in progress keeps its payload."""
        if not scans:
            raise ValueError("load_scans needs at least one PLY payload")
        with self._lock:
            self._scans = tuple(bytes(s) for s in scans)
            self._turn = self._next_scan_id

    def start(self) -> "ScannerEmulator":
        if self._thread is not None:
            return self
        self.scans()  # simulate before the first request (not while the host waits)
        if self._dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="fpstation-slemu-"))
        self._plug()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"scanner-emulator-{self.seed}")
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, close the pty, join the thread, remove the symlink (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._unplug_fds()
        if self._own_dir and self._dir is not None:
            try:
                os.rmdir(self._dir)
            except OSError:
                pass
            self._dir = None

    def __enter__(self) -> "ScannerEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def unplug(self, down_s: float | None = None, *, serial: str | None = None) -> None:
        """Pull the plug now: the pty is closed; it comes back after ``down_s`` seconds.

        ``serial`` makes another device come back on the same port (a swapped scanner).
        """
        with self._lock:
            if serial is not None:
                self.identity = P.Identity(self.identity.model, serial, self.identity.firmware)
            self._replugged.clear()    # before the host can notice the loss
            self._unplug_fds()
            self._scan = None          # power lost: the device forgets the scan in memory
            self._last = None
            self.unplugs += 1
            self._unplug_until = time.monotonic() + (self.down_s if down_s is None else down_s)

    def wait_replugged(self, timeout: float) -> bool:
        return self._replugged.wait(timeout)

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        link = Path(self.port)
        tmp = link.with_name(link.name + ".new")
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, link)
        self._master, self._slave = master, slave
        self._unplug_until = None
        self._decoder = P.FrameDecoder()
        self._replugged.set()

    def _unplug_fds(self) -> None:
        if self._dir is not None:
            try:
                os.unlink(self.port)
            except FileNotFoundError:
                pass
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    # -- serving -------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
                until = self._unplug_until
            if master is None:
                if until is not None and time.monotonic() >= until:
                    with self._lock:
                        self._plug()
                    continue
                self._stop.wait(self.poll_s)
                continue
            try:
                ready, _, _ = select.select([master], [], [], self.poll_s)
                if not ready:
                    continue
                data = os.read(master, 1 << 16)
            except (OSError, ValueError):
                # EIO: no process holds the slave open (the host closed it); wait for it.
                self._stop.wait(self.poll_s)
                continue
            if not data:
                continue
            self._decoder.feed(data)
            while True:
                try:
                    frame = self._decoder.next()
                except P.FrameCRCError as exc:
                    self.requests += 1
                    self._respond(master, exc.seq, P.MsgType.NAK,
                                  P.encode_nak("crc", "request failed its CRC; resend it"),
                                  None)
                    continue
                except P.ProtocolError:
                    continue  # garbage on the line: ignore, the host resends
                if frame is None:
                    break
                self.requests += 1
                self._handle(master, frame)
                with self._lock:
                    if self._master is None:
                        break

    def _handle(self, master: int, frame: P.Frame) -> None:
        fault = self._by_request.get(self.requests)
        raw = P.encode_frame(frame.type, frame.seq, frame.payload)
        if self._last is not None and self._last[0] == frame.seq and self._last[1] == raw:
            response = self._last[2]      # a resend: answer it again, do not act twice
        else:
            try:
                rtype, payload = self._execute(frame)
            except P.NakError as exc:
                rtype, payload = P.MsgType.NAK, P.encode_nak(exc.code, str(exc))
            except P.ProtocolError as exc:
                rtype, payload = P.MsgType.NAK, P.encode_nak("bad-request", str(exc))
            response = P.encode_frame(rtype, frame.seq, payload)
            self._last = (frame.seq, raw, response)
        self._send(master, response, fault)

    def _respond(self, master: int, seq: int, rtype: P.MsgType, payload: bytes,
                 fault: Fault | None) -> None:
        self._send(master, P.encode_frame(rtype, seq, payload), fault)

    def _send(self, master: int, data: bytes, fault: Fault | None) -> None:
        if fault is not None:
            self.fired.append(fault)
            kind = fault.kind
            if kind == "no-answer":
                return
            if kind == "unplug":
                self.unplug(fault.param)
                return
            if kind == "slow":
                if self._stop.wait(self.slow_s if fault.param is None else fault.param):
                    return
            elif kind == "corrupt" and len(data) > P.HEADER_SIZE + P.TRAILER_SIZE:
                buf = bytearray(data)
                i = self._rng.randrange(P.HEADER_SIZE, len(buf) - P.TRAILER_SIZE)
                buf[i] ^= 1 << self._rng.randrange(8)
                data = bytes(buf)
            elif kind == "corrupt" or kind == "bad-crc":
                buf = bytearray(data)
                buf[-1] ^= 0xFF
                data = bytes(buf)
            elif kind == "garbage":
                n = int(fault.param or 64)
                data = bytes(self._rng.randrange(256) for _ in range(n)) + data
            elif kind == "truncate":
                keep = 0.5 if fault.param is None else fault.param
                data = data[:max(1, int(len(data) * keep))]
        self._write_all(master, data)

    def _write_all(self, master: int, data: bytes) -> None:
        view = memoryview(data)
        while view and not self._stop.is_set():
            with self._lock:
                if self._master != master:
                    return  # unplugged meanwhile
            try:
                _, writable, _ = select.select([], [master], [], self.poll_s)
                if not writable:
                    continue
                n = os.write(master, view)
            except BlockingIOError:
                continue
            except (OSError, ValueError):
                return
            view = view[n:]

    # -- the device's behaviour -----------------------------------------------------------

    def _execute(self, frame: P.Frame) -> tuple[P.MsgType, bytes]:
        t = frame.type
        if t == P.MsgType.IDENTIFY:
            return P.MsgType.IDENTITY, self.identity.encode()
        if t == P.MsgType.CONFIGURE:
            self.config = P.Config.decode(frame.payload)
            return P.MsgType.CONFIGURED, self.config.encode()
        if t == P.MsgType.TRIGGER:
            if self._scan is not None and self._scan["state"] == "scanning" and \
                    time.monotonic() < self._scan["ready_at"]:
                raise P.NakError("busy", "a scan is in progress")
            scan_id = self._next_scan_id
            self._next_scan_id += 1
            scans = self.scans()
            data = scans[(scan_id - self._turn) % len(scans)]
            self._scan = {"id": scan_id, "state": "scanning", "data": data,
                          "sha256": self._sha(data), "points": _ply_points(data),
                          "ready_at": time.monotonic() + self.scan_s,
                          "retry": scan_id in self._retry_scans,
                          "chunk_size": self.config.chunk_size}
            return P.MsgType.TRIGGERED, P.encode_json({"scan_id": scan_id,
                                                      "eta_ms": int(self.scan_s * 1000)})
        if t == P.MsgType.STATUS:
            return P.MsgType.STATE, self._status().encode()
        if t == P.MsgType.GET_CHUNK:
            scan_id, index = P.decode_chunk_request(frame.payload)
            scan = self._ready_scan(scan_id)
            cs = scan["chunk_size"]
            n = -(-len(scan["data"]) // cs)
            if not 0 <= index < n:
                raise P.NakError("bad-chunk", f"chunk {index} out of 0..{n - 1}")
            self.served[scan_id] = scan["sha256"]
            return P.MsgType.CHUNK, P.encode_chunk(scan_id, index,
                                                   scan["data"][index * cs:(index + 1) * cs])
        if t == P.MsgType.RELEASE:
            scan_id = P.decode_scan_ref(frame.payload, "RELEASE")
            if self._scan is not None and self._scan["id"] == scan_id:
                self._scan = None
            return P.MsgType.RELEASED, P.encode_scan_ref(scan_id)
        raise P.NakError("bad-request", f"{t.name} is not a request")

    def _sha(self, data: bytes) -> str:
        """sha256 of a served payload, computed once per payload (scans repeat)."""
        key = id(data)
        cached = self._sha_cache.get(key)
        if cached is None or cached[0] is not data:
            cached = self._sha_cache[key] = (data, sha256_bytes(data))
        return cached[1]

    def _ready_scan(self, scan_id: int) -> dict:
        self._status()
        if self._scan is None or self._scan["id"] != scan_id:
            raise P.NakError("unknown-scan", f"no scan {scan_id} held")
        if self._scan["state"] != "ready":
            raise P.NakError("not-ready", f"scan {scan_id} is {self._scan['state']}")
        return self._scan

    def _status(self) -> P.Status:
        scan = self._scan
        if scan is None:
            return P.Status("idle")
        if scan["state"] == "scanning" and time.monotonic() >= scan["ready_at"]:
            scan["state"] = "retry" if scan["retry"] else "ready"
        if scan["state"] == "retry":
            return P.Status("retry", scan_id=scan["id"], reason="off-centre",
                            message="finger off centre: move it to the middle of the light "
                                    "field and scan again")
        if scan["state"] == "scanning":
            return P.Status("scanning", scan_id=scan["id"])
        data, cs = scan["data"], scan["chunk_size"]
        return P.Status("ready", scan_id=scan["id"], size=len(data), chunk_size=cs,
                        chunks=-(-len(data) // cs), sha256=scan["sha256"],
                        points=scan["points"],
                        meta={"exposure_ms": self.config.exposure_ms, "mode": self.config.mode})


# ------------------------------------------------------------------------------ emu://scanner

EMU_OPTIONS = (
    Option("seed", int, 0, minimum=0, help="identity, phantom scans and faults derive from it"),
    Option("kind", str, "index", choices=("thumb", "index", "middle", "ring", "little")),
    Option("spacing_mm", float, 0.1, minimum=0.02, maximum=1.0, help="phantom scan pitch"),
    Option("faults", str, "", help="scripted faults kind@N[:param],..."),
    Option("random_faults", int, 0, minimum=0, help="add this many random faults"),
    Option("fault_span", int, 400, minimum=2, help="random faults fall on requests 2..span"),
    Option("scan_s", float, 0.02, minimum=0.0, help="trigger to ready, seconds"),
    Option("slow_s", float, 0.5, minimum=0.0, help="delay of a slow answer, seconds"),
    Option("down_s", float, 0.3, minimum=0.0, help="time unplugged, seconds"),
)


def from_url(url: DeviceURL, **kwargs):
    """``emu://scanner?...``: the real serial adapter on a new emulator's pty."""
    from drivers.scanner_serial.adapter import ADAPTER_OPTIONS, EmulatedSerialScanner

    own = {o.name for o in EMU_OPTIONS}
    adapter_opts = list(ADAPTER_OPTIONS)
    values = url.options(list(EMU_OPTIONS) + adapter_opts)
    try:
        faults = parse_faults(values["faults"])
        if values["random_faults"]:
            faults += random_faults(values["random_faults"], values["seed"], values["fault_span"])
    except ValueError as exc:
        raise DeviceURLError(f"{url.raw}: option faults: {exc}") from None
    emulator = ScannerEmulator(seed=values["seed"], kind=values["kind"],
                               spacing_mm=values["spacing_mm"], faults=faults,
                               scan_s=values["scan_s"], slow_s=values["slow_s"],
                               down_s=values["down_s"], serial=values["serial"])
    settings = {k: v for k, v in values.items() if k not in own}
    return EmulatedSerialScanner(emulator, url=url.raw, settings=settings, **kwargs)
