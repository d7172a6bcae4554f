"""The ``fpstation`` command line: one sub-command per module in :mod:`station.commands`.

Each command module defines ``register(subparsers)`` and sets ``func(args) -> int`` on its parser.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from core.errors import FpstationError

import station.commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fpstation",
        description="Enrollment station for 3D and 2D fingerprints.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(station.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"station.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv or ["station"])   # plain `fpstation` starts the station
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except FpstationError as exc:
        print(f"fpstation {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fpstation {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
