"""The station TUI's widgets in a bare Textual app."""
from __future__ import annotations

import asyncio

from textual.app import App

from station.pipeline import STAGE_ORDER, FingerState, stage_infos
from station.tui.widgets.progress import FingerProgress, StageCell


def test_finger_row_shown_before_it_is_composed_draws_its_stages():
    infos = stage_infos(STAGE_ORDER)
    finger = FingerState("s", 2, tuple(
        (i.key, "running" if i.available else "not-available", 0.5, "halfway") for i in infos))
    app = App()

    async def run():
        async with app.run_test() as pilot:
            row = FingerProgress(2, infos, id="finger-2")
            app.screen.mount(row)
            row.show(finger)                       # as the processing screen does at once
            await pilot.pause(0.2)
            return [str(row.query_one(f"#stage-{i.key}", StageCell).query_one(".stage-state")
                        .render()) for i in infos if i.available]

    shown = asyncio.run(run())
    assert shown and all(text == "running halfway" for text in shown), shown
