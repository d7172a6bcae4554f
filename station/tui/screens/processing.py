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

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="processing-head")
        yield VerticalScroll(id="queue")
        yield Static(id="stage-notes")
        yield KeyBar()

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        if not changed & {"processing", "session"}:
            return
        infos = self.app.stage_infos
        queue = self.query_one("#queue", VerticalScroll)
        rows = {row.position: row for row in queue.query(FingerProgress)}
        for position in sorted(state.processing):
            if position not in rows:
                row = FingerProgress(position, infos, id=f"finger-{position}")
                queue.mount(row)
                rows[position] = row
        for position, row in rows.items():
            finger = state.processing.get(position)
            if finger is None:
                row.remove()
            else:
                row.show(finger)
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
        self.query_one("#processing-head", Static).update(head)
        notes = [f"{i.name}: {i.note}" for i in infos if not i.available]
        self.query_one("#stage-notes", Static).update(
            Text("Stages " + "; ".join(notes) + "." if notes else ""))
