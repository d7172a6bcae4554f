"""Messages from the station's worker threads to the UI (small dataclasses).

Threads never touch a widget: a controller notification, a pipeline event or a worker's result
is posted as one of these (``App.post_message`` is thread-safe) and handled on the UI's thread.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from textual.message import Message

__all__ = ["ControllerNote", "StageNote", "StationOpened", "DevicesRefreshed", "StationProblem",
           "ResumeOffer", "ExportDone", "ReplayStep"]


@dataclass
class ControllerNote(Message):
    """A notification of the capture controller (``station.capture``), as it was emitted."""

    note: Any


@dataclass
class StageNote(Message):
    """A :class:`station.pipeline.StageEvent` from the runner's storage thread."""

    event: Any


@dataclass
class StationOpened(Message):
    """The devices are open (or being retried) and the database is connected."""

    devices: dict
    phone_url: str | None
    database: str


@dataclass
class DevicesRefreshed(Message):
    """The devices' states and the phone URL as the 2-s refresh read them."""

    devices: dict
    phone_url: str | None


@dataclass
class StationProblem(Message):
    """Something the operator must act on: shown as a modal with a title and one sentence."""

    title: str
    text: str


@dataclass
class ResumeOffer(Message):
    """Unfinished sessions found (``station.capture.ResumableSession`` list); ``asked`` when
    the operator asked (then "none" is said too)."""

    sessions: list
    asked: bool = False


@dataclass
class ExportDone(Message):
    """An export finished (``db.export.ExportSummary``) or failed (``error``)."""

    summary: Any = None
    error: str = ""


@dataclass
class ReplayStep(Message):
    """Replay mode: time for the recorded operator's next action."""
