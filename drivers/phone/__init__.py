"""The phone camera as an HTTP endpoint served by the station: upload checks, server, adapter, emulator.

See docs/protocols/phone-upload.md for the routes, the token, the limits and the status codes.
"""
