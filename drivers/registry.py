"""Choose and build a device backend from its URL (``open_device("serial:///dev/ttyUSB0")``).

Backends are found in :data:`BACKENDS` by ``scheme:netloc`` first, then by ``scheme``, and their
modules are imported only when first used, so a backend not written (or not installed) yet is
just "unavailable".
"""
from __future__ import annotations

import importlib
import logging
import threading
from typing import Any, Callable

from drivers.base import Device, DeviceInfo
from drivers.errors import DeviceUnavailableError, DeviceURLError
from drivers.url import DeviceURL, parse_url

log = logging.getLogger(__name__)

#: Factory of a backend: builds an unopened device from the parsed URL and keyword arguments.
Factory = Callable[..., Device]

#: Key (``scheme`` or ``scheme:netloc``) -> ``"module.path:callable"``. A backend module exposes
#: ``from_url(url: DeviceURL, **kwargs) -> Device`` and may expose ``detect() -> list[DeviceInfo]``.
#: One line per backend; keep it sorted.
BACKENDS: dict[str, str] = {
    "emu:contact": "drivers.usb_sensor.emulator:from_url",
    "emu:pedal": "drivers.hid_pedal.emulator:from_url",
    "emu:scanner": "drivers.scanner_serial.emulator:from_url",
    "folder": "drivers.folder_adapter:from_url",
    "hid": "drivers.hid_pedal.adapter:from_url",
    "http": "drivers.phone.adapter:from_url",
    "replay": "drivers.replay:from_url",
    "serial": "drivers.scanner_serial.adapter:from_url",
    "usb": "drivers.usb_sensor.adapter:from_url",
}

_registered: dict[str, Factory | str] = {}
_lock = threading.Lock()


def register_backend(key: str, factory: Factory | str) -> None:
    """Add (or replace) a backend: ``key`` is a scheme (``"loop"``) or ``"scheme:netloc"``.

    ``factory`` is a callable ``(DeviceURL, **kwargs) -> Device`` or a ``"module:callable"``
    string imported when first used. Registered backends take precedence over the table.
    """
    scheme = key.split(":", 1)[0]
    if not scheme or not scheme.replace("+", "").replace("-", "").replace(".", "").isalnum():
        raise DeviceURLError(f"bad backend key {key!r}: expected 'scheme' or 'scheme:netloc'")
    with _lock:
        _registered[key.lower()] = factory


def unregister_backend(key: str) -> None:
    with _lock:
        _registered.pop(key.lower(), None)


def known_keys() -> list[str]:
    with _lock:
        return sorted(set(BACKENDS) | set(_registered))


def _resolve(target: Factory | str, key: str) -> Factory:
    if callable(target):
        return target
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and (module_name == exc.name or module_name.startswith(exc.name + ".")):
            raise DeviceUnavailableError(
                f"the {key}:// backend ({module_name}) is not available in this installation"
            ) from exc
        raise DeviceUnavailableError(f"the {key}:// backend ({module_name}) needs the missing "
                                     f"Python package {exc.name!r}; install it") from exc
    try:
        return getattr(module, attr or "from_url")
    except AttributeError:
        raise DeviceUnavailableError(f"the {key}:// backend module {module_name} has no "
                                     f"{attr or 'from_url'}") from None


def backend_for(url: str | DeviceURL) -> tuple[str, Factory]:
    """The table key and factory that handle ``url``; raises for an unknown scheme."""
    parsed = parse_url(url)
    with _lock:
        tables = [dict(_registered), dict(BACKENDS)]
    for key in (f"{parsed.scheme}:{parsed.netloc.lower()}", parsed.scheme):
        for table in tables:
            if key in table:
                return key, _resolve(table[key], key)
    netlocs = sorted(k.split(":", 1)[1] for t in tables for k in t
                     if k.startswith(parsed.scheme + ":"))
    if netlocs:
        raise DeviceURLError(f"{parsed.raw}: {parsed.scheme}:// has no device "
                             f"{parsed.netloc!r} (known: {', '.join(netlocs)})")
    schemes = sorted({k.split(":", 1)[0] for t in tables for k in t})
    raise DeviceURLError(f"{parsed.raw}: unknown device URL scheme {parsed.scheme!r} "
                         f"(known: {', '.join(schemes)})")


def make_device(url: str | DeviceURL, **kwargs: Any) -> Device:
    """Build the device for ``url`` without opening it (the supervisor opens it itself)."""
    parsed = parse_url(url)
    _key, factory = backend_for(parsed)
    device = factory(parsed, **kwargs)
    if not isinstance(device, Device):
        raise DeviceUnavailableError(f"{parsed.raw}: the backend returned "
                                     f"{type(device).__name__}, not a Device")
    return device


def open_device(url: str | DeviceURL, *, open: bool = True, **kwargs: Any) -> Device:  # noqa: A002
    """Build the device for ``url`` and open it (``open=False`` only builds it).

    Raises :class:`DeviceURLError` for an unknown scheme or option, and the backend's
    :class:`DeviceUnavailableError` / :class:`DevicePermissionError` when it cannot be opened.
    Use it as a context manager: ``with open_device(url) as dev: dev.capture(5)``.
    """
    device = make_device(url, **kwargs)
    if open:
        device.open()
    return device


def detect_devices() -> list[DeviceInfo]:
    """Every device the available backends can find (backends without ``detect`` find none)."""
    found: list[DeviceInfo] = []
    seen: set[str] = set()
    with _lock:
        targets = {**BACKENDS, **_registered}
    for key, target in sorted(targets.items()):
        if not isinstance(target, str):
            detect = getattr(target, "detect", None)
        else:
            module_name = target.partition(":")[0]
            if module_name in seen:
                continue
            seen.add(module_name)
            try:
                module = importlib.import_module(module_name)
            except ImportError:
                log.debug("backend %s not importable", module_name, exc_info=True)
                continue
            detect = getattr(module, "detect", None)
        if detect is None:
            continue
        try:
            found.extend(detect())
        except Exception as exc:  # a broken backend must not hide the others
            log.warning("detection by the %s backend failed: %s", key, exc)
    return found
