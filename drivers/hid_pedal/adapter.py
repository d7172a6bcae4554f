"""The foot pedal over HID (``hid://VID:PID?serial=...``): a TriggerInput backend on hidapi's device.

Reads input reports with ``hid.device().read(n, timeout_ms)``, debounces them on device time and
returns presses; hidapi's bare OSError/ValueError become the drivers error tree here.
"""
from __future__ import annotations

# URL grammar: hid://VID:PID[?options]   (VID, PID: 4 hex digits each)
#   serial=TEXT       the pedal's serial number (needed when several are plugged in)
#   button=NAME       which pedal counts: any (default), main, left or right
#   debounce_ms=INT   leading-edge debounce window on device time (default 30)
#   poll_ms=INT       timeout of one read; a longer wait loops (default 100)
#   timeout=FLOAT     default wait timeout, seconds (default 10)
# The transport seam is the hidapi module: ``HidPedal(url, hidapi=...)`` takes any object with
# ``enumerate(vid, pid)`` and ``device()`` (the emulator's EmulatedHidApi is one); default ``hid``.
import logging
import threading
from collections import deque

from core.capture import DeviceIdentity, utc_now
from drivers.base import DeviceInfo, TriggerEvent, TriggerInput
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceStateError,
                            DeviceUnavailableError, DriverError, ProtocolError, udev_hint)
from drivers.hid_pedal import protocol as P
from drivers.url import DeviceURL, Option, format_url, parse_url

__all__ = ["HidPedal", "OPTIONS", "from_url", "detect", "KNOWN_IDS"]

log = logging.getLogger(__name__)

#: (VID, PID) pairs ``detect()`` looks for (the emulator's placeholder IDs until the real ones).
KNOWN_IDS = ((0x1209, 0x7F02),)

OPTIONS = (
    Option("serial", str, None, help="serial number of the pedal"),
    Option("button", str, "any", choices=("any",) + P.BUTTONS),
    Option("debounce_ms", int, 30, minimum=0, maximum=1000),
    Option("poll_ms", int, 100, minimum=1, maximum=10_000),
    Option("timeout", float, 10.0, minimum=0.001),
)

_READ_SIZE = 64  # more than one report: hidapi returns one report per read


def _hid_module():
    try:
        import hid
    except ImportError as exc:
        raise DeviceUnavailableError("the hid:// backend needs the 'hidapi' Python package "
                                     "(pip install hidapi) and libhidapi") from exc
    return hid


class HidPedal(TriggerInput):
    """The foot pedal over hidapi (see the URL grammar at the top of this module)."""

    def __init__(self, url: str | DeviceURL, *, hidapi=None, timeout: float | None = None,
                 retries: int = 0):
        parsed = parse_url(url)
        opts = parsed.options(OPTIONS)
        super().__init__(parsed.raw, timeout=timeout or opts["timeout"], retries=retries)
        self.vid, self.pid = parsed.vid_pid()
        self.serial = opts["serial"]
        self.button = opts["button"]
        self.poll_ms = opts["poll_ms"]
        self.debouncer = P.Debouncer(opts["debounce_ms"])
        self._api = hidapi
        self._dev = None
        self._strings = ("unknown", "unknown", None)
        self._edges: deque = deque()
        self.bad_reports = 0
        self.releases = 0
        # close() from another thread during a wait: it sets _stop and takes _io, which a read
        # holds for at most poll_ms (hidapi must not close a handle another thread reads from)
        self._io = threading.RLock()
        self._stop_flag = False

    @property
    def _what(self) -> str:
        serial = f" serial {self.serial}" if self.serial else ""
        return f"foot pedal hid://{self.vid:04x}:{self.pid:04x}{serial}"

    def _translate(self, exc: BaseException, *, opening: bool) -> DriverError | None:
        if isinstance(exc, OSError) and not opening:
            # hidapi raises a bare IOError('read error') when the device node goes away
            return DeviceDisconnectedError(f"{self._what}: the pedal was disconnected ({exc}); "
                                           "plug it back in, the station reconnects on its own")
        if isinstance(exc, ValueError) and "not open" in str(exc):
            return DeviceStateError(f"{self._what}: the pedal is not open; call open() first")
        return None

    # -- life cycle ---------------------------------------------------------------------

    def _open(self) -> None:
        self._stop_flag = False
        api = self._api if self._api is not None else _hid_module()
        listed = [d for d in api.enumerate(self.vid, self.pid)
                  if self.serial is None or d.get("serial_number") == self.serial]
        if not listed:
            others = [d.get("serial_number") for d in api.enumerate(self.vid, self.pid)]
            extra = f" (found serials {', '.join(map(repr, others))})" if others else ""
            raise DeviceUnavailableError(f"{self._what}: not found{extra}; check that it is "
                                         "plugged in and that the URL's serial= matches")
        dev = api.device()
        try:
            if listed[0].get("path"):
                dev.open_path(listed[0]["path"])
            else:
                dev.open(self.vid, self.pid, self.serial)
        except OSError as exc:
            # it is listed (sysfs is readable by all) but cannot be opened: the hidraw node's mode
            raise DevicePermissionError(f"{self._what}: present but cannot be opened ({exc}); "
                                        + udev_hint("hidraw", self.vid, self.pid)) from None
        self._dev = dev
        try:
            self._strings = (dev.get_manufacturer_string() or "unknown",
                             dev.get_product_string() or "unknown",
                             dev.get_serial_number_string() or None)
        except (OSError, ValueError):
            self._strings = ("unknown", "unknown", None)
        self.debouncer.reset(self._baseline(dev))
        self._edges.clear()

    def _baseline(self, dev) -> P.PedalReport | None:
        """The pedal's current state by GET_REPORT (None if the pedal or hidapi cannot say)."""
        try:
            return P.decode_report(dev.get_input_report(P.REPORT_ID, _READ_SIZE))
        except (OSError, ValueError, AttributeError, ProtocolError) as exc:
            log.info("%s: no current state from GET_REPORT (%s); assuming released",
                     self._what, exc)
            return None

    def _close(self) -> None:
        self._stop_flag = True
        with self._io:
            dev, self._dev = self._dev, None
            self._edges.clear()
            if dev is not None:
                try:
                    dev.close()
                except (OSError, ValueError):
                    pass

    def _on_lost(self, err: DriverError) -> None:
        self._close()

    def _describe(self) -> DeviceIdentity:
        manufacturer, product, serial = self._strings
        return DeviceIdentity(self.kind, f"{manufacturer} {product}".strip(),
                              serial or self.serial or "unknown", "unknown", self.url)

    # -- presses ------------------------------------------------------------------------

    def _ping(self, timeout: float) -> None:
        """Read the serial string: hidapi fails (OSError) once the device node is gone."""
        with self._io:
            if self._stop_flag or self._dev is None:
                raise DeviceStateError(f"{self._what}: closed")
            self._dev.get_serial_number_string()

    def _wants(self, edge: P.Edge) -> bool:
        return edge.pressed and (self.button == "any" or edge.button == self.button)

    def _wait_press(self, timeout: float) -> TriggerEvent:
        import time

        from drivers.errors import DeviceTimeoutError
        deadline = time.monotonic() + timeout
        while True:
            while self._edges:
                edge = self._edges.popleft()
                if not edge.pressed:
                    self.releases += 1
                if self._wants(edge):
                    return TriggerEvent(edge.button, self.describe(), utc_now(),
                                        meta={"device_time_ms": edge.time_ms,
                                              "bounces": self.debouncer.bounces,
                                              "lost_reports": self.debouncer.lost_reports,
                                              "bad_reports": self.bad_reports})
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DeviceTimeoutError(f"{self._what}: no press within {timeout:.3g} s; press the pedal, or check its cable")
            with self._io:
                if self._stop_flag or self._dev is None:
                    raise DeviceStateError(f"{self._what}: closed while waiting for a press")
                data = self._dev.read(_READ_SIZE,
                                      max(1, min(self.poll_ms, int(remaining * 1000))))
            if not data:
                continue
            try:
                report = P.decode_report(data)
            except ProtocolError as exc:
                self.bad_reports += 1
                log.info("%s: report ignored: %s", self._what, exc)
                continue
            self._edges.extend(self.debouncer.feed(report))

    @property
    def pressed(self) -> tuple[str, ...]:
        """The pedals held down now (debounced state after the reports read so far)."""
        return tuple(n for i, n in enumerate(P.BUTTONS) if self.debouncer.state >> i & 1)


def from_url(url: DeviceURL | str, **kwargs) -> HidPedal:
    """The registry's ``hid://`` factory (``hidapi=`` injects the transport)."""
    return HidPedal(url, **kwargs)


def detect(hidapi=None) -> list[DeviceInfo]:
    """Pedals hidapi can list (``KNOWN_IDS``); nothing when hidapi is not installed."""
    try:
        api = hidapi if hidapi is not None else _hid_module()
    except DeviceUnavailableError:
        return []
    found = []
    for vid, pid in KNOWN_IDS:
        try:
            listed = api.enumerate(vid, pid)
        except OSError as exc:
            log.info("HID enumeration failed: %s", exc)
            continue
        for d in listed:
            serial = d.get("serial_number") or None
            found.append(DeviceInfo(
                url=format_url("hid", f"{vid:04x}:{pid:04x}", "",
                               {"serial": serial} if serial else None),
                kind=HidPedal.kind, description=d.get("product_string") or "foot pedal",
                serial=serial))
    return found
