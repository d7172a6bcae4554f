"""pyserial adapter of the structured-light scanner: ``serial:///dev/ttyUSB0?baud=921600``.

URL options: baud, timeout (default capture timeout, s), retries (whole-capture repeats after a
protocol error), response_timeout (s per request attempt), resends (per request), chunk_size,
exposure_ms, mode (fast|fine), serial (expected serial number), poll_s (status poll period).
"""
from __future__ import annotations

import logging
import threading
import time

import serial
import serial.tools.list_ports

from core.capture import DeviceIdentity, sha256_bytes
from drivers.base import DeviceInfo, RetryReason, RetryResult, Scanner3D, ScanResult
from drivers.errors import (DeviceDisconnectedError, DeviceStateError, DeviceTimeoutError,
                            DeviceUnavailableError, DeviceURLError, DriverError, ProtocolError,
                            translate_os_error)
from drivers.scanner_serial import protocol as P
from drivers.url import DeviceURL, Option

log = logging.getLogger(__name__)

ADAPTER_OPTIONS = (
    Option("baud", int, 921600, minimum=50, help="line speed (ignored by a pty)"),
    Option("timeout", float, 10.0, minimum=0.01, help="default capture timeout, s"),
    Option("retries", int, 1, minimum=0, maximum=10, help="capture repeats after bad bytes"),
    Option("response_timeout", float, 0.5, minimum=0.001, help="wait per request attempt, s"),
    Option("resends", int, 8, minimum=0, maximum=100, help="resends of one request"),
    Option("chunk_size", int, P.DEFAULT_CHUNK_SIZE, minimum=256, maximum=P.MAX_CHUNK_SIZE),
    Option("exposure_ms", float, 8.0, minimum=0.1, maximum=1000.0),
    Option("mode", str, "fine", choices=P.Config.MODES),
    Option("serial", str, None, help="expected serial number of the scanner"),
    Option("poll_s", float, 0.005, minimum=0.0, maximum=1.0, help="status poll period, s"),
)

#: pyserial read slice: reads return at least this often so that deadlines and close() apply.
READ_SLICE_S = 0.05


class SerialLink:
    """Request/response over an open pyserial port: sequence numbers, resends, stale answers.

    Each request gets a new sequence number; it is sent again (same number, so the device
    answers from its cache instead of acting twice) after ``response_timeout`` or a bad frame,
    up to ``resends`` times. Answers with another sequence number are late answers to earlier
    requests and are dropped.
    """

    def __init__(self, port: serial.Serial, *, response_timeout: float, resends: int,
                 cancelled: threading.Event, baud: int = 921600):
        self.port = port
        self.response_timeout = response_timeout
        self.baud = baud
        self.resends = resends
        self.cancelled = cancelled
        self.decoder = P.FrameDecoder()
        self.seq = 0
        self.stats = {"requests": 0, "resends": 0, "stale": 0, "bad_frames": 0}

    def wire_time(self, nbytes: int) -> float:
        """Seconds ``nbytes`` take on the line (10 bits a byte at the configured baud)."""
        return nbytes * 10.0 / self.baud

    def request(self, mtype: P.MsgType, payload: bytes, deadline: float, *,
                expect_bytes: int = 256) -> P.Frame:
        """Send a request and return its answer; ``expect_bytes`` sizes the wait for a large one.

        Each attempt waits ``response_timeout`` plus the wire time of the request and of the
        expected answer, so a chunk on a slow line is not mistaken for no answer.
        """
        self.seq = (self.seq + 1) & 0xFF
        seq = self.seq
        frame = P.encode_frame(mtype, seq, payload)
        want = P.response_type(mtype)
        self.stats["requests"] += 1
        last: DriverError | None = None
        attempts = 0
        for attempt in range(self.resends + 1):
            now = time.monotonic()
            if now >= deadline:
                break
            if attempt:
                self.stats["resends"] += 1
                self.decoder.reset()
                self.port.reset_input_buffer()
            attempts += 1
            self.port.write(frame)
            wait = self.response_timeout + self.wire_time(len(frame) + expect_bytes)
            try:
                resp = self._read(seq, min(deadline, now + wait))
            except ProtocolError as exc:
                self.stats["bad_frames"] += 1
                last = exc
                continue
            if resp is None:
                last = DeviceTimeoutError(f"no answer to {mtype.name} within "
                                          f"{self.response_timeout:g} s")
                continue
            if resp.type == P.MsgType.NAK:
                nak = P.decode_nak(resp.payload)
                if nak.code == "crc":
                    last = nak
                    continue
                raise nak
            if resp.type != want:
                last = ProtocolError(f"answer to {mtype.name} has type {resp.type.name}")
                continue
            return resp
        where = f"scanner on {self.port.port}: {mtype.name}"
        if isinstance(last, ProtocolError):
            raise ProtocolError(f"{where} failed after {attempts} attempts ({last}); check the "
                                "cable and its shielding")
        raise DeviceTimeoutError(f"{where} got no answer after {attempts} attempts "
                                 f"({self.response_timeout:g} s each); check that the scanner "
                                 "is on and connected")

    def _read(self, seq: int, deadline: float) -> P.Frame | None:
        while True:
            try:
                frame = self.decoder.next()
            except P.FrameCRCError as exc:
                if exc.seq == seq:
                    raise
                self.stats["stale"] += 1
                continue
            except ProtocolError:
                self.stats["bad_frames"] += 1
                continue  # garbage before a frame: skipped by the decoder
            if frame is not None:
                if frame.seq == seq:
                    return frame
                self.stats["stale"] += 1
                continue
            if self.cancelled.is_set():
                raise DeviceStateError(f"scanner on {self.port.port}: closed while waiting")
            if time.monotonic() >= deadline:
                return None
            data = self.port.read(self.decoder.needed())
            if data:
                self.decoder.feed(data)


class SerialScanner(Scanner3D):
    """The structured-light scanner on a serial port (a USB-serial bridge, or the emulator's pty).

    ``settings`` holds the URL options (see :data:`ADAPTER_OPTIONS`); ``timeout`` and
    ``retries`` are the base class's.
    """

    def __init__(self, path: str, *, url: str = "", settings: dict | None = None,
                 timeout: float | None = None, retries: int | None = None):
        defaults = {o.name: o.default for o in ADAPTER_OPTIONS}
        self.settings = {**defaults, **(settings or {})}
        super().__init__(url or f"serial://{path}",
                         timeout=timeout if timeout is not None else self.settings["timeout"],
                         retries=retries if retries is not None else self.settings["retries"])
        self.path = path
        if self.settings["serial"]:
            self.expected_serial = self.settings["serial"]
        self._port: serial.Serial | None = None
        self._link: SerialLink | None = None
        self._cancel = threading.Event()
        self._ident: P.Identity | None = None
        self.last_transfer: dict = {}

    # -- life cycle ----------------------------------------------------------------------

    def _candidates(self) -> list[str]:
        paths = [self.path]
        if self.expected_serial:
            try:
                paths += [p.device for p in serial.tools.list_ports.comports()
                          if p.serial_number == self.expected_serial and p.device != self.path]
            except Exception:  # listing ports is a convenience, never a failure
                log.debug("listing serial ports failed", exc_info=True)
        return paths

    def _open(self) -> None:
        self._cancel.clear()
        error: BaseException | None = None
        for path in self._candidates():
            try:
                port = serial.Serial(port=path, baudrate=self.settings["baud"],
                                     timeout=READ_SLICE_S, write_timeout=5.0, exclusive=True)
            except (serial.SerialException, OSError, ValueError) as exc:
                error = exc
                continue
            self._port = port
            break
        else:
            assert error is not None
            raise self._translate_open(error)
        self._port.reset_input_buffer()
        self._link = SerialLink(self._port, response_timeout=self.settings["response_timeout"],
                                resends=self.settings["resends"], cancelled=self._cancel,
                                baud=self.settings["baud"])
        deadline = time.monotonic() + max(2.0, 4 * self.settings["response_timeout"])
        self._ident = P.Identity.decode(self._link.request(P.MsgType.IDENTIFY, b"",
                                                           deadline).payload)
        if self._ident.protocol != P.PROTOCOL_VERSION:
            raise ProtocolError(f"scanner on {self.path} speaks protocol {self._ident.protocol}; "
                                f"this adapter speaks {P.PROTOCOL_VERSION}; update fpstation "
                                "or the scanner firmware")
        chunk = min(self.settings["chunk_size"], self._ident.max_chunk)
        cfg = P.Config(self.settings["exposure_ms"], self.settings["mode"], chunk)
        got = P.Config.decode(self._link.request(P.MsgType.CONFIGURE, cfg.encode(),
                                                 deadline).payload, "CONFIGURED")
        if got != cfg:
            raise ProtocolError(f"scanner on {self.path} configured {got}, asked for {cfg}")

    def _close(self) -> None:
        self._cancel.set()
        port, self._port, self._link = self._port, None, None
        if port is not None:
            try:
                port.cancel_read()
            except Exception:
                pass
            try:
                port.close()
            except Exception:
                log.debug("closing %s failed", self.path, exc_info=True)

    def _on_lost(self, err: DriverError) -> None:
        self._close()

    def _describe(self) -> DeviceIdentity:
        if self._ident is None:
            raise DeviceStateError(f"scanner on {self.path}: not identified yet")
        return DeviceIdentity(self.kind, self._ident.model, self._ident.serial,
                              self._ident.firmware, self.url)

    def _translate(self, exc: BaseException, *, opening: bool) -> DriverError | None:
        what = f"scanner on {self.path}"
        if isinstance(exc, serial.SerialTimeoutException):
            return DeviceTimeoutError(f"{what}: write timed out; the scanner does not take "
                                      "data (hung or flow control); power-cycle it")
        if isinstance(exc, serial.SerialException):
            if opening:
                return self._translate_open(exc)
            return DeviceDisconnectedError(f"{what}: connection lost ({exc}); check the USB "
                                           "cable; the station reconnects when it is back")
        return None

    def _translate_open(self, exc: BaseException) -> DriverError:
        if isinstance(exc, ValueError):
            return DeviceUnavailableError(f"scanner on {self.path}: bad port settings ({exc})")
        return translate_os_error(exc, f"scanner on {self.path}", opening=True,
                                  subsystem="tty")

    def _link_or_raise(self) -> SerialLink:
        if self._link is None:
            raise DeviceDisconnectedError(f"scanner on {self.path}: the port is closed")
        return self._link

    # -- calls ---------------------------------------------------------------------------

    def _ping(self, timeout: float) -> None:
        P.Status.decode(self._link_or_raise().request(
            P.MsgType.STATUS, b"", time.monotonic() + timeout).payload)

    def _capture(self, timeout: float) -> ScanResult | RetryResult:
        link = self._link_or_raise()
        t0 = time.monotonic()
        deadline = t0 + timeout
        before = dict(link.stats)
        trig = P.decode_json(link.request(P.MsgType.TRIGGER, b"", deadline).payload,
                             "TRIGGERED")
        scan_id = trig.get("scan_id")
        if not isinstance(scan_id, int) or isinstance(scan_id, bool):
            raise ProtocolError("TRIGGERED: field 'scan_id' missing or not an integer")
        while True:
            st = P.Status.decode(link.request(P.MsgType.STATUS, b"", deadline).payload)
            if st.state == "scanning" and st.scan_id == scan_id:
                if self._cancel.wait(self.settings["poll_s"]):
                    raise DeviceStateError(f"scanner on {self.path}: closed while scanning")
                continue
            if st.scan_id != scan_id or st.state == "idle":
                raise ProtocolError(f"scanner on {self.path} reports {st.state} scan "
                                    f"{st.scan_id} while scan {scan_id} was expected")
            if st.state == "error":
                raise ProtocolError(f"scanner on {self.path} failed the scan: {st.message}")
            if st.state == "retry":
                link.request(P.MsgType.RELEASE, P.encode_scan_ref(scan_id), deadline)
                try:
                    reason = RetryReason(st.reason)
                except ValueError:
                    reason = RetryReason.OTHER
                return RetryResult(reason, st.message or "scan again", self.describe(),
                                   {"scan_id": scan_id})
            break
        t1 = time.monotonic()
        parts = []
        for index in range(st.chunks):
            resp = link.request(P.MsgType.GET_CHUNK, P.encode_chunk_request(scan_id, index),
                                deadline, expect_bytes=st.chunk_size + 32)
            sid, idx, data = P.decode_chunk(resp.payload)
            expect = min(st.chunk_size, st.size - index * st.chunk_size)
            if (sid, idx) != (scan_id, index) or len(data) != expect:
                raise ProtocolError(f"CHUNK: got scan {sid} chunk {idx} of {len(data)} bytes, "
                                    f"asked for scan {scan_id} chunk {index} of {expect}")
            parts.append(data)
        data = b"".join(parts)
        digest = sha256_bytes(data)
        if digest != st.sha256:
            raise ProtocolError(f"scan {scan_id} from {self.path}: sha256 {digest} of the "
                                f"received {len(data)} bytes differs from the scanner's "
                                f"{st.sha256}")
        t2 = time.monotonic()
        link.request(P.MsgType.RELEASE, P.encode_scan_ref(scan_id), deadline)
        stats = {k: link.stats[k] - before[k] for k in link.stats}
        self.last_transfer = {"bytes": len(data), "chunks": st.chunks, "transfer_s": t2 - t1,
                              "scan_s": t1 - t0, **stats}
        meta = {"scan_id": scan_id, "points": st.points, "sha256": st.sha256,
                "chunks": st.chunks, **{k: v for k, v in st.meta.items()
                                        if isinstance(v, (str, int, float, bool))}}
        return ScanResult(data, self.describe(), meta=meta,
                          quality={"points": float(st.points)})

    # -- detection -----------------------------------------------------------------------

    @classmethod
    def detect(cls) -> list[DeviceInfo]:
        return detect()


def detect() -> list[DeviceInfo]:
    """USB serial ports on this machine (candidates: the scanner answers IDENTIFY once opened)."""
    found = []
    try:
        ports = serial.tools.list_ports.comports()
    except Exception:
        return []
    for p in ports:
        if p.vid is None:
            continue
        url = f"serial://{p.device}" + (f"?serial={p.serial_number}" if p.serial_number else "")
        found.append(DeviceInfo(url, Scanner3D.kind,
                                f"USB serial port {p.vid:04x}:{p.pid:04x} {p.description}",
                                p.serial_number))
    return found


class EmulatedSerialScanner(SerialScanner):
    """The real adapter on a :class:`ScannerEmulator`'s pty; owns the emulator's life."""

    def __init__(self, emulator, *, url: str = "", settings: dict | None = None, **kwargs):
        self.emulator = emulator
        super().__init__("<emulator>", url=url or "emu://scanner", settings=settings, **kwargs)

    def open(self):
        self.emulator.start()
        self.path = self.emulator.port
        return super().open()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.emulator.stop()


def from_url(url: DeviceURL, **kwargs) -> SerialScanner:
    """``serial:///dev/ttyUSB0?baud=921600&...`` (see :data:`ADAPTER_OPTIONS`)."""
    settings = url.options(ADAPTER_OPTIONS)
    path = url.location
    if not path:
        raise DeviceURLError(f"{url.raw}: no port path; write serial:///dev/ttyUSB0")
    return SerialScanner(path, url=url.raw, settings=settings, **kwargs)
