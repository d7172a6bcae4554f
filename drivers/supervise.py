"""Supervision of a device: reconnection with back-off, to the same serial number, after a loss.

One non-daemon thread per supervised device, started by :meth:`Supervisor.start` and joined by
:meth:`Supervisor.close`; lost/restored events are the device's own (``device.subscribe``).
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable, Iterator

from drivers.base import Device, DeviceEvent, DeviceState
from drivers.errors import DeviceStateError, DriverError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backoff:
    """Delays between reconnection attempts: ``initial_s * factor**k``, capped at ``max_s``."""

    initial_s: float = 0.2
    factor: float = 2.0
    max_s: float = 5.0

    def __post_init__(self) -> None:
        if not (0 < self.initial_s <= self.max_s) or self.factor < 1:
            raise ValueError(f"bad back-off {self}: need 0 < initial_s <= max_s and factor >= 1")

    def delays(self) -> Iterator[float]:
        delay = self.initial_s
        while True:
            yield delay
            delay = min(self.max_s, delay * self.factor)


class Supervisor:
    """Keeps one device open: opens it, and reopens it with back-off whenever it is lost.

    After the first successful open the device's serial number is pinned
    (``device.expected_serial``), so a reconnection accepts only the same device, even when it
    comes back on another port. ``check_interval_s`` adds a health check (``device.ping``) while
    the device is idle, so that an unplug is noticed before the next capture.

    Parameters
    ----------
    device : Device
        Built, not necessarily opened (``registry.make_device``).
    backoff : Backoff
        Delays between attempts.
    check_interval_s : float, optional
        Period of the idle health check; None (default) to rely on calls failing.
    on_attempt : callable, optional
        ``on_attempt(attempt_number, delay_s, error_or_None)`` after each reconnection attempt
        (for logs and tests).
    """

    def __init__(self, device: Device, *, backoff: Backoff = Backoff(),
                 check_interval_s: float | None = None,
                 on_attempt: Callable[[int, float, DriverError | None], None] | None = None):
        self.device = device
        self.backoff = backoff
        self.check_interval_s = check_interval_s
        self.on_attempt = on_attempt
        self._cond = threading.Condition()
        self._stop = False
        self._wake = False
        self._thread: threading.Thread | None = None
        self._unsubscribe: Callable[[], None] | None = None
        self.attempts = 0          # reconnection attempts so far
        self.restorations = 0      # successful reconnections
        self.max_delay_used = 0.0  # largest back-off delay waited
        self.last_error: DriverError | None = None

    # -- life cycle ----------------------------------------------------------------------

    def start(self) -> "Supervisor":
        """Open the device (or keep trying in the background) and start watching it."""
        if self._thread is not None:
            return self
        self._unsubscribe = self.device.subscribe(self._on_event)
        try:
            self.device.open()
            self._pin_serial()
        except DriverError as exc:
            log.warning("%s: not available yet (%s); retrying in the background",
                        self.device.url, exc)
            self.last_error = exc
            self._wake = True
        self._thread = threading.Thread(target=self._run,
                                        name=f"supervise-{self.device.url or self.device.kind}")
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop reconnecting, join the thread, close the device (idempotent)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        thread, self._thread = self._thread, None
        self.device.close()   # also ends a health check waiting on the device
        if thread is not None:
            thread.join()
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        self.device.close()

    def __enter__(self) -> "Supervisor":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_ready(self, timeout: float) -> bool:
        """Wait until the device is READY (or BUSY); False on timeout or after close."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._stop or self.device.state in (DeviceState.READY, DeviceState.BUSY),
                timeout) and not self._stop

    # -- internals -----------------------------------------------------------------------

    def _pin_serial(self) -> None:
        if self.device.expected_serial is None:
            serial = self.device.describe().serial
            if serial and serial != "unknown":
                self.device.expected_serial = serial

    def _on_event(self, event: DeviceEvent) -> None:
        with self._cond:
            if event.new in (DeviceState.LOST, DeviceState.ERROR):
                self._wake = True
            self._cond.notify_all()

    def _needs_reconnect(self) -> bool:
        return self.device.state in (DeviceState.LOST, DeviceState.ERROR) or (
            self._wake and self.device.state == DeviceState.CLOSED)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stop or self._wake,
                                    self.check_interval_s)
                if self._stop:
                    return
                wake, self._wake = self._wake, False
            if wake and self._needs_reconnect():
                self._reconnect()
            elif self.check_interval_s and self.device.state == DeviceState.READY:
                try:
                    self.device.ping(timeout=max(1.0, self.check_interval_s))
                except DeviceStateError:
                    pass  # closed meanwhile
                except DriverError as exc:
                    log.info("%s: health check failed: %s", self.device.url, exc)

    def _reconnect(self) -> None:
        for delay in self.backoff.delays():
            with self._cond:
                if self._cond.wait_for(lambda: self._stop, delay):
                    return
            self.max_delay_used = max(self.max_delay_used, delay)
            self.attempts += 1
            error: DriverError | None = None
            try:
                if self.device.state == DeviceState.LOST:
                    self.device.reopen()
                else:
                    self.device.open()
                self._pin_serial()
            except DeviceStateError as exc:   # closing under us
                error = exc
            except DriverError as exc:
                error = exc
                self.last_error = exc
                log.info("%s: reconnection attempt %d failed: %s", self.device.url,
                         self.attempts, exc)
            if self.on_attempt is not None:
                try:
                    self.on_attempt(self.attempts, delay, error)
                except Exception:
                    log.exception("on_attempt callback failed")
            if error is None:
                self.restorations += 1
                with self._cond:
                    self._cond.notify_all()
                return
            with self._cond:
                if self._stop:
                    return
