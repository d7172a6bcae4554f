"""The serial structured-light scanner: wire protocol, pyserial adapter and pty emulator.

``serial:///dev/ttyUSB0?baud=921600`` opens the real device, ``emu://scanner?seed=3`` the emulator.
"""
