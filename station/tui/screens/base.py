"""The base of the station's screens: each renders the app's :class:`StationState` when it
changes (only the visible screen redraws; a screen redraws fully when it comes back)."""
from __future__ import annotations

from textual.screen import Screen

from station.tui.state import PARTS, StationState

__all__ = ["StationScreen"]


class StationScreen(Screen):
    """A screen that draws from ``app.state``; subclasses implement :meth:`render_state`."""

    @property
    def state(self) -> StationState:
        return self.app.state

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        """Redraw what depends on the ``changed`` parts of ``state`` (UI thread)."""

    def on_screen_resume(self) -> None:
        self.render_state(self.state, frozenset(PARTS))

    def on_mount(self) -> None:
        self.render_state(self.state, frozenset(PARTS))
