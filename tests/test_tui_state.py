"""The station TUI's state without Textual: which parts a change touches (the screens redraw
only those)."""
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
