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
            self.query_one("#summary-head", Static).update(head)
            self.query_one("#summary-table", Static).update("")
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
        self.query_one("#summary-head", Static).update(head)

        table = Table(header_style="bold", padding=(0, 1), expand=False)
        table.add_column("finger")
        for step in STEP_NAMES:
            table.add_column(step)
        table.add_column("processing")
        skips: list[tuple[int, str, str]] = []
        for p in snap.fingers:
            cells = []
            for view in snap.finger_steps(p):
                if view.status.value == "skipped":
                    cells.append(Text("skipped", "yellow"))
                    skips.append((p, view.step, view.reason or "no reason recorded"))
                    continue
                if view.status.value == "pending":
                    cells.append(Text("pending", "dim"))
                    continue
                report = state.quality.get(view.key)
                verdict = getattr(report, "verdict", None)
                text = Text("done", "green")
                if verdict == "retake":
                    text = Text("done, retake?", "bold red")
                if view.attempts > 1:
                    text.append(f" ×{view.attempts}", "")
                cells.append(text)
            finger = state.processing.get(p)
            if finger is None:
                proc = Text("not submitted", "dim")
            else:
                good = sum(s in ("done", "stored") for _k, s, _p, _m in finger.stages)
                avail = sum(s != "not-available" for _k, s, _p, _m in finger.stages)
                proc = Text(f"{good}/{avail} stages" + ("" if finger.finished else " …"),
                            "green" if finger.finished else "cyan")
            table.add_row(finger_label(p), *cells, proc)
        if skips:
            reasons = Text("Skipped:", "bold")
            for p, step, reason in skips:
                reasons.append(f"\n  {finger_label(p)} {step}: ")
                reasons.append(reason, "yellow")
            self.query_one("#summary-table", Static).update(Group(table, reasons))
        else:
            self.query_one("#summary-table", Static).update(table)
        self.query_one("#summary-export", Static).update(Text(state.export_text or ""))
