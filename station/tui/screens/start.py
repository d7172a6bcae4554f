"""The start screen: the operator, the station's configuration, the device list with live state
and the lost/restored events; from here a new session starts or an unfinished one resumes."""
from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Header, Input, Label, Static

from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.state import StationState
from station.tui.widgets.panels import DeviceEvents, DeviceTable

__all__ = ["StartScreen"]


class StartScreen(StationScreen):
    """Operator, configuration, devices; ``n`` new session, ``r`` resume."""

    BINDINGS = [
        Binding("ctrl+n", "app.new_session", "New session"),
        Binding("ctrl+r", "app.offer_resume", "Resume"),
    ]

    DEFAULT_CSS = """
    StartScreen #start-body { padding: 1 2; }
    StartScreen .section { text-style: bold; margin-top: 1; }
    StartScreen #operator-row { height: 3; }
    StartScreen #operator-row Label { padding: 1 1 0 0; width: 12; }
    StartScreen #operator { width: 40; }
    StartScreen #devices { height: auto; max-height: 8; }
    StartScreen #events { height: auto; max-height: 7; }
    StartScreen #start-buttons { height: 3; margin-top: 1; }
    StartScreen #start-buttons Button { margin-right: 2; }
    """

    def compose(self) -> ComposeResult:
        yield Header()
        with Vertical(id="start-body"):
            with Horizontal(id="operator-row"):
                yield Label("Operator")
                yield Input(self.app.config.operator, placeholder="your name or operator code",
                            id="operator")
            yield Label("Station", classes="section")
            yield Static(id="station-info")
            yield Label("Devices", classes="section")
            yield DeviceTable(id="devices")
            yield Label("Device events", classes="section")
            yield DeviceEvents(id="events")
            with Horizontal(id="start-buttons"):
                yield Button("New session", variant="primary", id="new")
                yield Button("Resume a session", id="resume")
        yield KeyBar()

    @property
    def operator(self) -> str:
        return self.query_one("#operator", Input).value.strip()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id == "operator":
            self.app.action_new_session()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "new":
            self.app.action_new_session()
        elif event.button.id == "resume":
            self.app.action_offer_resume()

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        if "devices" in changed:
            self.query_one(DeviceTable).show(state)
            self.query_one(DeviceEvents).show(state)
        if changed & {"session", "devices", "phone"}:
            cfg = self.app.config
            text = Text()
            text.append(f"{cfg.station_name}", "bold")
            text.append(f"   configuration: {cfg.config_source or 'given by the caller'}\n")
            text.append(f"sessions: {self.app.sessions_root}\n")
            text.append(f"database: {state.database or 'connecting…'}")
            self.put("#station-info", text)
