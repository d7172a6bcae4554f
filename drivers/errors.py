"""The drivers package's branch of the project's exception tree.

Adapters translate library errors (pyserial, pyusb, hidapi, OSError) into these at their boundary.
"""
from __future__ import annotations

import errno as _errno

from core.errors import FpstationError


class DriverError(FpstationError):
    """An error of a device adapter."""


class DeviceUnavailableError(DriverError):
    """The device cannot be opened: not plugged in, wrong path or URL, backend not installed."""


class DevicePermissionError(DeviceUnavailableError):
    """The device exists but this user may not open it; the message carries the udev-rule hint."""


class DeviceTimeoutError(DriverError):
    """The device did not answer (or the operator did not act) within the timeout."""


class DeviceDisconnectedError(DriverError):
    """The device went away while open (unplugged, cable, power); the supervisor reconnects."""


class ProtocolError(DriverError):
    """The device sent bytes that do not follow its protocol (bad frame, CRC, truncated data).

    Parsers raise only this (or a subclass) on bad input.
    """


class DeviceStateError(DriverError):
    """A call that the device's current state does not allow (capture on a closed device)."""


class DeviceURLError(DriverError, ValueError):
    """A device URL that cannot be used: unknown scheme, malformed, unknown or bad option."""


class DeviceConfigError(DriverError):
    """The station configuration file is missing, malformed or names an unusable device."""


UDEV_RULES_FILE = "/etc/udev/rules.d/99-fpstation.rules"


def udev_hint(subsystem: str = "usb", vid: int | None = None, pid: int | None = None,
              device: str | None = None) -> str:
    """A sentence telling a person how to give the station's user access to a device node.

    ``subsystem`` is ``usb``, ``hidraw`` or ``tty``; ``vid``/``pid`` narrow the rule to one
    product.
    """
    if subsystem == "tty" and vid is None:
        rule = 'KERNEL=="ttyUSB[0-9]*|ttyACM[0-9]*", MODE="0660", GROUP="dialout"'
        group = "dialout"
    else:
        attrs = ""
        if vid is not None:
            attrs += f', ATTRS{{idVendor}}=="{vid:04x}"'
        if pid is not None:
            attrs += f', ATTRS{{idProduct}}=="{pid:04x}"'
        rule = f'SUBSYSTEM=="{subsystem}"{attrs}, MODE="0660", GROUP="plugdev"'
        group = "dialout" if subsystem == "tty" else "plugdev"
    where = f" to {device}" if device else ""
    return (f"give the station's user access{where}: add the udev rule '{rule}' to "
            f"{UDEV_RULES_FILE}, run 'sudo udevadm control --reload && sudo udevadm trigger', "
            f"add the user to the '{group}' group and log in again")


_UNAVAILABLE_ERRNOS = {_errno.ENOENT, _errno.ENODEV, _errno.ENXIO, _errno.EBUSY, _errno.ENOTTY}
_GONE_ERRNOS = {_errno.EIO, _errno.ENODEV, _errno.ENXIO, _errno.EPIPE, _errno.EBADF,
                _errno.ECONNRESET, _errno.ESHUTDOWN}


def translate_os_error(exc: BaseException, what: str, *, opening: bool = False,
                       subsystem: str = "usb", vid: int | None = None,
                       pid: int | None = None) -> DriverError:
    """The drivers error for an ``OSError`` (or a library error carrying an ``errno``).

    ``what`` names the device (``"scanner on /dev/ttyUSB0"``). While ``opening``, a missing node
    is :class:`DeviceUnavailableError`; once open, I/O failures mean the device went away
    (:class:`DeviceDisconnectedError`). Permission errors always carry the udev hint.
    """
    if isinstance(exc, DriverError):
        return exc
    code = getattr(exc, "errno", None)
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    if code in (_errno.EACCES, _errno.EPERM) or isinstance(exc, PermissionError):
        return DevicePermissionError(f"{what}: permission denied ({text}); "
                                     + udev_hint(subsystem, vid, pid))
    if code == _errno.ETIMEDOUT or isinstance(exc, TimeoutError):
        return DeviceTimeoutError(f"{what}: timed out ({text}); check that the device is on "
                                  "and connected, then try again")
    if opening:
        return DeviceUnavailableError(f"{what}: cannot be opened ({text}); check that it is "
                                      "plugged in and that the URL names it")
    if code in _GONE_ERRNOS or code in _UNAVAILABLE_ERRNOS or code is None:
        return DeviceDisconnectedError(f"{what}: connection lost ({text}); check the cable "
                                       "and power; the station reconnects when it is back")
    return DeviceDisconnectedError(f"{what}: I/O error ({text}); check the cable and power")
