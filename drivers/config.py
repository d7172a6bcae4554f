"""Station configuration: a TOML file naming the station's four devices by URL.

Format (docs/drivers.md, "Configuration file"); every section and key is optional except
``[devices]``, unknown keys are refused::

    [station]
    id = "booth-1"

    [devices]
    scanner = "serial:///dev/ttyUSB0?baud=921600"
    contact = "usb://1d6b:0104?serial=FTIR123"
    phone   = "http://0.0.0.0:8080"
    trigger = "hid://0c45:7403"

    [supervise]
    backoff_initial_s = 0.2
    backoff_max_s = 5.0
    backoff_factor = 2.0
    check_interval_s = 2.0
"""
from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from drivers.errors import DeviceConfigError, DeviceURLError
from drivers.supervise import Backoff
from drivers.url import parse_url

#: Device roles and the device kind each must be.
ROLES: dict[str, str] = {"scanner": "scanner-3d", "contact": "contact-sensor",
                         "phone": "phone-camera", "trigger": "trigger"}
CONFIG_ENV = "FPSTATION_CONFIG"
DEFAULT_NAME = "station.toml"

_SUPERVISE_KEYS = {"backoff_initial_s", "backoff_max_s", "backoff_factor", "check_interval_s"}


@dataclass(frozen=True)
class StationConfig:
    """The parsed configuration: station id, role -> URL, supervision settings."""

    devices: dict[str, str]
    station_id: str = "station"
    backoff: Backoff = field(default_factory=Backoff)
    check_interval_s: float | None = None
    source: str = "<defaults>"


def default_path() -> Path:
    """``$FPSTATION_CONFIG`` if set, else ``station.toml`` in the current folder."""
    return Path(os.environ.get(CONFIG_ENV) or DEFAULT_NAME)


def load_config(path: str | os.PathLike | None = None) -> StationConfig:
    """Read and check a configuration file; raises :class:`DeviceConfigError` naming the fault."""
    path = Path(path) if path is not None else default_path()
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DeviceConfigError(f"{path}: station configuration not found; create it (see "
                                "docs/drivers.md) or pass --config") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DeviceConfigError(f"{path}: cannot be read: {exc}") from None
    return parse_config(text, source=str(path))


def parse_config(text: str, *, source: str = "<string>") -> StationConfig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DeviceConfigError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"station", "devices", "supervise"})
    if unknown:
        raise DeviceConfigError(f"{source}: unknown section(s) {', '.join(unknown)} (known: "
                                "station, devices, supervise)")
    station = data.get("station", {})
    if not isinstance(station, dict) or set(station) - {"id"}:
        raise DeviceConfigError(f"{source}: [station] may only hold id = \"...\"")
    station_id = station.get("id", "station")
    if not isinstance(station_id, str) or not station_id:
        raise DeviceConfigError(f"{source}: [station] id must be a non-empty string")
    devices = data.get("devices")
    if not isinstance(devices, dict):
        raise DeviceConfigError(f"{source}: a [devices] section naming "
                                f"{', '.join(ROLES)} by URL is required")
    bad = sorted(set(devices) - set(ROLES))
    if bad:
        raise DeviceConfigError(f"{source}: unknown device role(s) {', '.join(bad)} in "
                                f"[devices] (known: {', '.join(ROLES)})")
    urls: dict[str, str] = {}
    for role, url in devices.items():
        if not isinstance(url, str):
            raise DeviceConfigError(f"{source}: [devices] {role} must be a URL string")
        try:
            parse_url(url)
        except DeviceURLError as exc:
            raise DeviceConfigError(f"{source}: [devices] {role}: {exc}") from None
        urls[role] = url
    sup = data.get("supervise", {})
    if not isinstance(sup, dict) or set(sup) - _SUPERVISE_KEYS:
        raise DeviceConfigError(f"{source}: [supervise] accepts only "
                                f"{', '.join(sorted(_SUPERVISE_KEYS))}")
    for k, v in sup.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v <= 0:
            raise DeviceConfigError(f"{source}: [supervise] {k} must be a positive number")
    try:
        backoff = Backoff(float(sup.get("backoff_initial_s", 0.2)),
                          float(sup.get("backoff_factor", 2.0)),
                          float(sup.get("backoff_max_s", 5.0)))
    except ValueError as exc:
        raise DeviceConfigError(f"{source}: [supervise]: {exc}") from None
    check = sup.get("check_interval_s")
    return StationConfig(urls, station_id, backoff,
                         float(check) if check is not None else None, source)
