"""The db package's branch of the project's exception tree."""
from core.errors import FpstationError


class DatabaseError(FpstationError):
    """An error of the storage layer."""
