"""The project's exception tree: one root error, and the core package's branch of it.

Every package (drivers, db, station) roots its own errors in :class:`FpstationError`.
"""
from __future__ import annotations


class FpstationError(Exception):
    """Root of every error fpstation raises on purpose; its message says what to do."""


class CoreError(FpstationError):
    """An error raised by the numerical core."""


class InputError(CoreError, ValueError):
    """Input data that cannot be used (malformed, empty, out of range)."""


class PointCloudError(InputError):
    """A point cloud is malformed: wrong shape, non-finite coordinates, no points, bad units."""


class PointCloudFormatError(PointCloudError):
    """A point-cloud file cannot be read: truncated, unknown format, inconsistent header."""


class ImageError(InputError):
    """An image is malformed: wrong dtype or shape, unreadable file, unknown resolution."""


class ImageFormatError(ImageError):
    """An image file cannot be read or written in the requested format."""


class SessionError(CoreError):
    """A recorded session cannot be read or written."""


class SessionFormatError(SessionError):
    """The session manifest is malformed or has a format version this code does not know."""


class SessionIntegrityError(SessionError):
    """A session file is missing or its content does not match the hash in the manifest."""


class OutputError(CoreError, OSError):
    """A file or folder cannot be written (permission, no such folder, a folder in the way, disk
    full); the message names the path the user gave."""


class PipelineError(CoreError):
    """A pipeline stage could not produce a result from valid input (e.g. too few minutiae)."""
