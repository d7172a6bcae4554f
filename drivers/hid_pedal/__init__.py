"""The foot pedal over HID: report format and debouncing, hidapi adapter (``hid://``), emulator (``emu://pedal``).

See docs/protocols/pedal-hid.md for the report layout, the debouncing rule and the fault scripts.
"""
