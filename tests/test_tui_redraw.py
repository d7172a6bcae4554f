"""What keeps the station's UI thread light: widgets updated only when their content changes,
rich tables laid out once per width, screens not restyled when they come back unless their
styles' inputs changed, full garbage collections kept short (benchmarks/tui_latency.py)."""
from __future__ import annotations

import asyncio
import gc
import weakref

from rich.console import Console
from rich.table import Table
from rich.text import Text
from textual.app import App
from textual.widgets import Static

from station.tui import collector
from station.tui.screens.base import StationScreen
from station.tui.widgets.redraw import Rendered, update_built, update_static


class CountingStatic(Static):
    updates = 0

    def update(self, content="", *, layout=True):
        self.updates += 1
        super().update(content, layout=layout)


def _in_app(check):
    app = App()

    async def run():
        async with app.run_test() as pilot:
            widget = CountingStatic()
            await app.screen.mount(widget)
            result = check(widget)
            await pilot.pause()
            return result

    return asyncio.run(run())


def test_update_static_skips_the_same_content_and_not_a_changed_style():
    def check(w):
        counts = []
        for content in ("a", "a", Text("a", "bold"), Text("a", "bold"), Text("a", "red"),
                        Text.assemble("a", ("b", "red")), Text.assemble("a", ("b", "red")),
                        Text.assemble("a", ("b", "green")), "a"):
            update_static(w, content)
            counts.append(w.updates)
        return counts

    # a str then the same str; Text "a" bold (new type), same; red base style (same
    # characters, ==-equal for rich); spans; same; other span style; back to the str
    assert _in_app(check) == [1, 1, 2, 2, 3, 4, 4, 5, 6]


def test_update_built_builds_only_for_a_new_key():
    def check(w):
        built = []

        def build(n):
            built.append(n)
            table = Table()
            table.add_column("n")
            table.add_row(str(n))
            return table

        for n in (1, 1, 2, 2, 1):
            update_built(w, ("rows", n), lambda n=n: build(n))
        return built, w.updates

    assert _in_app(check) == ([1, 2, 1], 3)


class CountingTable(Table):
    renders = 0

    def __rich_console__(self, console, options):
        self.renders += 1
        return super().__rich_console__(console, options)


def _table() -> CountingTable:
    table = CountingTable(box=None, padding=(0, 1), show_header=True, header_style="bold")
    for name in ("figure", "value", "needs"):
        table.add_column(name, justify="right" if name != "figure" else "left")
    table.add_row("roll_contact_to_scan", "0.3925 of the scanned pad area",
                  Text("≥ 0.27 of the scanned pad area", "green"))
    table.add_row("points", "31,200 points", "≥ 20000 points")
    return table


def test_rendered_draws_what_rich_draws_and_lays_the_table_out_once_per_width():
    console = Console(width=80, record=True, file=open("/dev/null", "w"), color_system="truecolor")
    wrapped = _table()
    rendered = Rendered(wrapped)
    for width in (57, 30, 57, 30, 120, 57):
        options = console.options.update_width(width)
        expected = console.render_lines(_table(), options)           # rich's own layout
        assert console.render_lines(rendered, options) == expected, width
    assert wrapped.renders == 3                                      # widths 57, 30, 120


def test_a_frozen_cycle_is_kept_until_collect_all():
    class Node:
        pass

    collector.install()
    try:
        node = Node()
        node.self = node                     # a cycle: only the collector frees it
        ref = weakref.ref(node)
        gc.collect()                         # a full collection: the survivors are frozen
        assert gc.get_freeze_count() > 0
        del node
        gc.collect()
        assert ref() is not None             # frozen: not looked at
        collector.collect_all()
        assert ref() is None
    finally:
        collector.uninstall()
    assert gc.get_freeze_count() == 0 and collector._freeze_after_full not in gc.callbacks


class Panel(StationScreen):
    DEFAULT_CSS = "Panel Static { background: $primary; }"

    def compose(self):
        yield Static("panel", id="panel")


class TwoScreens(App):
    state = None

    def on_mount(self):
        self.install_screen(Panel(), "a")
        self.install_screen(Panel(), "b")
        self.push_screen("a")


def test_a_screen_coming_back_is_restyled_only_when_its_styles_inputs_changed():
    app = TwoScreens()

    async def run():
        async with app.run_test() as pilot:
            await pilot.pause()
            a, b = app.get_screen("a"), app.get_screen("b")
            restyled = []
            for screen in (a, b):
                original = screen.update_node_styles
                screen.update_node_styles = (lambda s=screen, o=original, **kw:
                                             (restyled.append(s), o(**kw))[1])
            for name in ("b", "a", "b", "a"):
                app.switch_screen(name)
                await pilot.pause()
            plain = [s is b for s in restyled]
            restyled.clear()
            app.theme = "textual-light" if app.theme != "textual-light" else "nord"
            await pilot.pause()                     # a is shown: Textual restyles it
            restyled.clear()
            app.switch_screen("b")                  # b was away when the theme changed
            await pilot.pause()
            colour = b.query_one("#panel").styles.background
            expected = app.current_theme.primary
            return plain, [s is b for s in restyled], colour, expected

    plain, after_theme, colour, expected = asyncio.run(run())
    assert plain == [True]                # b's first showing only, never again
    assert after_theme == [True]          # b restyled: the theme changed while it was away
    assert colour.hex.lower() == expected.lower()


def test_throttle_draws_at_most_once_per_interval_with_every_part_noted():
    from station.tui.widgets.redraw import Throttle
    app = App()
    drawn: list[tuple[float, frozenset]] = []

    async def run():
        async with app.run_test() as pilot:
            loop = asyncio.get_running_loop()
            throttle = Throttle(app, 0.1, lambda parts: drawn.append((loop.time(), parts)))
            start = loop.time()
            for i in range(30):                          # 30 progress notes in 0.3 s
                throttle.note(frozenset({"processing"} if i % 2 else {"results"}))
                await asyncio.sleep(0.01)
            await pilot.pause(0.25)
            return start

    start = asyncio.run(run())
    times = [t - start for t, _ in drawn]
    assert 2 <= len(drawn) <= 5, times
    assert all(b - a >= 0.09 for a, b in zip(times, times[1:])), times
    assert set().union(*(p for _, p in drawn)) == {"processing", "results"}
    assert times[-1] >= 0.3             # the last notes were drawn after they were noted
