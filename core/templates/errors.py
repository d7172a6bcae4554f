"""Errors raised when reading or writing finger-minutiae records (ISO 19794-2, ANSI 378).

All of them derive from :class:`TemplateError`, itself an :class:`core.errors.InputError`.
"""
from __future__ import annotations

from core.errors import InputError


class TemplateError(InputError):
    """A finger-minutiae record cannot be read or written."""


class TemplateFormatError(TemplateError):
    """The bytes are not a valid record: wrong magic or version, inconsistent lengths or fields."""


class TruncatedTemplateError(TemplateFormatError):
    """The record is shorter than its header or its content says it should be.

    Parameters
    ----------
    expected : int
        Number of bytes the record needs (its declared length, or the bytes needed to read the
        field that ran past the end).
    found : int
        Number of bytes actually present.
    what : str
        What was being read when the data ran out (e.g. ``"the minutiae of view 2"``).
    """

    def __init__(self, expected: int, found: int, what: str = "the record") -> None:
        self.expected = int(expected)
        self.found = int(found)
        self.what = what
        super().__init__(
            f"template is truncated: {what} needs {self.expected} bytes but only "
            f"{self.found} were found ({self.expected - self.found} missing); the file was cut "
            f"short, copy or export it again")


class EmptyTemplateError(TruncatedTemplateError):
    """The record has no bytes at all (a truncation to nothing: ``found`` is 0)."""

    def __init__(self, expected: int) -> None:
        super().__init__(expected, 0, "the record")
        self.args = ("the template is empty (0 bytes), not a finger-minutiae record; the file "
                     "was not written or was cut to nothing, copy or export it again",)


class TemplateValueError(TemplateError):
    """A template cannot be encoded: a field is out of the range the target format allows."""
