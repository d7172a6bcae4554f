"""The installed fpstation version, for manifests, pipeline-run records and reports."""
from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("fpstation")
except metadata.PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"
