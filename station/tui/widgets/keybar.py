"""The key bar at the bottom of each screen: the screen's keys and what they do, drawn as one
line of text (Textual's Footer rebuilds a widget per key on every screen switch and focus
change, which was most of the cost of a key press: benchmarks/tui_latency.py)."""
from __future__ import annotations

from dataclasses import replace

from rich.text import Text
from textual.widgets import Static

__all__ = ["KeyBar"]


class KeyBar(Static):
    """``key description`` for every shown binding of the screen (its own first, then the
    app's), and the command palette's key at the right. Drawn when the screen is mounted and
    whenever it comes back (bindings do not change while a screen is shown)."""

    DEFAULT_CSS = """
    KeyBar { dock: bottom; height: 1; background: $footer-background; padding: 0 1; }
    """

    def on_mount(self) -> None:
        self.draw()

    def on_resize(self, _event) -> None:
        self.draw()

    def draw(self) -> None:
        app = self.app
        variables = app.theme_variables
        key_style = f"bold {variables.get('footer-key-foreground', '')}".strip()
        text = Text(no_wrap=True, overflow="ellipsis")
        seen: set[str] = set()
        bindings = [b for b in self.screen.BINDINGS] + [b for b in app.BINDINGS]
        for binding in bindings:
            if isinstance(binding, tuple) or not binding.show or binding.action in seen:
                continue
            seen.add(binding.action)
            if text:
                text.append("  ")
            first = binding.key.split(",")[0].strip()      # "f1,question_mark": f1
            text.append(app.get_key_display(replace(binding, key=first)), key_style)
            text.append(f" {binding.description}")
        width = self.size.width or app.size.width
        palette = Text.assemble(("^p", key_style), " palette")
        room = max(0, width - 2 - len(palette) - 1)
        if len(text) > room:
            text.truncate(room, overflow="ellipsis")
        text.pad_right(room - len(text) + 1)
        text.append_text(palette)
        self.update(text)
