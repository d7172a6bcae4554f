"""Widget updates that happen only when what a widget shows changes: Textual lays out and
redraws a Static on every ``update()``, also with the same content (benchmarks/tui_latency.py).

A screen redraws from the whole state when it comes back and on every notification; with
these helpers only the widgets whose content changed are measured and painted again.
"""
from __future__ import annotations

from typing import Any, Callable

from rich.console import Console, ConsoleOptions, RenderableType, RenderResult
from rich.measure import Measurement
from rich.segment import Segment
from rich.text import Text
from textual.message_pump import MessagePump
from textual.widget import Widget
from textual.widgets import Static

__all__ = ["update_static", "update_built", "set_display", "Rendered", "Throttle"]

_NOTHING = object()
_ATTRIBUTE = "_station_shown"


def update_static(widget: Static, content: Any) -> bool:
    """Show ``content`` (a str or a rich Text, compared by value) unless ``widget`` already
    shows it; True when it was updated."""
    key = _text_key(content) if isinstance(content, Text) else content
    if _same(getattr(widget, _ATTRIBUTE, _NOTHING), key):
        return False
    widget.update(content)
    setattr(widget, _ATTRIBUTE, key)
    return True


def update_built(widget: Static, key: Any, build: Callable[[], RenderableType]) -> bool:
    """Show ``build()`` unless ``widget`` shows what was built for an equal ``key`` (for
    renderables that do not compare, such as rich Tables, which are costly to lay out: the
    renderable is shown as :class:`Rendered`, laid out once per width)."""
    if _same(getattr(widget, _ATTRIBUTE, _NOTHING), ("built", key)):
        return False
    content = build()
    widget.update(content if isinstance(content, (str, Text)) else Rendered(content))
    setattr(widget, _ATTRIBUTE, ("built", key))
    return True


def set_display(widget: Widget, shown: bool) -> None:
    """Show or hide ``widget`` (a layout happens only when this changes it)."""
    if widget.display != shown:
        widget.display = shown


class Rendered:
    """A rich renderable rendered once per width: Textual renders a Static's content to find
    its height, again to paint it and again after each layout; a rich Table recomputes its
    column widths (measuring every cell) each time."""

    def __init__(self, renderable: RenderableType):
        self.renderable = renderable
        self._segments: dict[tuple, list[Segment]] = {}
        self._measures: dict[tuple, Measurement] = {}

    @staticmethod
    def _options_key(o: ConsoleOptions) -> tuple:
        return (o.size, o.min_width, o.max_width, o.height, o.max_height, o.ascii_only,
                o.encoding, o.legacy_windows, o.is_terminal, o.justify, o.overflow,
                o.no_wrap, o.highlight, o.markup)

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        key = self._options_key(options)
        segments = self._segments.get(key)
        if segments is None:
            segments = self._segments[key] = list(console.render(self.renderable, options))
        return segments

    def __rich_measure__(self, console: Console, options: ConsoleOptions) -> Measurement:
        key = self._options_key(options)
        if key not in self._measures:
            self._measures[key] = Measurement.get(console, options, self.renderable)
        return self._measures[key]


class Throttle:
    """Calls ``draw(parts)`` at most once every ``interval`` seconds, with the union of the
    parts noted since the last call (the first note waits ``interval`` too)."""

    def __init__(self, pump: MessagePump, interval: float,
                 draw: Callable[[frozenset[str]], None]):
        self.pump, self.interval, self.draw = pump, interval, draw
        self._parts: frozenset[str] = frozenset()
        self._timer = None

    def note(self, parts: frozenset[str]) -> None:
        self._parts |= parts
        if self._timer is None and self._parts:
            self._timer = self.pump.set_timer(self.interval, self._fire)

    def _fire(self) -> None:
        self._timer = None
        parts, self._parts = self._parts, frozenset()
        self.draw(parts)


def _text_key(text: Text) -> tuple:
    """Everything a rich Text draws (its ``==`` compares the characters and spans only)."""
    return ("text", text.plain, tuple(text.spans), str(text.style), text.justify,
            text.overflow, text.no_wrap, text.end)


def _same(a: Any, b: Any) -> bool:
    if a is b:
        return True
    if type(a) is not type(b):
        return False
    try:
        return bool(a == b)
    except Exception:          # a value that does not compare (an array): treated as new
        return False
