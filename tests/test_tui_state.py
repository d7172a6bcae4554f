"""The station TUI without a running app: which parts of the state a change touches (the
screens redraw only those), and what the error modal says of an unexpected exception."""
from __future__ import annotations

from drivers.base import DeviceState
from station.capture import DeviceStatus
from station.tui.state import StationState


def statuses(scanner: DeviceState = DeviceState.READY) -> dict:
    return {"scanner": DeviceStatus("scanner", "replay://scan", scanner, None, 0, None),
            "contact": DeviceStatus("contact", "replay://contact", DeviceState.READY, None, 0,
                                    None)}


def test_device_list_redraws_only_when_it_changes():
    state = StationState()
    assert state.devices_opening
    assert state.set_devices(statuses()) == {"devices"}
    assert not state.devices_opening
    assert state.set_devices(statuses()) == frozenset()          # the 2-s refresh, unchanged
    assert state.set_devices(statuses(DeviceState.LOST)) == {"devices"}
    assert state.devices["scanner"].state == "lost"
    assert StationState().set_devices({}) == {"devices"}         # none configured: opened
    assert state.set_phone_url("http://x/?token=t") == {"phone"}
    assert state.set_phone_url("http://x/?token=t") == frozenset()


def test_unexpected_error_keeps_what_to_do():
    """The modal shows a message's first sentence: the advice after a long exception text
    (several sentences) must still be in it."""
    from station.tui.app import _failure
    from station.tui.screens.modals import ErrorModal

    advice = "note what you did and tell the station's maintainer (the log has the details)"
    error = ValueError("The frame has the wrong shape for this sensor. Expected (480, 640).")
    shown = ErrorModal("Something went wrong", _failure(error, advice)).text
    assert shown == ("ValueError: The frame has the wrong shape for this sensor; "
                     f"{advice}.")
    assert ErrorModal("t", _failure(RuntimeError(), advice)).text == f"RuntimeError; {advice}."


def test_unreadable_results_are_shown_once_with_what_to_do():
    """A finger's results that cannot be read become a report saying so (the results screen
    then shows it instead of reading again, and notifying again, at every redraw)."""
    from types import SimpleNamespace

    from station.tui.app import StationApp

    calls = []
    app = SimpleNamespace(database=object(), stage_infos=(),       # no read_session: it fails
                          call_from_thread=lambda f, *a, **k: calls.append((f, a, k)))
    app.notify, app._report_read = "notify", "report_read"
    StationApp._read_report.__wrapped__(app, 2, "session-1")
    (notify, (text,), _), (read, (position, uid, report), _) = calls
    assert notify == "notify" and text.startswith("Results of 02 right index cannot be read")
    assert "Ctrl+R" in text
    assert read == "report_read" and (position, uid) == (2, "session-1")
    assert report.position == 2 and len(report.rows) == 1
    assert report.rows[0].value == "-" and "Ctrl+R" in report.rows[0].note
