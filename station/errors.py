"""The station package's branch of the project's exception tree."""
from core.errors import FpstationError


class StationError(FpstationError):
    """An error of the application layer (configuration, command-line use, protocol)."""


class UsageError(StationError):
    """The command line asks for something that cannot be done; the message says what to change."""
