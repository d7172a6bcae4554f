"""The phone upload endpoint: a ThreadingHTTPServer in a thread serving the capture page and the upload route.

GET shows the page, POST takes a photo; both only on the tokened URL (else 403); bound to loopback by default.
"""
from __future__ import annotations

# Design notes (see docs/protocols/phone-upload.md):
# - One route, ``/?token=T``: GET the page, POST a multipart/form-data body with the file in ``photo``.
#   Any other path, or a missing or wrong token, answers 403 before anything else is looked at.
# - Checks in order of cost: route and token, then Content-Length against the limit (413 before a
#   byte of body is read; also in answer to ``Expect: 100-continue``), then Content-Type, then the
#   streamed body (limit enforced while reading), then the content check (drivers/phone/upload.py).
# - A photo is acknowledged (201) only after the sink returned, i.e. after it is on disk with its
#   sha256 (PhotoStore) or queued (the adapter). Every response closes the connection; a refused
#   body is drained for a bounded moment so the client sees the status instead of a reset.
# - Handler threads are non-daemon and joined by ``stop()`` (``server_close``); a socket read timeout
#   and a whole-request deadline bound how long a slow client can hold one of ``max_connections``.

import html
import io
import ipaddress
import json
import logging
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from datetime import datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Callable
from urllib.parse import parse_qs, urlsplit

from core.atomic import atomic_write_bytes
from core.capture import Capture, CaptureModality, DeviceIdentity, sha256_file, utc_now
from drivers.errors import DriverError
from drivers.phone.upload import (DEFAULT_MAX_BYTES, DEFAULT_MAX_PIXELS, ImageInfo, MultipartParser,
                                  UploadDisconnectedError, UploadError, UploadTimeoutError,
                                  check_token_format, declared_length, iter_body, multipart_boundary,
                                  new_token, safe_label, stored_name, token_matches, validate_image)

log = logging.getLogger("fpstation.phone")

PAGE_FILE = Path(__file__).with_name("page.html")
LINGER_BYTES = 256 * 1024
LINGER_SECONDS = 0.5


class PhoneServerError(DriverError):
    """The phone endpoint cannot start (address in use, bad bind address) or store a photo."""


@dataclass(frozen=True)
class PhoneServerConfig:
    """Where and how the endpoint listens.

    Attributes
    ----------
    bind : interface address to listen on; ``127.0.0.1`` (loopback) unless configured. Use the
        Wi-Fi interface's address (or ``0.0.0.0``) for a real phone.
    port : TCP port; 0 picks a free one.
    token : the per-session token; generated when None.
    max_bytes : limit on one request body, bytes.
    max_pixels : limit on an image's width x height.
    read_timeout_s : socket read timeout (a client silent this long gets 408).
    request_timeout_s : limit on a whole upload, however it trickles.
    max_connections : connections served at once; more get 503.
    advertise : host name or address put in the URL (default: the bind address, or this machine's
        LAN address when bound to all interfaces).
    """

    bind: str = "127.0.0.1"
    port: int = 0
    token: str | None = None
    max_bytes: int = DEFAULT_MAX_BYTES
    max_pixels: int = DEFAULT_MAX_PIXELS
    read_timeout_s: float = 10.0
    request_timeout_s: float = 120.0
    max_connections: int = 16
    advertise: str | None = None


@dataclass(frozen=True)
class AcceptedPhoto:
    """An upload that passed every check, before it is acknowledged.

    ``client_filename`` and ``client_type`` are the client's claims, for logs only.
    """

    data: bytes
    sha256: str
    name: str
    info: ImageInfo
    client_filename: str | None
    client_type: str | None
    client_address: str
    user_agent: str
    received: datetime
    fields: dict = field(default_factory=dict)


#: A sink stores or queues an accepted photo and returns extra JSON for the 201 answer. It must
#: return only once the photo is safe: the phone is told "received" after it returns.
Sink = Callable[[AcceptedPhoto], dict | None]


def is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address == "localhost"


def lan_address() -> str:
    """This machine's address on its default route (no packet is sent), or 127.0.0.1."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("10.255.255.255", 1))
        return s.getsockname()[0]
    except OSError:
        return "127.0.0.1"
    finally:
        s.close()


class _HTTPServer(ThreadingHTTPServer):
    daemon_threads = False      # handler threads are joined by server_close()
    block_on_close = True
    allow_reuse_address = True

    def __init__(self, address, handler, phone: "PhoneServer") -> None:
        self.phone = phone
        self._slots = threading.BoundedSemaphore(phone.config.max_connections)
        self._active: set = set()
        self._active_lock = threading.Lock()
        self._lingering: list = []      # (socket, close-by time) of refused connections
        super().__init__(address, handler)

    def service_actions(self) -> None:
        """Serve-loop housekeeping: drain refused connections, close them at EOF or after a while."""
        super().service_actions()
        keep = []
        for sock, until in self._lingering:
            done = time.monotonic() > until
            try:
                for _ in range(8):
                    if not sock.recv(65536):
                        done = True
                        break
            except BlockingIOError:
                pass
            except OSError:
                done = True
            if done:
                sock.close()
            else:
                keep.append((sock, until))
        self._lingering = keep

    def server_close(self) -> None:
        super().server_close()
        for sock, _ in self._lingering:
            sock.close()
        self._lingering = []

    def close_active(self) -> None:
        """Shut down every open connection, so that handler threads end now (used by stop())."""
        with self._active_lock:
            active = list(self._active)
        for sock in active:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def shutdown_request(self, request) -> None:
        with self._active_lock:
            self._active.discard(request)
        super().shutdown_request(request)

    def process_request(self, request, client_address) -> None:
        if not self._slots.acquire(blocking=False):
            self.phone._note_rejection(503, "busy", client_address[0], "too many connections")
            try:
                request.sendall(b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\n"
                                b"Retry-After: 2\r\nConnection: close\r\n\r\n")
                request.shutdown(socket.SHUT_WR)
                request.setblocking(False)
            except OSError:
                request.close()
                return
            # closed later by service_actions, after the client's request was drained: closing
            # now with its bytes unread would reset the connection and could lose the 503
            self._lingering.append((request, time.monotonic() + LINGER_SECONDS))
            return
        with self._active_lock:
            self._active.add(request)
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "fpstation-phone/1"
    sys_version = ""
    default_request_version = "HTTP/1.0"   # so that errors on a garbled request line carry a status line

    def setup(self) -> None:
        self.timeout = self.server.phone.config.read_timeout_s
        self._body_read = 0
        self._body_unread = False
        super().setup()

    # -- logging: the standard library's access log goes to our logger at debug level
    def log_message(self, format: str, *args) -> None:
        log.debug("phone %s: %s", self.client_address[0], self.server.phone.redact(format % args))

    def send_error(self, code, message=None, explain=None) -> None:
        # Request-line errors raised by BaseHTTPRequestHandler itself (400, 414, 431, 501).
        self.server.phone._note_rejection(code, "http", self.client_address[0], message or "")
        self.close_connection = True
        try:
            super().send_error(code, message, explain)
            self.wfile.flush()
        except OSError:
            return
        self._linger()              # the rest of a garbled request stays unread: drain, then close

    # -- routing
    def _authorised(self) -> bool:
        phone = self.server.phone
        # The request line's own target: the standard library collapses a leading "//" in self.path.
        words = self.requestline.split()
        split = urlsplit(words[1] if len(words) >= 2 else self.path)
        if split.path != "/" or split.netloc or split.scheme:
            self._refuse(403, "forbidden", "unknown path; open the URL the station shows")
            return False
        tokens = parse_qs(split.query, keep_blank_values=True).get("token", [])
        if len(tokens) != 1 or not token_matches(tokens[0], phone.token):
            why = "no token" if not tokens else "wrong token"
            self._refuse(403, "forbidden", f"{why}; open the URL (or scan the QR code) the station shows")
            return False
        return True

    def handle_expect_100(self) -> bool:
        if self.command != "POST":
            return True             # the final answer follows; no body is expected
        self._body_unread = True    # a client may send its body anyway after a refusal
        if not self._authorised():
            return False
        try:
            declared_length(self.headers.get("Content-Length"), self.headers.get("Transfer-Encoding"),
                            self.server.phone.config.max_bytes)
        except UploadError as exc:
            self._refuse_upload(exc)
            return False
        return super().handle_expect_100()

    def do_GET(self) -> None:
        if not self._authorised():
            return
        body = self.server.phone.page().encode("utf-8")
        self._send(200, body, "text/html; charset=utf-8")

    def do_POST(self) -> None:
        self._body_unread = True   # until the body is read: a refusal then lingers before closing
        if not self._authorised():
            return
        phone = self.server.phone
        cfg = phone.config
        form = None
        try:
            length = declared_length(self.headers.get("Content-Length"),
                                     self.headers.get("Transfer-Encoding"), cfg.max_bytes)
            parser = MultipartParser(multipart_boundary(self.headers.get("Content-Type")), cfg.max_bytes)
            deadline = time.monotonic() + cfg.request_timeout_s
            for chunk in iter_body(self.rfile, length, cfg.max_bytes):
                self._body_read += len(chunk)
                parser.feed(chunk)
                if time.monotonic() > deadline:
                    raise UploadTimeoutError(f"the upload took longer than {cfg.request_timeout_s:g} s; "
                                             "check the Wi-Fi and send it again")
            self._body_unread = False
            form = parser.close()
            info = validate_image(form.data, form.filename, form.content_type,
                                  max_pixels=cfg.max_pixels)
        except UploadError as exc:
            self._refuse_upload(exc, form)
            return
        except OSError as exc:  # anything else the socket says mid-body
            self._refuse_upload(UploadDisconnectedError(f"connection error during the upload: {exc}"))
            return
        digest, name = stored_name(form.data, info.kind)
        photo = AcceptedPhoto(form.data, digest, name, info, form.filename, form.content_type,
                              self.client_address[0], self.headers.get("User-Agent", "")[:200],
                              utc_now(), dict(form.fields))
        try:
            extra = phone.sink(photo) or {}
        except Exception as exc:  # a full disk must not kill the server; the phone is told to retry
            log.exception("phone upload from %s: the photo could not be stored", self.client_address[0])
            self._refuse(507, "not-stored", f"the station could not store the photo ({exc}); "
                                            "tell the operator, then send it again")
            return
        phone._note_accepted(photo)
        answer = {"status": "accepted", "sha256": digest, "bytes": len(form.data),
                  "kind": info.kind.name, "width": info.width, "height": info.height, **extra}
        self._answer(201, "Photo received. Take the next one when the operator asks.", answer)

    def do_PUT(self) -> None:
        self._not_allowed()

    do_DELETE = do_PATCH = do_HEAD = do_OPTIONS = do_PUT

    def _not_allowed(self) -> None:
        if self._authorised():
            self._refuse(405, "method", f"{self.command} is not supported; use GET or POST",
                         {"Allow": "GET, POST"})

    # -- answers
    def _refuse_upload(self, exc: UploadError, form=None) -> None:
        if isinstance(exc, UploadDisconnectedError):
            self.server.phone._note_rejection(exc.status, exc.reason, self.client_address[0], str(exc),
                                              self._body_read)
            self.close_connection = True
            return
        self._refuse(exc.status, exc.reason, str(exc), form=form)

    def _refuse(self, status: int, reason: str, message: str, headers: dict | None = None,
                form=None) -> None:
        self.server.phone._note_rejection(
            status, reason, self.client_address[0], message, self._body_read,
            form.filename if form else None, form.content_type if form else None)
        self._answer(status, message, {"status": "refused", "reason": reason, "error": message},
                     headers)

    def _answer(self, status: int, message: str, data: dict, headers: dict | None = None) -> None:
        if "text/html" in self.headers.get("Accept", ""):
            body = self.server.phone.result_page(status, message).encode("utf-8")
            ctype = "text/html; charset=utf-8"
        else:
            body = (json.dumps(data) + "\n").encode("utf-8")
            ctype = "application/json"
        self._send(status, body, ctype, headers)

    def _send(self, status: int, body: bytes, ctype: str, headers: dict | None = None) -> None:
        self.close_connection = True
        try:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Connection", "close")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Referrer-Policy", "no-referrer")     # the URL carries the token
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Security-Policy",
                             "default-src 'none'; style-src 'unsafe-inline'; form-action 'self'")
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            self.wfile.write(body)
            self.wfile.flush()
        except OSError:
            return
        if self._body_unread:
            self._linger()

    def _linger(self) -> None:
        """Half-close, then discard a bounded amount of the unread body so the client reads our
        status instead of a connection reset (the body itself is not read)."""
        sock = self.connection
        try:
            sock.shutdown(socket.SHUT_WR)
            sock.settimeout(LINGER_SECONDS / 4)
            end, left = time.monotonic() + LINGER_SECONDS, LINGER_BYTES
            while left > 0 and time.monotonic() < end:
                got = sock.recv(min(65536, left))
                if not got:
                    break
                left -= len(got)
        except OSError:
            pass


class PhoneServer:
    """The phone endpoint: start it, show :attr:`url` to the operator, stop it.

    Parameters
    ----------
    sink : called with each :class:`AcceptedPhoto` before the phone gets 201 (see :data:`Sink`).
    config : :class:`PhoneServerConfig`.

    Use as a context manager, or call :meth:`start` and :meth:`stop`; ``stop`` joins every thread.
    """

    def __init__(self, sink: Sink, config: PhoneServerConfig = PhoneServerConfig()) -> None:
        self.sink = sink
        self.config = config
        self.token = check_token_format(config.token) if config.token else new_token()
        if config.max_bytes <= 0:
            raise PhoneServerError(f"max_bytes must be positive, got {config.max_bytes}")
        self._httpd: _HTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.counts: Counter = Counter()
        self.rejections: deque = deque(maxlen=200)
        self._page_template = PAGE_FILE.read_text(encoding="utf-8")

    # -- lifecycle
    def start(self) -> str:
        """Bind and serve in a thread; return the URL (with the token)."""
        if self._httpd is not None:
            return self.url
        cfg = self.config
        family = socket.AF_INET6 if ":" in cfg.bind else socket.AF_INET
        cls = type("_PhoneHTTPServer", (_HTTPServer,), {"address_family": family})
        try:
            self._httpd = cls((cfg.bind, cfg.port), _Handler, self)
        except OSError as exc:
            raise PhoneServerError(f"cannot listen on {cfg.bind} port {cfg.port}: {exc.strerror or exc}; "
                                   "choose another --port or check --bind names this machine's "
                                   "interface") from exc
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name=f"phone-server:{self.port}")
        self._thread.start()
        if not is_loopback(cfg.bind):
            log.warning("phone endpoint listening on %s (not loopback): reachable from the network",
                        cfg.bind)
        log.info("phone endpoint at %s", self.public_url)
        return self.url

    def stop(self) -> None:
        """Stop serving, close the socket and join the server and handler threads."""
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        httpd.shutdown()          # no new connections are accepted ...
        httpd.close_active()      # ... and the open ones (a stalled upload) end at once
        httpd.server_close()      # joins the handler threads
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def __enter__(self) -> "PhoneServer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._httpd is not None

    @property
    def address(self) -> tuple[str, int]:
        """The (address, port) actually bound."""
        if self._httpd is None:
            raise PhoneServerError("the phone endpoint is not started")
        host, port = self._httpd.server_address[:2]
        return host, port

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def host(self) -> str:
        if self.config.advertise:
            return self.config.advertise
        bound = self.address[0]
        if bound in ("0.0.0.0", "::"):
            return lan_address()
        return bound

    @property
    def public_url(self) -> str:
        """The URL without the token (for logs and device identities)."""
        host = self.host
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    @property
    def url(self) -> str:
        """The URL to open on the phone: the page on GET, the upload on POST."""
        return f"{self.public_url}?token={self.token}"

    # -- pages
    def page(self) -> str:
        mb = self.config.max_bytes / (1024 * 1024)
        return (self._page_template.replace("{{ACTION}}", html.escape(self.url, quote=True))
                .replace("{{MAX_MB}}", f"{mb:.0f}" if mb >= 1 else f"{mb:.2f}"))

    def result_page(self, status: int, message: str) -> str:
        ok = status < 300
        return ("<!doctype html><meta charset=utf-8>"
                "<meta name=viewport content='width=device-width,initial-scale=1'>"
                f"<title>{'Received' if ok else 'Not received'}</title>"
                "<body style='font:1.2em sans-serif;margin:1em'>"
                f"<h1>{'Received' if ok else 'Not received'}</h1><p>{html.escape(message)}</p>"
                f"<p><a href='{html.escape(self.url, quote=True)}'>Take another photo</a></p>")

    def redact(self, text: str) -> str:
        """``text`` with the token replaced by ``***`` (for logs)."""
        return text.replace(self.token, "***")

    # -- bookkeeping (thread-safe)
    def _note_accepted(self, photo: AcceptedPhoto) -> None:
        with self._lock:
            self.counts[201] += 1
        log.info("phone photo accepted from %s: %s, %d bytes, %s x %s (client file name %s)",
                 photo.client_address, photo.sha256, len(photo.data), photo.info.width,
                 photo.info.height, safe_label(photo.client_filename))

    def _note_rejection(self, status: int, reason: str, client: str, message: str,
                        body_read: int = 0, filename: str | None = None,
                        ctype: str | None = None) -> None:
        message = self.redact(message)
        if len(message) > 300:
            message = message[:300] + "..."
        entry = {"status": status, "reason": reason, "client": client, "message": message,
                 "body_read": body_read}
        with self._lock:
            self.counts[status] += 1
            self.rejections.append(entry)
        log.warning("phone upload refused: %d %s from %s: %s (body bytes read %d, file name %s, "
                    "declared type %s)", status, reason, client, message, body_read,
                    safe_label(filename), safe_label(ctype))


# --------------------------------------------------------------------------- storing captures


class PhotoStore:
    """A sink that stores each photo in ``folder`` as a capture: ``<sha256>.<ext>`` and ``<sha256>.json``.

    Both files are written atomically, and the image is re-hashed from disk before the phone is
    acknowledged. The JSON record is a :class:`core.capture.Capture` (modality ``photo``).
    """

    def __init__(self, folder: str | Path, *, step: str = "photo",
                 device: DeviceIdentity | None = None) -> None:
        self.folder = Path(folder)
        self.step = step
        self.device = device or DeviceIdentity("phone-camera", model="browser upload")
        self.captures: list[Capture] = []
        self._lock = threading.Lock()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PhoneServerError(f"cannot create the output folder {self.folder}: {exc}") from exc

    def __call__(self, photo: AcceptedPhoto) -> dict:
        path = self.folder / photo.name            # server-made: <sha256>.<ext>
        duplicate = path.exists() and sha256_file(path) == photo.sha256
        if not duplicate:
            atomic_write_bytes(path, photo.data)
            if sha256_file(path) != photo.sha256:
                raise PhoneServerError(f"{path} does not hash to the uploaded bytes after writing")
        capture = Capture(CaptureModality.PHOTO, self.step, photo.name, photo.sha256, self.device,
                          photo.received, {},
                          {"bytes": len(photo.data), "content_type": photo.info.kind.content_type,
                           "width": photo.info.width, "height": photo.info.height,
                           "decoded": photo.info.decoded, "client": photo.client_address})
        record = capture_record(capture)
        atomic_write_bytes(path.with_suffix(".json"), (json.dumps(record, indent=1) + "\n").encode())
        with self._lock:
            self.captures.append(capture)
        return {"path": photo.name, "duplicate": duplicate}


def capture_record(capture: Capture) -> dict:
    """A JSON-ready dict of a Capture (the fields of core.capture.Capture)."""
    return {"modality": capture.modality.value, "step": capture.step, "path": capture.path,
            "sha256": capture.sha256, "device": capture.device.to_dict(),
            "timestamp": capture.timestamp.isoformat(), "quality": dict(capture.quality),
            "meta": dict(capture.meta)}


def qr_text(url: str) -> str | None:
    """The URL as a QR code drawn with block characters (for a terminal), or None when the optional
    ``qrcode`` package is not installed."""
    try:
        import qrcode
    except ImportError:
        return None
    out = io.StringIO()
    code = qrcode.QRCode(border=2)
    code.add_data(url)
    code.make(fit=True)
    code.print_ascii(out=out, invert=True)
    return out.getvalue()
