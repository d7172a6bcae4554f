"""The station app's configuration: devices, database, sessions folder and the knobs tests and
snapshots fix (clock, session ids, preview kind), in one frozen dataclass.

``make_app(TuiConfig(...))`` builds the same app for the booth, the tests and the snapshots;
only what the config says differs (docs/station.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Callable, Mapping, Sequence

from station.capture import CaptureTimeouts
from station.errors import UsageError

__all__ = ["TuiConfig", "PREVIEW_KINDS", "ReplayPlan"]

#: How capture previews are drawn: ``auto`` lets textual-image pick the terminal's best
#: protocol (Sixel, Kitty graphics, else coloured half cells); ``halfcell`` and ``unicode``
#: force a character rendering (snapshots use ``halfcell``); ``none`` draws no preview.
PREVIEW_KINDS = ("auto", "halfcell", "unicode", "none")


@dataclass(frozen=True)
class ReplayPlan:
    """Replay mode: the recorded session to run through the protocol again.

    ``operator`` is what the recorded operator did (:class:`station.headless.ReplayOperator`:
    each capture and retake in recorded order, each go-back, each skip with its reason); the
    app follows it step by step on the replay:// devices without waiting for a key.
    ``session_id`` names the new session (default: the controller's own).
    """

    source: Path
    subject: str
    fingers: tuple[int, ...]
    operator: object
    session_id: str | None = None


@dataclass(frozen=True)
class TuiConfig:
    """Everything :func:`station.tui.make_app` needs.

    Parameters
    ----------
    devices : StationConfig or mapping of role -> URL or Device
        As :class:`station.capture.CaptureController` takes them (roles scanner, contact,
        phone, trigger; each optional).
    database, data_dir : str, optional
        Database URL and blob folder (None: ``db.engine``'s usual resolution: ``--db``,
        ``$FPSTATION_DB``, the user configuration, the per-user SQLite file).
    sessions_root : path, optional
        Where each session gets its folder (default: the per-user data folder's ``sessions``).
    operator : str
        Pre-filled operator name on the start screen.
    config_source : str
        Where the device configuration came from (shown on the start screen).
    workers : int, optional
        Pipeline worker processes (default: CPU count minus one).
    stages : sequence, optional
        The runner's stage list (default ``station.pipeline.STAGE_ORDER``).
    roll_frames, timeouts : as the capture controller takes them.
    clock : callable, optional
        The station clock (session header, event times); snapshots fix it.
    session_ids : callable, optional
        ``session_ids() -> str`` for new sessions (default: date, station id and a random tag).
    preview : str
        One of :data:`PREVIEW_KINDS`.
    fingers : tuple of int, optional
        Fingers selected by default on the subject screen (default all ten).
    offer_resume : bool
        Look for unfinished sessions at start and offer to resume one.
    pedal_poll_s : float
        Longest wait of one pedal read (the pedal thread checks for the end of the app between).
    replay : ReplayPlan, optional
        Replay a recorded session instead of enrolling (``fpstation replay --tui``).
    """

    devices: object = field(default_factory=dict)
    database: str | None = None
    data_dir: str | Path | None = None
    sessions_root: Path | None = None
    operator: str = ""
    station_id: str | None = None
    config_source: str = ""
    workers: int | None = None
    stages: Sequence | None = None
    roll_frames: int = 80
    timeouts: CaptureTimeouts = CaptureTimeouts()
    clock: Callable[[], datetime] | None = None
    session_ids: Callable[[], str] | None = None
    preview: str = "auto"
    fingers: tuple[int, ...] | None = None
    offer_resume: bool = True
    pedal_poll_s: float = 0.5
    replay: ReplayPlan | None = None

    def __post_init__(self) -> None:
        if self.preview not in PREVIEW_KINDS:
            raise UsageError(f"preview {self.preview!r} is not one of {', '.join(PREVIEW_KINDS)}")
        if self.sessions_root is not None:
            object.__setattr__(self, "sessions_root", Path(self.sessions_root))

    @property
    def station_name(self) -> str:
        sid = self.station_id or getattr(self.devices, "station_id", None)
        return sid or "station"
