"""The FTIR contact sensor over USB: wire protocol, pyusb adapter (``usb://``) and emulator (``emu://contact``).

See docs/protocols/ftir-usb.md for the requests, the frame header and the fault scripts.
"""
