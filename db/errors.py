"""The db package's branch of the project's exception tree."""
from core.errors import FpstationError


class DatabaseError(FpstationError):
    """An error of the storage layer."""


class WriteConflictError(DatabaseError):
    """Concurrent writers kept conflicting (deadlock, serialization failure, a row inserted by
    another writer meanwhile): the unit of work was retried and gave up; nothing of it was kept."""
