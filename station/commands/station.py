"""``fpstation station [--config station.toml]`` (also plain ``fpstation``): the operator's
station, a Textual TUI that follows the capture protocol on the configured devices.

Devices come from the station configuration (docs/drivers.md); sessions go to ``--sessions``
(default: the per-user data folder's ``sessions``), results to the database (docs/station.md).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from station.commands.db import add_database_arguments

__all__ = ["register", "run", "parse_fingers", "preload_preview"]


def register(sub) -> None:
    p = sub.add_parser(
        "station", help="the operator's station (Textual TUI); plain `fpstation` starts it too",
        description=__doc__)
    p.add_argument("--config", type=Path, default=None,
                   help="station configuration (default: $FPSTATION_CONFIG or ./station.toml)")
    add_database_arguments(p)
    p.add_argument("--sessions", type=Path, default=None, metavar="DIR",
                   help="folder of the recorded sessions (default: the per-user data folder's "
                        "sessions)")
    p.add_argument("--operator", default="", help="operator name to pre-fill")
    p.add_argument("--workers", type=int, default=None,
                   help="pipeline worker processes (default: CPU count minus one)")
    p.add_argument("--preview", default="auto", choices=("auto", "halfcell", "unicode", "none"),
                   help="how capture previews are drawn (default auto: Sixel or Kitty graphics "
                        "where the terminal has them, else coloured half cells)")
    p.add_argument("--fingers", default=None, metavar="LIST",
                   help="fingers selected by default on the subject screen, ISO positions "
                        "(e.g. 2,7; default all ten)")
    p.add_argument("--roll-frames", type=int, default=80,
                   help="frames asked for one rolling sequence (eight are sampled; default 80)")
    p.set_defaults(func=run)


def parse_fingers(text: str | None) -> tuple[int, ...] | None:
    """``"2,7"`` -> (2, 7); None stays None (all ten)."""
    from station.errors import UsageError
    if text is None:
        return None
    try:
        fingers = tuple(sorted({int(part) for part in text.split(",") if part.strip()}))
    except ValueError:
        raise UsageError(f"--fingers {text!r}: give ISO positions 1..10 separated by commas, "
                         "e.g. 2,7") from None
    if not fingers or not all(1 <= p <= 10 for p in fingers):
        raise UsageError(f"--fingers {text!r}: give ISO positions 1..10, e.g. 2,7")
    return fingers


def preload_preview(kind: str) -> None:
    """textual-image asks the terminal what it can draw when it is first imported; that must
    happen before Textual takes the terminal over."""
    if kind == "auto":
        import importlib
        importlib.import_module("textual_image.widget")


def run(args: argparse.Namespace) -> int:
    from drivers.config import load_config
    from station.errors import UsageError
    from station.tui import TuiConfig, make_app

    if args.workers is not None and args.workers < 1:
        raise UsageError("--workers must be at least 1")
    station = load_config(args.config)
    config = TuiConfig(devices=station, database=args.db, data_dir=args.data_dir,
                       sessions_root=args.sessions, operator=args.operator,
                       config_source=station.source, workers=args.workers,
                       preview=args.preview, roll_frames=args.roll_frames,
                       fingers=parse_fingers(args.fingers))
    preload_preview(args.preview)
    app = make_app(config)
    app.run()
    return int(app.return_code or 0)
