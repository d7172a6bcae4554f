"""``fpstation devices``: the configured devices (opened once to show their state) and detected ones.

Exit status 0 when every configured device opened, 1 otherwise (docs/drivers.md).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "devices", help="list the configured and detected devices with their state",
        description="Open each device named in the station configuration once (then close it) "
                    "and show its state and identity, then list the devices the backends "
                    "detect on this machine (docs/drivers.md).")
    p.add_argument("--config", type=Path, default=None,
                   help="station configuration (default: $FPSTATION_CONFIG or ./station.toml)")
    p.add_argument("--no-open", action="store_true",
                   help="do not open the configured devices; only check their URLs")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def _probe(role: str, url: str, do_open: bool) -> dict:
    from drivers.base import DeviceState
    from drivers.config import ROLES
    from drivers.errors import (DevicePermissionError, DeviceURLError, DriverError,
                                DeviceUnavailableError)
    from drivers.registry import make_device

    row = {"role": role, "url": url, "state": "", "identity": None, "problem": ""}
    try:
        device = make_device(url)
    except DeviceURLError as exc:
        row.update(state="bad-url", problem=str(exc))
        return row
    except DriverError as exc:
        row.update(state="unavailable", problem=str(exc))
        return row
    if device.kind != ROLES[role]:
        row.update(state="wrong-kind", problem=f"{url} is a {device.kind}, the {role} role needs "
                                               f"a {ROLES[role]}")
        return row
    if not do_open:
        row["state"] = DeviceState.CLOSED.value
        return row
    try:
        device.open()
        row["identity"] = device.describe().to_dict()
        row["state"] = device.state.value
    except DevicePermissionError as exc:
        row.update(state="permission", problem=str(exc))
    except DeviceUnavailableError as exc:
        row.update(state="unavailable", problem=str(exc))
    except DriverError as exc:
        row.update(state=DeviceState.ERROR.value, problem=f"{type(exc).__name__}: {exc}")
    finally:
        device.close()
    return row


def run(args: argparse.Namespace) -> int:
    from drivers.config import ROLES, default_path, load_config
    from drivers.registry import detect_devices

    path = args.config if args.config is not None else default_path()
    rows: list[dict] = []
    note = ""
    if args.config is None and not path.exists():
        note = f"no station configuration at {path} (pass --config FILE)"
    else:
        config = load_config(path)
        for role in ROLES:
            if role in config.devices:
                rows.append(_probe(role, config.devices[role], not args.no_open))
            else:
                rows.append({"role": role, "url": "", "state": "not-configured",
                             "identity": None, "problem": ""})
    detected = [{"url": d.url, "kind": d.kind, "description": d.description,
                 "serial": d.serial, "available": d.available, "problem": d.problem}
                for d in detect_devices()]
    if args.json:
        print(json.dumps({"config": str(path), "note": note, "configured": rows,
                          "detected": detected}, indent=2, sort_keys=True))
    else:
        print(f"configured devices ({note or path}):")
        for r in rows:
            ident = r["identity"]
            what = (f"{ident['model']}, serial {ident['serial']}, firmware {ident['firmware']}"
                    if ident else r["problem"])
            print(f"  {r['role']:<8} {r['state']:<14} {r['url'] or '-'}")
            if what:
                print(f"  {'':<8} {'':<14} {what}")
        print("detected devices:")
        if not detected:
            print("  (none)")
        for d in detected:
            print(f"  {d['kind']:<15} {d['url']}  {d['description']}")
    configured = [r for r in rows if r["state"] != "not-configured"]
    ok = all(r["state"] in ("ready", "closed") for r in configured)
    if not ok:
        print("fpstation devices: some configured devices are not usable (see above)",
              file=sys.stderr)
    return 0 if ok else 1
