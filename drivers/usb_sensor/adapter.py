"""The FTIR contact sensor over USB (``usb://VID:PID?serial=...``): a ContactSensor backend on pyusb.

Finds the sensor by VID/PID/serial, claims its interface, speaks the vendor requests and reassembles
bulk-in frames; pyusb's USBError becomes the drivers error tree here.
"""
from __future__ import annotations

# URL grammar: usb://VID:PID[?options]   (VID, PID: 4 hex digits each)
#   serial=TEXT       the sensor's serial number (needed when several are plugged in)
#   exposure_us=INT   exposure set at open (default 2000; 50..100000)
#   transfer_ms=INT   timeout of one bulk-in transfer (default 200); a longer call loops
#   control_ms=INT    timeout of one vendor control request (default 1000)
#   interface=INT     interface number (default 0)
#   timeout=FLOAT     default call timeout, seconds (default 10)
#   max_dropped=INT   a sequence that lost more frames returns a RetryResult (default: never)
# The transport seam is pyusb's backend: ``UsbContactSensor(url, backend=...)`` passes it to
# ``usb.core.find(backend=...)`` (the emulator is one); without it libusb is used (the
# libusb-package wheel's copy first).
import array
import errno
import logging
import threading
from collections import deque

import numpy as np
import usb.core
import usb.util

from core.capture import DeviceIdentity, utc_now
from drivers.base import (ContactFrame, ContactSensor, DeviceInfo, RetryReason, RetryResult,
                          SequenceResult)
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceStateError,
                            DeviceTimeoutError, DeviceUnavailableError, DriverError, ProtocolError,
                            translate_os_error, udev_hint)
from drivers.url import DeviceURL, Option, format_url, parse_url
from drivers.usb_sensor import protocol as P

__all__ = ["UsbContactSensor", "OPTIONS", "from_url", "detect", "KNOWN_IDS"]

log = logging.getLogger(__name__)

#: (VID, PID) pairs ``detect()`` looks for (the emulator's placeholder IDs until the real ones).
KNOWN_IDS = ((0x1209, 0x7F01),)

OPTIONS = (
    Option("serial", str, None, help="serial number of the sensor"),
    Option("exposure_us", int, 2000, minimum=P.EXPOSURE_MIN_US, maximum=P.EXPOSURE_MAX_US),
    Option("transfer_ms", int, 200, minimum=1, maximum=60_000),
    Option("control_ms", int, 1000, minimum=1, maximum=60_000),
    Option("interface", int, 0, minimum=0, maximum=255),
    Option("timeout", float, 10.0, minimum=0.001),
    Option("max_dropped", int, -1, minimum=-1),
)

_VENDOR_IN = usb.util.CTRL_IN | usb.util.CTRL_TYPE_VENDOR | usb.util.CTRL_RECIPIENT_DEVICE
_VENDOR_OUT = usb.util.CTRL_OUT | usb.util.CTRL_TYPE_VENDOR | usb.util.CTRL_RECIPIENT_DEVICE


def _default_backend():
    try:
        import libusb_package
        backend = libusb_package.get_libusb1_backend()
        if backend is not None:
            return backend
    except ImportError:
        pass
    import usb.backend.libusb1
    return usb.backend.libusb1.get_backend()


class UsbContactSensor(ContactSensor):
    """The FTIR sensor over pyusb (see the URL grammar at the top of this module).

    Parameters
    ----------
    url : str or DeviceURL
        ``usb://VID:PID?serial=...``.
    backend : pyusb backend, optional
        Passed to ``usb.core.find``; default libusb 1.0.
    timeout : float, optional
        Default call timeout in seconds (overrides the URL's ``timeout``).
    """

    def __init__(self, url: str | DeviceURL, *, backend=None, timeout: float | None = None,
                 retries: int = 0):
        parsed = parse_url(url)
        opts = parsed.options(OPTIONS)
        super().__init__(parsed.raw, timeout=timeout or opts["timeout"], retries=retries)
        self.vid, self.pid = parsed.vid_pid()
        self.serial = opts["serial"]
        self.exposure_us = opts["exposure_us"]
        self.transfer_ms = opts["transfer_ms"]
        self.control_ms = opts["control_ms"]
        self.interface = opts["interface"]
        self.max_dropped = opts["max_dropped"]
        self._backend = backend
        self._dev = None
        self._ep_in = 0x81
        self._ident: P.Identity | None = None
        self._serial_read: str | None = None
        self._reasm = P.Reassembler()
        self._frames: deque = deque()
        self._streaming = False
        self._buf: array.array | None = None
        self._events = {"dropped": 0, "corrupt": 0, "garbage_bytes": 0, "restarts": 0}
        # close() may come from another thread while a call waits in a transfer: it sets
        # _stop and takes _io, which a transfer holds for at most transfer_ms, so the handle
        # is never released under a running libusb transfer.
        self._io = threading.RLock()
        self._stop_flag = False

    @property
    def _what(self) -> str:
        serial = f" serial {self.serial}" if self.serial else ""
        return f"FTIR sensor usb://{self.vid:04x}:{self.pid:04x}{serial}"

    # -- error translation --------------------------------------------------------------

    def _translate(self, exc: BaseException, *, opening: bool) -> DriverError | None:
        if isinstance(exc, usb.core.NoBackendError):
            return DeviceUnavailableError(f"{self._what}: no libusb backend is installed; "
                                          "install libusb-1.0 (or the libusb-package wheel)")
        if isinstance(exc, usb.core.USBTimeoutError):
            return DeviceTimeoutError(f"{self._what}: the sensor did not answer in time; check "
                                      "that it is connected, then try again")
        if isinstance(exc, usb.core.USBError):
            code = exc.errno
            if code == errno.EPIPE:
                return ProtocolError(f"{self._what}: the sensor refused a request (STALL); "
                                     "unplug and replug it if this repeats")
            if code == errno.EOVERFLOW:
                return ProtocolError(f"{self._what}: the sensor sent more than a frame in one "
                                     "transfer; check its firmware version")
            if code in (errno.ENODEV, errno.ENOENT, errno.EIO, errno.ESHUTDOWN, None) \
                    and not opening:
                return DeviceDisconnectedError(f"{self._what}: the sensor was disconnected "
                                               f"({exc.strerror or exc}); plug it back in, the "
                                               "station reconnects on its own")
            return translate_os_error(exc, self._what, opening=opening, subsystem="usb",
                                      vid=self.vid, pid=self.pid)
        return None

    # -- life cycle ---------------------------------------------------------------------

    def _find(self):
        backend = self._backend if self._backend is not None else _default_backend()
        if backend is None:
            raise usb.core.NoBackendError("No backend available")
        found = list(usb.core.find(find_all=True, idVendor=self.vid, idProduct=self.pid,
                                   backend=backend))
        if not found:
            raise DeviceUnavailableError(f"{self._what}: not found on the USB bus; check that "
                                         "it is plugged in (lsusb should list "
                                         f"{self.vid:04x}:{self.pid:04x})")
        serials = []
        for dev in found:
            try:
                serial = dev.serial_number
            except ValueError:  # pyusb: no langid, i.e. the string descriptors are unreadable
                raise DevicePermissionError(
                    f"{self._what}: the sensor is present but its serial number cannot be read "
                    "(no permission); " + udev_hint("usb", self.vid, self.pid)) from None
            serials.append(serial)
            if self.serial is None or serial == self.serial:
                return dev, serial
        raise DeviceUnavailableError(f"{self._what}: no sensor with serial {self.serial!r} "
                                     f"(found {', '.join(map(repr, serials))}); fix the URL's "
                                     "serial= option")

    def _open(self) -> None:
        self._stop_flag = False
        self._dev = None
        dev, serial = self._find()
        self._dev = dev
        self._serial_read = serial
        try:
            if dev.is_kernel_driver_active(self.interface):
                dev.detach_kernel_driver(self.interface)
        except (NotImplementedError, usb.core.USBError):
            pass
        dev.set_configuration()
        usb.util.claim_interface(dev, self.interface)
        cfg = dev.get_active_configuration()
        intf = cfg[(self.interface, 0)]
        ep = usb.util.find_descriptor(
            intf, custom_match=lambda e: usb.util.endpoint_direction(e.bEndpointAddress)
            == usb.util.ENDPOINT_IN and usb.util.endpoint_type(e.bmAttributes)
            == usb.util.ENDPOINT_TYPE_BULK)
        if ep is None:
            raise ProtocolError(f"{self._what}: interface {self.interface} has no bulk-in "
                                "endpoint; is this the FTIR sensor?")
        self._ep_in = ep.bEndpointAddress
        self._ident = P.decode_identity(self._ctrl_in(P.REQ_IDENTIFY, P.IDENTIFY_STRUCT.size))
        self._ctrl_out(P.REQ_STOP)  # a previous session may have left it streaming
        self._ctrl_out(P.REQ_SET_EXPOSURE, P.encode_exposure(self.exposure_us))
        got = P.decode_exposure(self._ctrl_in(P.REQ_GET_EXPOSURE, 4))
        if got != self.exposure_us:
            raise ProtocolError(f"{self._what}: exposure set to {self.exposure_us} us but the "
                                f"sensor reports {got} us")
        self._reasm = P.Reassembler(expected_size=(self._ident.width, self._ident.height))
        self._frames.clear()
        self._streaming = False
        # room for two frames: a transfer with garbage before its frame must not overflow
        size = 2 * (P.HEADER_SIZE + self._ident.width * self._ident.height)
        self._buf = array.array("B", bytes(-(-size // 512) * 512))

    def _close(self) -> None:
        self._stop_flag = True
        with self._io:
            self._release()

    def _release(self) -> None:
        dev, self._dev = self._dev, None
        self._frames.clear()
        if dev is None:
            return
        if self._streaming:
            try:
                dev.ctrl_transfer(_VENDOR_OUT, P.REQ_STOP, 0, 0, None, 200)
            except (usb.core.USBError, ValueError):
                pass
        self._streaming = False
        try:
            usb.util.release_interface(dev, self.interface)
        except (usb.core.USBError, ValueError):
            pass
        usb.util.dispose_resources(dev)

    def _on_lost(self, err: DriverError) -> None:
        dev, self._dev = self._dev, None
        self._streaming = False
        self._frames.clear()
        if dev is not None:
            try:
                usb.util.dispose_resources(dev)
            except Exception:  # the device is gone; nothing more to release
                log.debug("disposing a lost sensor failed", exc_info=True)

    def _describe(self) -> DeviceIdentity:
        ident = self._ident
        return DeviceIdentity(self.kind, ident.model if ident else "unknown",
                              self._serial_read or self.serial or "unknown",
                              ident.firmware if ident else "unknown", self.url)

    # -- transfers ----------------------------------------------------------------------

    def _ctrl(self, rtype: int, request: int, data_or_length, ms: int | None = None):
        """A vendor request. Every request of this protocol is idempotent, so a STALLed one is
        sent once more (a stall clears at the next SETUP packet)."""
        ms = self.control_ms if ms is None else ms
        try:
            return self._dev.ctrl_transfer(rtype, request, 0, 0, data_or_length, ms)
        except usb.core.USBError as exc:
            if exc.errno != errno.EPIPE:
                raise
            log.info("%s: request %#x stalled; repeating it once", self._what, request)
            return self._dev.ctrl_transfer(rtype, request, 0, 0, data_or_length, ms)

    def _ctrl_out(self, request: int, data: bytes | None = None, ms: int | None = None) -> None:
        self._ctrl(_VENDOR_OUT, request, data, ms)

    def _ctrl_in(self, request: int, length: int) -> bytes:
        return bytes(self._ctrl(_VENDOR_IN, request, length))

    def _start(self) -> None:
        if not self._streaming:
            self._reasm.reset()
            self._frames.clear()
            self._ctrl_out(P.REQ_START)
            self._streaming = True

    def stop_streaming(self) -> None:
        """Stop the live stream started by :meth:`read_frame` (best effort: a sensor that is
        gone or refuses is stopped at the next open)."""
        with self._call_lock:
            if self._streaming and self._dev is not None:
                self._streaming = False
                try:
                    self._ctrl_out(P.REQ_STOP)
                except usb.core.USBError as exc:
                    log.info("%s: stopping the stream failed: %s", self._what, exc)

    def _stop(self, ms: int | None = None) -> None:
        if self._streaming:
            self._streaming = False
            self._ctrl_out(P.REQ_STOP, ms=ms)

    def _next_frame(self, deadline: float, clock) -> P.Frame:
        """The next intact frame; bulk-in transfers until one completes or the deadline passes."""
        while not self._frames:
            remaining = deadline - clock()
            if remaining <= 0:
                raise DeviceTimeoutError(f"{self._what}: no complete frame within the timeout; "
                                         "check the sensor and try again")
            ms = max(1, min(self.transfer_ms, int(remaining * 1000)))
            with self._io:
                if self._stop_flag or self._dev is None:
                    raise DeviceStateError(f"{self._what}: closed while waiting for a frame")
                try:
                    n = self._dev.read(self._ep_in, self._buf, ms)
                except usb.core.USBTimeoutError:
                    continue
            for event in self._reasm.feed(memoryview(self._buf)[:n]):
                if isinstance(event, P.Frame):
                    self._frames.append(event)
                elif isinstance(event, P.DroppedFrames):
                    self._events["dropped"] += event.count
                elif isinstance(event, P.CorruptFrame):
                    self._events["corrupt"] += 1
                    log.info("%s: frame %d discarded: %s", self._what, event.sequence, event.reason)
                elif isinstance(event, P.Garbage):
                    self._events["garbage_bytes"] += event.size
                elif isinstance(event, P.SequenceRestart):
                    self._events["restarts"] += 1
        return self._frames.popleft()

    def _contact_frame(self, frame: P.Frame, index: int) -> ContactFrame:
        h = frame.header
        image = np.frombuffer(frame.payload, np.uint8).reshape(h.height, h.width)
        return ContactFrame(index=index, image=image, ppi=float(self._ident.ppi),
                            timestamp=utc_now(),
                            header={"sequence": h.sequence, "timestamp_us": h.timestamp_us,
                                    "payload_crc": h.payload_crc, "exposure_us": self.exposure_us,
                                    "width": h.width, "height": h.height})

    def _ping(self, timeout: float) -> None:
        """GET_STATUS: a cheap request that fails with ENODEV when the sensor is gone."""
        ms = max(1, min(self.control_ms, int(timeout * 1000)))
        with self._io:
            if self._stop_flag or self._dev is None:
                raise DeviceStateError(f"{self._what}: closed")
            status = bytes(self._dev.ctrl_transfer(_VENDOR_IN, P.REQ_GET_STATUS, 0, 0, 4, ms))
        if len(status) != 4:
            raise ProtocolError(f"{self._what}: GET_STATUS answered {len(status)} bytes, "
                                "expected 4")

    def _read_frame(self, timeout: float) -> ContactFrame | RetryResult:
        import time
        self._start()
        frame = self._next_frame(time.monotonic() + timeout, time.monotonic)
        return self._contact_frame(frame, frame.sequence)

    def _capture_sequence(self, n_frames: int, timeout: float) -> SequenceResult | RetryResult:
        import time
        deadline = time.monotonic() + timeout
        before = dict(self._events)
        self._stop()
        self._start()
        frames: list[ContactFrame] = []
        try:
            while len(frames) < n_frames:
                frame = self._next_frame(deadline, time.monotonic)
                frames.append(self._contact_frame(frame, len(frames)))
        except BaseException:
            # the error in flight is what counts; the stream is stopped at the next open anyway
            if self._dev is not None and not self._stop_flag:
                try:
                    # short: after a timeout the sensor may still be mute
                    self._stop(ms=min(200, self.control_ms))
                except usb.core.USBError as exc:
                    log.info("%s: stopping the stream failed: %s", self._what, exc)
            raise
        try:
            self._stop()
        except usb.core.USBError as exc:
            if exc.errno in (errno.ENODEV, errno.ENOENT):
                raise  # gone: the frames are here, but the caller must know the sensor is lost
            log.info("%s: stopping the stream failed: %s", self._what, exc)
        meta = {k: self._events[k] - before[k] for k in self._events}
        meta["sequences"] = [f.header["sequence"] for f in frames]
        ident = self.describe()
        if 0 <= self.max_dropped < meta["dropped"]:
            return RetryResult(RetryReason.POOR_QUALITY,
                               f"{meta['dropped']} frames were lost during the roll; roll the "
                               "finger again", ident, meta)
        return SequenceResult(tuple(frames), ident, meta=meta)

    @property
    def stats(self) -> dict:
        """Counts since the device was built: dropped, corrupt frames, garbage bytes, restarts."""
        return dict(self._events)


def from_url(url: DeviceURL | str, **kwargs) -> UsbContactSensor:
    """The registry's ``usb://`` factory (``backend=`` injects a pyusb backend)."""
    return UsbContactSensor(url, **kwargs)


def detect(backend=None) -> list[DeviceInfo]:
    """FTIR sensors on the USB bus (``KNOWN_IDS``), with their serial numbers when readable."""
    try:
        backend = backend if backend is not None else _default_backend()
    except Exception:  # no libusb: nothing can be detected
        return []
    if backend is None:
        return []
    found = []
    for vid, pid in KNOWN_IDS:
        try:
            devices = list(usb.core.find(find_all=True, idVendor=vid, idProduct=pid,
                                         backend=backend))
        except usb.core.USBError as exc:
            log.info("USB enumeration failed: %s", exc)
            continue
        for dev in devices:
            serial, problem = None, ""
            try:
                serial = dev.serial_number
            except (ValueError, usb.core.USBError):
                problem = "permission denied: " + udev_hint("usb", vid, pid)
            options = {"serial": serial} if serial else None
            found.append(DeviceInfo(url=format_url("usb", f"{vid:04x}:{pid:04x}", "", options),
                                    kind=UsbContactSensor.kind,
                                    description="FTIR contact sensor", serial=serial,
                                    available=not problem, problem=problem))
    return found
