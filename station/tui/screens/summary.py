"""The session summary: every finger's steps (done, skipped with the reason, retakes, the
quality verdict), its processing, and the export of the subject's records."""
from __future__ import annotations

from rich.console import Group
from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, Header, Static

from station.protocol import STEP_NAMES
from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.widgets.redraw import update_built
from station.tui.state import StationState, finger_label

__all__ = ["SummaryScreen"]


class SummaryScreen(StationScreen):
    """What was captured and processed; export; finish the session."""

    BINDINGS = [
        Binding("escape", "app.show('capture')", "Capture"),
        Binding("e", "app.export", "Export"),
        Binding("f", "app.finish_session", "Finish session"),
        Binding("N", "app.next_subject", "Next subject"),
    ]

    DEFAULT_CSS = """
    SummaryScreen #summary-body { padding: 0 1; }
    SummaryScreen #summary-head { height: auto; margin-bottom: 1; }
    SummaryScreen #summary-export { height: auto; margin-top: 1; }
    SummaryScreen #summary-buttons { height: 3; margin-top: 1; }
    SummaryScreen #summary-buttons Button { margin-right: 2; }
    """

    def compose(self) -> ComposeResult:
        yield Header()
        with VerticalScroll(id="summary-body"):
            yield Static(id="summary-head")
            yield Static(id="summary-table")
            yield Static(id="summary-export")
            with Horizontal(id="summary-buttons"):
                yield Button("Export", id="export")
                yield Button("Finish session", variant="primary", id="finish")
                yield Button("Next subject", id="next")
        yield KeyBar()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        action = {"export": self.app.action_export, "finish": self.app.action_finish_session,
                  "next": self.app.action_next_subject}[event.button.id]
        action()

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        if not changed & {"session", "protocol", "processing", "capture", "export"}:
            return
        snap, session = state.protocol, state.session
        head = Text()
        if snap is None or session is None:
            head.append("No session open.", "dim")
            self.put("#summary-head", head)
            self.put("#summary-table", "")
            return
        head.append(f"Subject {snap.subject}", "bold")
        head.append(f"   session {session.session_id}\n")
        head.append(f"{snap.done} steps done, {snap.skipped} skipped, "
                    f"{snap.total - snap.done - snap.skipped} pending of {snap.total}")
        if session.finished:
            head.append("   ·   finished", "green")
        elif snap.complete:
            head.append("   ·   every step captured or skipped: finish the session (f)", "cyan")
        head.append(f"\nfolder {session.folder}", "dim")
        self.put("#summary-head", head)

        rows: list[tuple] = []
        skips: list[tuple[int, str, str]] = []
        for p in snap.fingers:
            cells = []
            for view in snap.finger_steps(p):
                if view.status.value == "skipped":
                    cells.append(("skipped", "yellow"))
                    skips.append((p, view.step, view.reason or "no reason recorded"))
                    continue
                if view.status.value == "pending":
                    cells.append(("pending", "dim"))
                    continue
                report = state.quality.get(view.key)
                verdict = getattr(report, "verdict", None)
                cell = ("done, retake?", "bold red") if verdict == "retake" else ("done", "green")
                cells.append(cell + ((f" ×{view.attempts}",) if view.attempts > 1 else ()))
            finger = state.processing.get(p)
            if finger is None:
                proc = ("not submitted", "dim")
            else:
                good = sum(s in ("done", "stored") for _k, s, _p, _m in finger.stages)
                avail = sum(s != "not-available" for _k, s, _p, _m in finger.stages)
                proc = (f"{good}/{avail} stages" + ("" if finger.finished else " …"),
                        "green" if finger.finished else "cyan")
            rows.append((finger_label(p), tuple(cells), proc))
        update_built(self.query_one("#summary-table", Static), (tuple(rows), tuple(skips)),
                     lambda: _steps_table(rows, skips))
        self.put("#summary-export", Text(state.export_text or ""))


def _steps_table(rows, skips):
    """The summary's table: a finger per row, its steps' status and its processing; the skip
    reasons below. ``rows``: (finger, ((text, style[, attempts]), ...), (text, style))."""
    table = Table(header_style="bold", padding=(0, 1), expand=False)
    table.add_column("finger")
    for step in STEP_NAMES:
        table.add_column(step)
    table.add_column("processing")
    for label, cells, proc in rows:
        texts = []
        for cell in cells:
            text = Text(cell[0], cell[1])
            if len(cell) > 2:
                text.append(cell[2], "")
            texts.append(text)
        table.add_row(label, *texts, Text(*proc))
    if not skips:
        return table
    reasons = Text("Skipped:", "bold")
    for p, step, reason in skips:
        reasons.append(f"\n  {finger_label(p)} {step}: ")
        reasons.append(reason, "yellow")
    return Group(table, reasons)
