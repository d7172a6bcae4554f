"""The phone camera as a PhoneCamera backend (``http://ADDR:PORT?token=...``): the station serves, the phone uploads.

``open()`` starts the upload endpoint on ADDR:PORT; ``wait_photo(timeout)`` returns the next accepted upload.
"""
from __future__ import annotations

# URL grammar: http://[ADDR][:PORT][/][?options]
#   ADDR                interface to listen on (default 127.0.0.1, loopback only); [::1] for IPv6;
#                       0.0.0.0 or the Wi-Fi address for a real phone
#   PORT                TCP port (default 0: any free port; the URL to show is ``phone_url``)
#   token=TEXT          the per-session token (8-128 of A-Z a-z 0-9 - _; default: random)
#   max_bytes=INT       size limit of one upload (default 25 MiB)
#   read_timeout=FLOAT  seconds a phone may stay silent mid-upload (default 10)
#   queue=INT           accepted photos kept while nobody waits (default 8; more get 507)
#   spool=PATH          store each photo there (<sha256>.<ext> + .json) before the phone is told it
#                       arrived (default: $FPSTATION_PHONE_SPOOL, else the per-user state folder,
#                       see default_spool_dir); spool=none keeps photos in memory only, so a crash
#                       loses photos the phone was told arrived (tests and throwaway demos only)
#   advertise=HOST      host put in phone_url (default: ADDR, or the LAN address for 0.0.0.0)
#   timeout=FLOAT       default wait_photo timeout, seconds (default 60)
# The token is secret: ``url`` (used in messages and the identity) shows it as ``token=***``.
import logging
import os
import queue
from pathlib import Path

from core.capture import DeviceIdentity
from core.paths import user_folder
from drivers.base import PhotoResult, PhoneCamera
from drivers.errors import DeviceTimeoutError, DeviceUnavailableError, DeviceURLError
from drivers.phone.server import (AcceptedPhoto, PhoneServer, PhoneServerConfig, PhoneServerError,
                                  PhotoStore)
from drivers.phone.upload import DEFAULT_MAX_BYTES, UploadError, check_token_format
from drivers.url import DeviceURL, Option, parse_url

__all__ = ["PhoneHttpCamera", "OPTIONS", "from_url", "detect", "default_spool_dir", "SPOOL_ENV"]

log = logging.getLogger(__name__)

OPTIONS = (
    Option("token", str, None, help="the per-session token (default: random)"),
    Option("max_bytes", int, DEFAULT_MAX_BYTES, minimum=1, help="upload size limit, bytes"),
    Option("read_timeout", float, 10.0, minimum=0.001, help="mid-upload silence limit, seconds"),
    Option("queue", int, 8, minimum=1, maximum=1000, help="photos kept while nobody waits"),
    Option("spool", str, None, help="folder that stores each photo before it is acknowledged "
                                    "(default: default_spool_dir(); 'none': memory only)"),
    Option("advertise", str, None, help="host name or address shown in the phone URL"),
    Option("timeout", float, 60.0, minimum=0.001, help="default wait_photo timeout, seconds"),
)

_CLOSED = object()
#: Environment variable naming the default spool folder.
SPOOL_ENV = "FPSTATION_PHONE_SPOOL"
#: ``spool=`` values that turn the spool off.
NO_SPOOL = ("none", "off", "memory")


def default_spool_dir() -> Path:
    """Where accepted photos are stored when the URL names no spool.

    ``$FPSTATION_PHONE_SPOOL``, else the per-user state folder: ``$XDG_STATE_HOME/fpstation/
    phone-spool`` (``~/.local/state/...``) on Linux and other POSIX systems,
    ``~/Library/Application Support/fpstation/phone-spool`` on macOS,
    ``%LOCALAPPDATA%\\fpstation\\phone-spool`` on Windows.
    """
    env = os.environ.get(SPOOL_ENV)
    if env:
        return Path(env).expanduser()
    return user_folder("state") / "phone-spool"


def _host_port(parsed: DeviceURL) -> tuple[str, int]:
    netloc = parsed.netloc
    if parsed.path not in ("", "/"):
        raise DeviceURLError(f"{_redact(parsed)}: the phone endpoint URL has no path; use "
                             "http://ADDR:PORT?token=...")
    if netloc.startswith("["):
        host, _, rest = netloc[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
        if rest and not rest.startswith(":"):
            raise DeviceURLError(f"{_redact(parsed)}: bad address {netloc!r}")
    else:
        host, _, port_text = netloc.partition(":")
    host = host or "127.0.0.1"
    try:
        port = int(port_text) if port_text else 0
    except ValueError:
        raise DeviceURLError(f"{_redact(parsed)}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise DeviceURLError(f"{_redact(parsed)}: port {port} is out of range 0-65535")
    return host, port


def _redact(parsed: DeviceURL) -> str:
    if "token" not in parsed.query:
        return parsed.raw
    base = parsed.raw.split("?", 1)[0]
    rest = "&".join(f"{k}={'***' if k == 'token' else v}" for k, v in parsed.query.items())
    return f"{base}?{rest}"


class PhoneHttpCamera(PhoneCamera):
    """A phone camera reached through the station's upload endpoint (URL grammar at the top)."""

    def __init__(self, url: str | DeviceURL, *, timeout: float | None = None, retries: int = 0):
        parsed = parse_url(url)
        if parsed.scheme != "http":
            raise DeviceURLError(f"{_redact(parsed)}: the phone camera backend serves http:// URLs")
        opts = parsed.options(OPTIONS)
        host, port = _host_port(parsed)
        if opts["token"] is not None:
            try:
                check_token_format(opts["token"])
            except UploadError as exc:
                raise DeviceURLError(f"{_redact(parsed)}: option token: {exc}") from None
        super().__init__(_redact(parsed), timeout=timeout or opts["timeout"], retries=retries)
        self.config = PhoneServerConfig(bind=host, port=port, token=opts["token"],
                                        max_bytes=opts["max_bytes"],
                                        read_timeout_s=opts["read_timeout"],
                                        advertise=opts["advertise"])
        self._queue_size = opts["queue"]
        spool = opts["spool"]
        if spool is None:
            spool = str(default_spool_dir())
        self._spool = None if spool.lower() in NO_SPOOL else spool
        self._photos: queue.Queue = queue.Queue()
        self._server: PhoneServer | None = None
        self._store: PhotoStore | None = None

    # -- what the TUI shows
    @property
    def phone_url(self) -> str:
        """The URL (with the token) to show to the operator as text and QR code; needs open()."""
        if self._server is None or not self._server.running:
            raise DeviceUnavailableError(f"{self.url}: the phone endpoint is not open; call open()")
        return self._server.url

    @property
    def server(self) -> PhoneServer | None:
        return self._server

    # -- backend methods
    def _open(self) -> None:
        kept = queue.Queue()             # photos acknowledged before a close stay available
        while True:
            try:
                item = self._photos.get_nowait()
            except queue.Empty:
                break
            if item is not _CLOSED:
                kept.put(item)
        self._photos = kept
        server = PhoneServer(self._sink, self.config)
        try:
            if self._spool:
                self._store = PhotoStore(self._spool)
            server.start()
        except PhoneServerError as exc:
            raise DeviceUnavailableError(f"{self.url}: {exc}") from exc
        self._server = server
        if self._store is not None:
            self._store.device = self._identity_for(server)

    def _close(self) -> None:
        server, self._server = self._server, None
        self._photos.put(_CLOSED)        # wakes a waiting wait_photo at once
        if server is not None:
            server.stop()

    def _describe(self) -> DeviceIdentity:
        if self._server is None:
            raise DeviceUnavailableError(f"{self.url}: the phone endpoint is not open")
        return self._identity_for(self._server)

    @staticmethod
    def _identity_for(server: PhoneServer) -> DeviceIdentity:
        return DeviceIdentity(PhoneCamera.kind, model="browser upload",
                              serial=f"{server.host}:{server.port}", firmware="fpstation-phone/1",
                              url=server.public_url)

    def _wait_photo(self, timeout: float) -> PhotoResult:
        try:
            item = self._photos.get(timeout=timeout)
        except queue.Empty:
            raise DeviceTimeoutError(f"{self.url}: no photo arrived within {timeout:.3g} s; ask the "
                                     "subject to take the photo on the phone and press Send") from None
        if item is _CLOSED:
            self._photos.put(_CLOSED)
            raise DeviceUnavailableError(f"{self.url}: the phone endpoint was closed while waiting")
        photo: AcceptedPhoto = item
        return PhotoResult(photo.data, photo.info.kind.content_type, photo.name, self.describe(),
                           photo.received,
                           {"sha256": photo.sha256, "width": photo.info.width,
                            "height": photo.info.height, "decoded": photo.info.decoded,
                            "client": photo.client_address, "client_filename": photo.client_filename,
                            "client_type": photo.client_type, "fields": dict(photo.fields)})

    # -- the server's sink: runs on a handler thread, before the phone hears 201
    def _sink(self, photo: AcceptedPhoto) -> dict:
        if self._photos.qsize() >= self._queue_size:
            raise PhoneServerError(f"{self._queue_size} photos are already waiting for the station")
        extra = self._store(photo) if self._store is not None else {}
        self._photos.put(photo)
        return extra


def from_url(url: DeviceURL | str, **kwargs) -> PhoneHttpCamera:
    """The registry's ``http://`` factory."""
    return PhoneHttpCamera(url, **kwargs)


def detect() -> list:
    """A phone is not found, it connects: nothing to detect."""
    return []
