"""The foot pedal's HID input report and the debouncer that turns raw reports into presses.

Pure code, no I/O; the report layout is documented in docs/protocols/pedal-hid.md.
"""
from __future__ import annotations

# Input report 0x01, 8 bytes (hidapi returns the report ID as byte 0 for numbered reports):
#   0  report ID (0x01)
#   1  buttons: bit 0 main pedal, bit 1 left, bit 2 right; bits 3..7 zero
#   2  report counter, u8, +1 per report (wraps): lost reports show as gaps
#   3  reserved (0)
#   4  device time in milliseconds, u32 LE (wraps after 49 days)
# The pedal sends a report on every change of the raw contacts (so bounces arrive as reports)
# and, while a pedal is held, every ``idle`` ms (HID idle rate); debouncing uses the device
# time, so it does not depend on when the host happens to read. GET_REPORT(Input, 0x01) answers
# the same report with the current state: the adapter's baseline at every (re)connection.
import struct
from dataclasses import dataclass

from drivers.errors import ProtocolError

__all__ = ["REPORT_ID", "REPORT_SIZE", "BUTTONS", "PedalReport", "encode_report", "decode_report",
           "Edge", "Debouncer", "ProtocolError"]

REPORT_ID = 0x01
REPORT_SIZE = 8
_REPORT = struct.Struct("<BBBBI")
#: Bit index -> button name.
BUTTONS = ("main", "left", "right")
_VALID_BITS = (1 << len(BUTTONS)) - 1


@dataclass(frozen=True)
class PedalReport:
    """One decoded input report: raw button bits, report counter, device time (ms)."""

    buttons: int
    counter: int
    time_ms: int

    def pressed(self) -> tuple[str, ...]:
        return tuple(name for i, name in enumerate(BUTTONS) if self.buttons >> i & 1)


def encode_report(buttons: int, counter: int, time_ms: int) -> bytes:
    return _REPORT.pack(REPORT_ID, buttons & 0xFF, counter & 0xFF, 0, time_ms & 0xFFFFFFFF)


def decode_report(data) -> PedalReport:
    """Decode one report (bytes or hidapi's list of ints); anything malformed is ProtocolError."""
    try:
        raw = bytes(data)
    except (TypeError, ValueError):
        raise ProtocolError(f"pedal report is not a byte sequence: {data!r:.60}") from None
    if len(raw) != REPORT_SIZE:
        raise ProtocolError(f"pedal report has {len(raw)} bytes, expected {REPORT_SIZE}")
    rid, buttons, counter, reserved, time_ms = _REPORT.unpack(raw)
    if rid != REPORT_ID:
        raise ProtocolError(f"pedal report ID {rid:#04x}, expected {REPORT_ID:#04x}")
    if buttons & ~_VALID_BITS or reserved:
        raise ProtocolError(f"pedal report has unknown bits set (buttons {buttons:#04x}, "
                            f"reserved {reserved:#04x})")
    return PedalReport(buttons, counter, time_ms)


@dataclass(frozen=True)
class Edge:
    """A debounced change: ``button`` went down (``pressed``) or up, at device time ``time_ms``."""

    button: str
    pressed: bool
    time_ms: int


@dataclass
class Debouncer:
    """Leading-edge debouncing on device time, per button.

    A change of a button's raw state is accepted at once (no added latency) unless it comes less
    than ``debounce_ms`` after that button's last accepted change: then it is taken for a bounce.
    The last raw state is remembered: if a later report shows that a raw change inside the window
    was not reversed within it, the change is accepted then (stamped at the window's end). The
    pedal repeats its state every ``idle`` ms while held, so a held pedal is never missed.
    """

    debounce_ms: int = 30
    state: int = 0
    lost_reports: int = 0
    bounces: int = 0

    def __post_init__(self) -> None:
        if self.debounce_ms < 0:
            raise ValueError(f"debounce_ms must be >= 0, got {self.debounce_ms}")
        self._raw = 0
        self._last_change: dict[int, int] = {}
        self._last_counter: int | None = None

    def reset(self, baseline: PedalReport | None = None) -> None:
        """Start again (after a (re)connection) from ``baseline``, the state the pedal reported
        when asked (HID GET_REPORT): a pedal already held then is not a new press, and the
        bounces of an edge cut by a disconnection are not taken for presses."""
        self.state = self._raw = baseline.buttons if baseline is not None else 0
        self._last_change.clear()
        self._last_counter = None
        if baseline is not None:
            for i in range(len(BUTTONS)):
                if baseline.buttons >> i & 1:
                    self._last_change[i] = baseline.time_ms

    def _settled(self, i: int, t: int) -> bool:
        last = self._last_change.get(i)
        return last is None or (t - last) & 0xFFFFFFFF >= self.debounce_ms

    def _accept(self, i: int, pressed: bool, t: int, edges: list) -> None:
        self._last_change[i] = t & 0xFFFFFFFF
        self.state = self.state | (1 << i) if pressed else self.state & ~(1 << i)
        edges.append(Edge(BUTTONS[i], pressed, t & 0xFFFFFFFF))

    def feed(self, report: PedalReport) -> list[Edge]:
        """The debounced edges this report reveals (a release can come before a press)."""
        if self._last_counter is not None:
            self.lost_reports += (report.counter - self._last_counter - 1) & 0xFF
        self._last_counter = report.counter
        t = report.time_ms
        edges: list[Edge] = []
        for i in range(len(BUTTONS)):
            bit = 1 << i
            raw = bool(report.buttons & bit)
            pending = bool(self._raw & bit) != bool(self.state & bit)
            if pending and self._settled(i, t):
                last = self._last_change.get(i)
                self._accept(i, bool(self._raw & bit),
                             t if last is None else last + self.debounce_ms, edges)
            if raw != bool(self.state & bit):
                if self._settled(i, t):
                    self._accept(i, raw, t, edges)
                else:
                    self.bounces += 1
            self._raw = self._raw | bit if raw else self._raw & ~bit
        return edges
