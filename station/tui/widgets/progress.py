"""Processing progress: one row per finger, one progress bar per pipeline stage with its state
("not available (issue 12)", "declined: ...", "stored by an earlier run")."""
from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Label, ProgressBar

from station.pipeline import FingerState, StageInfo, StageState
from station.tui.state import finger_label
from station.tui.widgets.redraw import update_static

__all__ = ["FingerProgress", "STAGE_STATE_STYLE"]

STAGE_STATE_STYLE = {
    StageState.UNAVAILABLE: "dim", StageState.QUEUED: "", StageState.RUNNING: "cyan",
    StageState.STORING: "cyan", StageState.DONE: "green", StageState.STORED: "green",
    StageState.DECLINED: "yellow", StageState.SKIPPED: "yellow", StageState.FAILED: "bold red",
    StageState.CANCELLED: "yellow"}


#: What a stage cell says for a state (the runner's message follows where there is one).
STATE_TEXT = {StageState.UNAVAILABLE: "", StageState.STORED: "stored (earlier run)"}


class StageCell(Vertical):
    """One stage of one finger: name, state (or its note) and a progress bar."""

    DEFAULT_CSS = """
    StageCell { width: 1fr; height: 3; padding: 0 1 0 0; }
    StageCell > Label { width: 100%; text-wrap: nowrap; text-overflow: ellipsis; }
    StageCell > .stage-name { text-style: bold; }
    StageCell > ProgressBar { width: 100%; }
    StageCell > ProgressBar > Bar { width: 1fr; }
    StageCell.-unavailable > ProgressBar { display: none; }
    """

    def __init__(self, info: StageInfo, **kwargs):
        super().__init__(**kwargs)
        self.info = info
        self._shown: tuple | None = None
        self._drawn: tuple | None = None
        self._label: Label | None = None
        self._bar: ProgressBar | None = None

    def compose(self) -> ComposeResult:
        yield Label(self.info.name, classes="stage-name")
        self._label = Label("", classes="stage-state")
        self._bar = ProgressBar(total=1.0, show_eta=False, show_percentage=False)
        yield self._label
        yield self._bar

    def on_mount(self) -> None:
        if self._shown is not None:        # shown before its label and bar were composed
            self.show(*self._shown)

    def show(self, state: str, progress: float, message: str) -> None:
        shown = (state, progress, message)
        if shown == self._drawn:
            return                          # unchanged: nothing laid out or painted again
        self._shown = shown
        if self._label is None:
            return                          # not composed yet: on_mount shows it
        self._drawn = shown
        word = STATE_TEXT.get(state, state)
        text = Text(word, STAGE_STATE_STYLE.get(state, ""))
        if message and state not in (StageState.STORED,):
            text.append((" " if word else "") + message,
                        "dim" if word else STAGE_STATE_STYLE.get(state, ""))
        update_static(self._label, text)
        bar = self._bar
        done = 1.0 if state in StageState.GOOD else (0.0 if state == StageState.QUEUED
                                                       else float(progress or 0.0))
        bar.update(progress=min(1.0, max(0.0, done)))
        self.set_class(state == StageState.UNAVAILABLE, "-unavailable")


class FingerProgress(Horizontal):
    """A finger's label and one :class:`StageCell` per stage of the runner (a finger shown
    before its cells were composed is drawn once they are, as a cell does)."""

    DEFAULT_CSS = """
    FingerProgress { height: 4; border-bottom: solid $primary-background; }
    FingerProgress > .finger-name { width: 20; padding: 1 1 0 0; text-style: bold; }
    """

    def __init__(self, position: int, infos: list[StageInfo], **kwargs):
        super().__init__(**kwargs)
        self.position = position
        self.infos = infos
        self._shown: FingerState | None = None
        self._cells: dict[str, StageCell] = {}

    def compose(self) -> ComposeResult:
        yield Label(finger_label(self.position), classes="finger-name")
        for info in self.infos:
            self._cells[info.key] = StageCell(info, id=f"stage-{info.key}")
            yield self._cells[info.key]

    def on_mount(self) -> None:
        if self._shown is not None:
            self.show(self._shown)

    def show(self, finger: FingerState) -> None:
        self._shown = finger
        for key, state, progress, message in finger.stages:
            cell = self._cells.get(key)
            if cell is not None:
                cell.show(state, progress, message)
