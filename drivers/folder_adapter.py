"""Folder adapter: a scanner whose vendor software exports PLY/STL/OBJ files into a directory.

``folder:///srv/scanner-export?formats=ply,stl,obj&settle_s=0.5&poll_s=0.1&existing=skip
&give_up_s=30&timeout=60``: each capture waits for a new file, until its size has been stable
for ``settle_s`` and it parses, and returns it as PLY (STL and OBJ are converted; PLY is kept).
"""
from __future__ import annotations

import errno
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from core.capture import DeviceIdentity, sha256_bytes
from core.errors import InputError
from drivers.base import Scanner3D, ScanResult
from drivers.errors import (DeviceDisconnectedError, DevicePermissionError, DeviceStateError,
                            DeviceTimeoutError, DeviceUnavailableError, DeviceURLError,
                            ProtocolError)
from drivers.url import DeviceURL, Option

FORMATS = {"ply": ".ply", "stl": ".stl", "obj": ".obj"}

FOLDER_OPTIONS = (
    Option("formats", str, "ply,stl,obj", help="comma-separated: ply, stl, obj"),
    Option("settle_s", float, 0.5, minimum=0.0, help="size unchanged this long = written"),
    Option("poll_s", float, 0.1, minimum=0.001, maximum=10.0, help="directory poll period"),
    Option("existing", str, "skip", choices=("skip", "import"),
           help="files present at open: skip them, or import them first"),
    Option("give_up_s", float, 30.0, minimum=0.0,
           help="a stable file that still does not parse after this long is refused"),
    Option("timeout", float, 60.0, minimum=0.001),
    Option("serial", str, None, help="serial number to report (the vendor's scanner)"),
    Option("model", str, "vendor scanner (folder export)"),
)


class ExportFileError(ProtocolError):
    """A file in the export folder is not a readable point cloud (named in the message)."""


@dataclass
class _Watch:
    size: int
    mtime_ns: int
    since: float          # monotonic time the size was first seen at this value


class FolderScanner(Scanner3D):
    """Imports point-cloud files that the vendor's software writes into ``folder``."""

    def __init__(self, folder: str | os.PathLike, *, url: str = "", formats=("ply", "stl", "obj"),
                 settle_s: float = 0.5, poll_s: float = 0.1, existing: str = "skip",
                 give_up_s: float = 30.0, timeout: float = 60.0, serial: str | None = None,
                 model: str = "vendor scanner (folder export)",
                 clock=time.monotonic):
        super().__init__(url or f"folder://{folder}", timeout=timeout)
        self.folder = Path(folder)
        unknown = [f for f in formats if f not in FORMATS]
        if unknown or not formats:
            raise DeviceURLError(f"{self.url}: formats must be among {', '.join(FORMATS)}, got "
                                 f"{','.join(formats) or 'none'}")
        self.formats = tuple(formats)
        self.settle_s, self.poll_s, self.give_up_s = settle_s, poll_s, give_up_s
        self.existing = existing
        self.serial = serial
        self.model = model
        self.clock = clock
        self._seen: set[str] = set()
        self._watch: dict[str, _Watch] = {}
        self._cancel = threading.Event()

    def _open(self) -> None:
        self._cancel.clear()
        try:
            st = self.folder.stat()
        except FileNotFoundError:
            raise DeviceUnavailableError(f"{self.url}: folder {self.folder} does not exist; "
                                         "create it or point the vendor export there") from None
        except PermissionError:
            raise DevicePermissionError(f"{self.url}: no permission to read {self.folder}; give "
                                        "the station's user read access to it") from None
        if not self.folder.is_dir():
            raise DeviceUnavailableError(f"{self.url}: {self.folder} is not a folder")
        if not os.access(self.folder, os.R_OK | os.X_OK):
            raise DevicePermissionError(f"{self.url}: no permission to list {self.folder}; "
                                        f"give the station's user read access (mode "
                                        f"{oct(st.st_mode & 0o777)})")
        self._watch.clear()
        if self.existing == "skip" and not self._seen:
            self._seen = set(self._candidates())

    def _close(self) -> None:
        self._cancel.set()

    def _describe(self) -> DeviceIdentity:
        return DeviceIdentity(self.kind, self.model, self.serial or "unknown", "unknown",
                              self.url)

    def _candidates(self) -> list[str]:
        exts = {FORMATS[f] for f in self.formats}
        try:
            entries = list(os.scandir(self.folder))
        except FileNotFoundError:
            raise DeviceDisconnectedError(f"{self.url}: folder {self.folder} disappeared "
                                          "(share unmounted?)") from None
        except OSError as exc:
            if exc.errno in (errno.EACCES, errno.EPERM):
                raise DevicePermissionError(f"{self.url}: no permission to list "
                                            f"{self.folder}") from None
            raise DeviceDisconnectedError(f"{self.url}: cannot list {self.folder}: {exc}") \
                from None
        names = []
        for e in entries:
            if e.name.startswith(".") or os.path.splitext(e.name)[1].lower() not in exts:
                continue
            try:
                if e.is_file():
                    names.append((e.stat().st_mtime_ns, e.name))
            except OSError:
                continue  # removed meanwhile
        return [n for _, n in sorted(names)]

    def _ping(self, timeout: float) -> None:
        self._candidates()

    def _capture(self, timeout: float) -> ScanResult:
        deadline = self.clock() + timeout
        while True:
            result = self._poll_once()
            if result is not None:
                return result
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise DeviceTimeoutError(f"{self.url}: no new complete point-cloud file in "
                                         f"{self.folder} within {timeout:g} s; start the scan "
                                         "in the vendor software and export it there")
            if self._cancel.wait(min(self.poll_s, remaining)):
                raise DeviceStateError(f"{self.url}: closed while waiting for a file")

    def _poll_once(self) -> ScanResult | None:
        now = self.clock()
        for name in self._candidates():
            if name in self._seen:
                continue
            path = self.folder / name
            try:
                st = path.stat()
            except FileNotFoundError:
                self._watch.pop(name, None)
                continue
            w = self._watch.get(name)
            if w is None or (w.size, w.mtime_ns) != (st.st_size, st.st_mtime_ns):
                self._watch[name] = _Watch(st.st_size, st.st_mtime_ns, now)
                if self.settle_s > 0:
                    continue
                w = self._watch[name]
            if now - w.since < self.settle_s or st.st_size == 0:
                continue
            try:
                data = path.read_bytes()
            except OSError:
                continue
            if len(data) != st.st_size:
                continue  # still being written
            try:
                result = self._import(name, data)
            except ExportFileError:
                if now - w.since >= self.give_up_s:
                    self._seen.add(name)
                    self._watch.pop(name, None)
                    raise
                continue  # complete size but not parseable yet: keep waiting
            self._seen.add(name)
            self._watch.pop(name, None)
            return result
        return None

    def _import(self, name: str, data: bytes) -> ScanResult:
        from core.io.pointcloud_io import parse_point_cloud, ply_bytes

        fmt = os.path.splitext(name)[1].lower().lstrip(".")
        try:
            cloud = parse_point_cloud(data, fmt, name=name)
        except InputError as exc:
            raise ExportFileError(f"{self.url}: export file {name} is not a readable {fmt} "
                                  f"point cloud: {exc}") from None
        payload = data if fmt == "ply" else ply_bytes(cloud)
        n = len(cloud.points)
        meta = {"source_file": name, "source_format": fmt, "source_sha256": sha256_bytes(data),
                "points": n}
        return ScanResult(payload, self.describe(), meta=meta, quality={"points": float(n)})


def from_url(url: DeviceURL, **kwargs) -> FolderScanner:
    opts = url.options(FOLDER_OPTIONS)
    if not url.location:
        raise DeviceURLError(f"{url.raw}: no folder; write folder:///path/to/export")
    formats = tuple(f.strip().lower() for f in opts.pop("formats").split(",") if f.strip())
    return FolderScanner(url.location, url=url.raw, formats=formats, **opts, **kwargs)
