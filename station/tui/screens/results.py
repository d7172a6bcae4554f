"""The results screen: per finger, the fusion error, pose angles with confidence, contactless
reprojection error, generic vs pose-aware scores and the templates' figures, with previews of
the unwrapped and registered images; a stage that is not available says so."""
from __future__ import annotations

from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Header, Label, OptionList, Static
from textual.widgets.option_list import Option

from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.state import StationState, finger_label
from station.tui.widgets.preview import Preview
from station.tui.widgets.redraw import set_display, update_built

__all__ = ["ResultsScreen"]

PREVIEWS = 4


class ResultsScreen(StationScreen):
    """Pick a finger on the left; its figures and images on the right."""

    BINDINGS = [
        Binding("escape", "app.show('capture')", "Capture"),
        Binding("ctrl+r", "reload", "Reload"),
    ]

    DEFAULT_CSS = """
    ResultsScreen #results-fingers { width: 26; border-right: solid $primary-background; }
    ResultsScreen #results-right { width: 1fr; padding: 0 1; }
    ResultsScreen #results-title { text-style: bold; }
    ResultsScreen #results-table { height: auto; }
    ResultsScreen #results-previews { height: auto; }
    ResultsScreen #results-previews Preview { width: 1fr; margin-right: 1; }
    """

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal():
            yield OptionList(id="results-fingers")
            with VerticalScroll(id="results-right"):
                yield Label("", id="results-title")
                yield Static(id="results-table")
                with Horizontal(id="results-previews"):
                    for i in range(PREVIEWS):
                        yield Preview(self.app.config.preview, "", id=f"result-image-{i}")
        yield KeyBar()

    @property
    def selected(self) -> int | None:
        fingers = self.query_one("#results-fingers", OptionList)
        if fingers.highlighted is None or fingers.option_count == 0:
            return None
        return int(fingers.get_option_at_index(fingers.highlighted).id)

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        fingers = self.query_one("#results-fingers", OptionList)
        if changed & {"session", "protocol", "processing"}:
            positions = list(state.protocol.fingers) if state.protocol is not None else []
            keep = self.selected
            ids = [str(p) for p in positions]
            current = [fingers.get_option_at_index(i).id for i in range(fingers.option_count)]
            if current != ids:
                fingers.clear_options()
                fingers.add_options([Option(finger_label(p), id=str(p)) for p in positions])
                if positions:
                    index = positions.index(keep) if keep in positions else 0
                    fingers.highlighted = index
            for p in positions:
                finger = state.processing.get(p)
                prompt = finger_label(p) + ("" if finger is None else
                                            ("  ✔" if finger.finished else "  …"))
                fingers.replace_option_prompt(str(p), prompt)
        position = self.selected
        if position is None:
            self.put("#results-title", "No session open.")
            self.put("#results-table", "")
            for i in range(PREVIEWS):
                set_display(self.query_one(f"#result-image-{i}", Preview), False)
            return
        report = state.reports.get(position)
        if report is None:
            self.app.load_report(position)
        self._draw(state, position, report)

    def on_option_list_option_highlighted(self, event: OptionList.OptionHighlighted) -> None:
        self.render_state(self.state, frozenset({"results"}))

    def action_reload(self) -> None:
        if self.selected is not None:
            self.app.load_report(self.selected, force=True)

    def _draw(self, state: StationState, position: int, report) -> None:
        finger = state.processing.get(position)
        title = Text(finger_label(position), "bold")
        if finger is None:
            title.append("   not processed yet (it is, once its six steps are finished)", "dim")
        elif not finger.finished:
            title.append("   processing…", "cyan")
        self.put("#results-title", title)
        if report is None:
            self.put("#results-table", Text("reading the results…", "dim"))
            images = ()
        else:
            update_built(self.query_one("#results-table", Static), tuple(report.rows),
                         lambda: _figures_table(report.rows))
            images = report.images
        for i in range(PREVIEWS):
            slot = self.query_one(f"#result-image-{i}", Preview)
            set_display(slot, i < len(images) or (i == 0 and report is not None))
            if i < len(images):
                name, array = images[i]
                slot.show(array, name)
            elif i == 0 and report is not None:
                slot.show(None, "no stored image yet")


def _figures_table(rows) -> Table:
    table = Table(box=None, padding=(0, 2), header_style="bold")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_column("")
    for row in rows:
        table.add_row(row.label, row.value, Text(row.note, "dim" if row.value != "-" else "yellow"))
    return table
