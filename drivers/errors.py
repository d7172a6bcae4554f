"""The drivers package's branch of the project's exception tree."""
from core.errors import FpstationError


class DriverError(FpstationError):
    """An error of a device adapter."""
