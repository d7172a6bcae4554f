"""``fpstation replay SESSION_DIR --tui``: a recorded session run again in the operator's
screens, on its replay:// devices, with the recorded operator's actions (captures, retakes,
go-backs, skips with their reasons) played back step by step.

The replayed captures are recorded as a new session beside the others and processed as each
finger finishes, exactly as in the headless ``fpstation replay``; the operator watches the
capture, processing and results screens and may quit at any time (the new session stays
resumable).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from station.capture import ROLE_OF
from station.tui.config import ReplayPlan, TuiConfig

__all__ = ["replay_config", "run_replay_tui"]

#: The capture modality of each device role (station.capture.ROLE_OF, turned round).
_MODALITY_OF = {role: modality for modality, role in ROLE_OF.items()}


def replay_config(folder: Path, *, database: str | None = None, data_dir=None,
                  sessions_root: Path | None = None, workers: int | None = None,
                  preview: str = "auto", clock=None, **overrides) -> TuiConfig:
    """The app configuration replaying ``folder`` (hash-checked first).

    Parameters
    ----------
    folder : path
        A recorded session folder.
    database, data_dir, sessions_root, workers, preview
        As :class:`station.tui.config.TuiConfig` takes them; the new session is recorded
        under ``sessions_root`` (default: the per-user sessions folder).
    clock : callable, optional
        Names the new session ``<recorded id>-replay-<UTC time>`` (as the headless replay).
    """
    from core.capture import utc_now
    from core.session import read_session
    from station.commands.replay import replay_devices
    from station.headless import ReplayOperator

    folder = Path(folder)
    recorded = read_session(folder, verify=True)
    m = recorded.manifest
    operator = ReplayOperator(recorded)
    devices = {role: url for role, url in replay_devices(folder).items()
               if recorded.captures(modality=_MODALITY_OF[role])}
    now = (clock or utc_now)()
    plan = ReplayPlan(source=folder, subject=m.subject_pseudonym,
                      fingers=tuple(int(f.position) for f in m.fingers), operator=operator,
                      session_id=f"{m.session_id}-replay-{now:%Y%m%d%H%M%S}")
    values = dict(devices=devices, database=database, data_dir=data_dir,
                  sessions_root=sessions_root, operator="replay", station_id=m.station.id,
                  config_source=f"replay of {folder}", workers=workers,
                  roll_frames=operator.roll_frames, preview=preview, offer_resume=False,
                  replay=plan)
    if clock is not None:
        values["clock"] = clock
    values.update(overrides)
    return TuiConfig(**values)


def run_replay_tui(args: argparse.Namespace) -> int:
    """Entry point of ``fpstation replay --tui`` (``station/commands/replay.py``)."""
    from station.commands.station import preload_preview
    from station.tui import make_app

    preview = getattr(args, "preview", "auto") or "auto"
    config = replay_config(args.session, database=args.db, data_dir=args.data_dir,
                           sessions_root=args.out, workers=args.workers, preview=preview)
    preload_preview(preview)
    app = make_app(config)
    app.run()
    return int(app.return_code or 0)
