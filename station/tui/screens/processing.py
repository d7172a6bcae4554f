"""The processing queue: per finger and per stage progress bars, live while the next finger is
being captured (the stages run in the runner's worker processes)."""
from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.widgets import Header, Static

from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.state import StationState
from station.tui.widgets.progress import FingerProgress

__all__ = ["ProcessingScreen"]


class ProcessingScreen(StationScreen):
    """Every submitted finger of the session with its stages."""

    BINDINGS = [
        Binding("escape", "app.show('capture')", "Capture"),
        Binding("x", "app.cancel_processing", "Cancel processing"),
    ]

    DEFAULT_CSS = """
    ProcessingScreen #processing-head { height: auto; padding: 0 1; background: $boost; }
    ProcessingScreen #queue { padding: 0 1; }
    ProcessingScreen #stage-notes { padding: 0 1; color: $text-muted; height: auto; }
    """

    def sync_rows(self, state: StationState) -> dict[int, FingerProgress]:
        """A row for every submitted finger (mounted as the finger is submitted, also while
        the screen is away, so that switching here does not build them), none for others."""
        queue = self.query_one("#queue", VerticalScroll)
        rows = {row.position: row for row in queue.children if isinstance(row, FingerProgress)}
        for position in sorted(set(rows) - set(state.processing)):
            rows.pop(position).remove()
        for position in sorted(set(state.processing) - set(rows)):
            rows[position] = FingerProgress(position, self.app.stage_infos,
                                            id=f"finger-{position}")
            queue.mount(rows[position])
        return rows

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="processing-head")
        yield VerticalScroll(id="queue")
        yield Static(id="stage-notes")
        yield KeyBar()

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        if not changed & {"processing", "session"}:
            return
        for position, row in self.sync_rows(state).items():
            row.show(state.processing[position])
        active = state.processing_active()
        head = Text()
        if not state.processing:
            head.append("No finger submitted yet: a finger is processed as soon as its six steps "
                        "are captured or skipped.", "dim")
        else:
            head.append(f"{len(state.processing)} finger(s) submitted, ")
            head.append(f"{len(active)} processing" if active else "all finished",
                        "cyan" if active else "green")
            head.append(f"   ·   {self.app.worker_processes} worker process(es)")
        self.put("#processing-head", head)
        notes = [f"{i.name}: {i.note}" for i in self.app.stage_infos if not i.available]
        self.put("#stage-notes", Text("Stages " + "; ".join(notes) + "." if notes else ""))
