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
