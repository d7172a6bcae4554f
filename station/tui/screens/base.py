"""The base of the station's screens: each renders the app's :class:`StationState` when it
changes (only the visible screen redraws; a screen redraws fully when it comes back)."""
from __future__ import annotations

from textual import events
from textual.screen import Screen
from textual.widgets import Static

from station.tui.state import PARTS, StationState
from station.tui.widgets.redraw import update_static

__all__ = ["StationScreen"]


class StationScreen(Screen):
    """A screen that draws from ``app.state``; subclasses implement :meth:`render_state`.

    Coming back (F2-F6) restyles the screen's widgets only when something they are styled by
    changed while it was away (the CSS, the theme, the app's classes and pseudo-classes):
    Textual restyles every widget of a screen each time it is switched to, which was the
    largest part of a screen switch (``benchmarks/tui_latency.py``, docs/tui.md). A widget
    whose own classes change while its screen is away is restyled by Textual at once.
    """

    _styled_as: tuple | None = None

    @property
    def state(self) -> StationState:
        return self.app.state

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        """Redraw what depends on the ``changed`` parts of ``state`` (UI thread)."""

    def put(self, selector: str, content) -> bool:
        """Show ``content`` in the Static ``selector`` unless it shows it already (an update
        lays out and paints the screen again: ``widgets/redraw.py``)."""
        return update_static(self.query_one(selector, Static), content)

    def _style_inputs(self) -> tuple:
        """What the screen's styles depend on beyond its own widgets."""
        app = self.app
        return (app._css_update_count, id(app.stylesheet), frozenset(app.classes),
                frozenset(app.get_pseudo_classes()), app.theme)

    # Textual calls the handlers of every class of the MRO, this one before Screen's, which
    # restyles the whole screen when ``refresh_styles`` is set.
    def _on_screen_resume(self, event: events.ScreenResume) -> None:
        if self._styled_as is not None and self._styled_as == self._style_inputs():
            event.refresh_styles = False
        self.render_state(self.state, frozenset(PARTS))

    def on_screen_suspend(self) -> None:
        self._styled_as = self._style_inputs()

    def on_mount(self) -> None:
        self.render_state(self.state, frozenset(PARTS))
