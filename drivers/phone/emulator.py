"""A phone emulator: a real HTTP client that posts phantom photos to the endpoint, with faults as data.

Each post may carry a :class:`Fault` (truncated body, wrong length, stall, drop, garbage, ...); a seeded script mixes them.
"""
from __future__ import annotations

# Design notes: requests are written on a raw socket (so that a body can be cut, stalled or reset
# mid-way) and answers read with http.client.HTTPResponse, the standard library's own parser. Every
# timing (client timeout, pause of a slow client) is a parameter; nothing depends on a race: a
# stalling client waits for the server's answer, a truncating one half-closes its socket.

import hashlib
import http.client
import io
import json
import random
import socket
import struct
import time
from dataclasses import dataclass
from typing import Iterable, Sequence
from urllib.parse import urlsplit

#: Fault kinds and the HTTP statuses the endpoint answers them with (None: no answer, the
#: client itself dropped the connection).
EXPECTED: dict[str, frozenset] = {
    "none": frozenset({201}),
    "chunked": frozenset({201}),
    "slow": frozenset({201}),
    "expect-continue": frozenset({201}),
    "truncate": frozenset({400}),
    "long-length": frozenset({400}),
    "short-length": frozenset({400}),
    "stall": frozenset({408}),
    "drop": frozenset({None}),
    "garbage-body": frozenset({400}),
    "garbage-request": frozenset({400}),
    "no-photo-field": frozenset({400}),
    "not-image": frozenset({415}),
    "misleading-name": frozenset({415}),
    "misleading-type": frozenset({415}),
    "corrupt-image": frozenset({415}),
    "bad-token": frozenset({403}),
    "no-token": frozenset({403}),
    "wrong-path": frozenset({403}),
    "oversize": frozenset({413}),
    "oversize-chunked": frozenset({413}),
}
FAULT_KINDS = tuple(EXPECTED)
#: Kinds after which the photo must be on disk.
ACCEPTED_KINDS = frozenset(k for k, v in EXPECTED.items() if 201 in v)


@dataclass(frozen=True)
class Fault:
    """One scripted fault: ``kind`` (one of :data:`FAULT_KINDS`), ``at`` the fraction of the body
    sent before it strikes, ``seed`` for its garbage bytes."""

    kind: str = "none"
    at: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in EXPECTED:
            raise ValueError(f"unknown fault kind {self.kind!r}; use one of {', '.join(FAULT_KINDS)}")
        if not 0.0 <= self.at <= 1.0:
            raise ValueError(f"fault position 'at' must be within [0, 1], got {self.at!r}")

    @property
    def expected(self) -> frozenset:
        return EXPECTED[self.kind]


@dataclass(frozen=True)
class PostResult:
    """What the emulated phone saw: the status (None without an answer), the JSON answer, and the
    sha256 of the photo it meant to send."""

    fault: Fault
    status: int | None
    answer: dict | None
    sha256: str
    sent: int
    error: str | None = None

    @property
    def acknowledged(self) -> bool:
        return self.status == 201

    @property
    def as_expected(self) -> bool:
        return self.status in self.fault.expected


def build_form(photo: bytes, *, filename: str | None = "photo.jpg", content_type: str | None = "image/jpeg",
               field_name: str = "photo", boundary: str | None = None,
               fields: dict | None = None) -> tuple[bytes, str]:
    """A multipart/form-data body as a browser sends it; returns ``(body, Content-Type header)``."""
    boundary = boundary or "----fpstationEmu" + hashlib.sha256(photo).hexdigest()[:24]
    out = io.BytesIO()
    for name, value in (fields or {}).items():
        out.write(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n".encode())
        out.write(str(value).encode() + b"\r\n")
    disp = f"form-data; name=\"{field_name}\""
    if filename is not None:
        disp += '; filename="' + filename.replace("\\", "\\\\").replace('"', '\\"') + '"'
    out.write(f"--{boundary}\r\nContent-Disposition: {disp}\r\n".encode("utf-8"))
    if content_type is not None:
        out.write(f"Content-Type: {content_type}\r\n".encode())
    out.write(b"\r\n" + photo + f"\r\n--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


def phantom_photos(seed: int = 0, kind: str = "index", count: int = 3) -> list[bytes]:
    """The first ``count`` phantom phone JPEGs of ``simulate_finger(seed, kind, SMALL)``.

    Made from the surface and the photos' own generators only (the same bytes as
    ``simulate_finger(...).photos[i].jpeg``, without simulating the scans and the contact roll).
    """
    from core.phantom.photo import PHOTO_VIEWS, simulate_photo
    from core.phantom.simulate import SMALL, phantom_surface

    surface, rngs = phantom_surface(seed, kind)
    return [simulate_photo(surface, rngs[view], name=view, size=SMALL.photo_size).jpeg
            for view in list(PHOTO_VIEWS)[:count]]


def seeded_script(seed: int, n: int, kinds: Sequence[str] = FAULT_KINDS) -> list[Fault]:
    """``n`` faults drawn with ``random.Random(seed)``: each kind at least once when ``n`` allows."""
    rng = random.Random(seed)
    kinds = list(kinds)
    chosen = (kinds * (n // len(kinds) + 1))[:n] if n >= len(kinds) else rng.sample(kinds, n)
    rng.shuffle(chosen)
    return [Fault(k, at=round(rng.uniform(0.05, 0.95), 3), seed=rng.randrange(1 << 30)) for k in chosen]


class PhoneEmulator:
    """Posts photos to a phone endpoint URL (``http://host:port/?token=T``) like a phone browser.

    Parameters
    ----------
    url : the URL the station shows (with the token).
    timeout_s : the client's socket timeout; keep it above the server's read timeout so that a
        stalling client hears the server's 408.
    slow_pause_s : pause between the pieces of a ``slow`` upload (below the server's read timeout).
    oversize_bytes : Content-Length announced by an ``oversize`` fault.
    max_bytes : the server's limit, for ``oversize-chunked`` (sends a little more than this).
    """

    def __init__(self, url: str, *, timeout_s: float = 5.0, slow_pause_s: float = 0.01,
                 oversize_bytes: int = 1 << 30, max_bytes: int = 25 * 1024 * 1024,
                 user_agent: str = "fpstation-phone-emulator/1") -> None:
        split = urlsplit(url)
        if split.scheme != "http" or not split.hostname or split.port is None:
            raise ValueError(f"expected http://HOST:PORT/?token=..., got {url!r}")
        self.host, self.port = split.hostname, split.port
        self.target = (split.path or "/") + (f"?{split.query}" if split.query else "")
        self.timeout_s = timeout_s
        self.slow_pause_s = slow_pause_s
        self.oversize_bytes = oversize_bytes
        self.max_bytes = max_bytes
        self.user_agent = user_agent

    # -- plain calls
    def get_page(self) -> tuple[int, bytes]:
        """GET the capture page: ``(status, body)``."""
        conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout_s)
        try:
            conn.request("GET", self.target, headers={"User-Agent": self.user_agent})
            resp = conn.getresponse()
            return resp.status, resp.read()
        finally:
            conn.close()

    def run(self, photos: Sequence[bytes], script: Iterable[Fault]) -> list[PostResult]:
        """Post ``photos`` in turn, one per fault of ``script``."""
        return [self.post(photos[i % len(photos)], fault) for i, fault in enumerate(script)]

    def post(self, photo: bytes, fault: Fault | None = None, *, filename: str = "photo.jpg",
             content_type: str = "image/jpeg") -> PostResult:
        """Upload ``photo`` with ``fault`` (default: none) and return what came back."""
        fault = fault or Fault()
        rng = random.Random(fault.seed)
        digest = hashlib.sha256(photo).hexdigest()
        kind = fault.kind
        target = self.target
        if kind == "not-image":
            photo = _garbage_text(rng)
        elif kind == "misleading-name":
            filename = rng.choice(["photo.png", "photo.exe", "photo.html", "../../etc/photo.gif"])
        elif kind == "misleading-type":
            content_type = rng.choice(["image/png", "text/html", "application/x-msdownload"])
        elif kind == "corrupt-image":
            photo = photo[:max(16, int(len(photo) * fault.at))]
        elif kind == "bad-token":
            target = _replace_token(target, "x" * 32)
        elif kind == "no-token":
            target = "/"
        elif kind == "wrong-path":
            target = rng.choice(["/../../etc/passwd", "/upload", "/favicon.ico", "//"]) + \
                (target[target.index("?"):] if "?" in target else "")
        body, ctype = build_form(photo, filename=filename, content_type=content_type,
                                 field_name="file" if kind == "no-photo-field" else "photo")
        if kind == "garbage-body":
            body = rng.randbytes(rng.randrange(10, 4000))
        sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        sent = 0
        try:
            try:
                sent = self._send(sock, kind, fault, rng, target, body, ctype)
            except OSError as exc:
                if kind == "drop":
                    return PostResult(fault, None, None, digest, sent, "dropped by the client")
                # the server answered early and closed (e.g. 413): try to read its answer
                status, answer, err = self._read(sock)
                return PostResult(fault, status, answer, digest, sent, err or str(exc))
            if kind == "drop":
                return PostResult(fault, None, None, digest, sent, "dropped by the client")
            status, answer, err = self._read(sock)
            return PostResult(fault, status, answer, digest, sent, err)
        finally:
            sock.close()

    # -- internals
    def _head(self, target: str, ctype: str, length: int | None, extra: str = "") -> bytes:
        lines = [f"POST {target} HTTP/1.1", f"Host: {self.host}:{self.port}",
                 f"User-Agent: {self.user_agent}", "Accept: application/json",
                 f"Content-Type: {ctype}"]
        lines.append(f"Content-Length: {length}" if length is not None else "Transfer-Encoding: chunked")
        if extra:
            lines.append(extra)
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")

    def _send(self, sock: socket.socket, kind: str, fault: Fault, rng: random.Random,
              target: str, body: bytes, ctype: str) -> int:
        cut = int(len(body) * fault.at)
        if kind == "garbage-request":
            junk = bytes(rng.randrange(0x21, 0x7f) for _ in range(rng.randrange(10, 2000)))
            sock.sendall(junk + b"\r\n\r\n")
            return len(junk)
        if kind == "oversize":
            sock.sendall(self._head(target, ctype, self.oversize_bytes))
            return 0
        if kind in ("chunked", "oversize-chunked"):
            sock.sendall(self._head(target, ctype, None))
            if kind == "oversize-chunked":
                block = rng.randbytes(64 * 1024)
                total = 0
                while total <= self.max_bytes + len(block):
                    sock.sendall(b"%x\r\n" % len(block) + block + b"\r\n")
                    total += len(block)
                sock.shutdown(socket.SHUT_WR)
                return total
            step = max(1, len(body) // 7)
            for i in range(0, len(body), step):
                piece = body[i:i + step]
                sock.sendall(b"%x\r\n" % len(piece) + piece + b"\r\n")
            sock.sendall(b"0\r\n\r\n")
            return len(body)
        if kind == "expect-continue":
            sock.sendall(self._head(target, ctype, len(body), "Expect: 100-continue"))
            line = _read_line(sock)
            if not line.startswith(b"HTTP/1.1 100"):
                raise OSError(f"expected 100 Continue, got {line[:40]!r}")
            while _read_line(sock) not in (b"\r\n", b""):
                pass
            sock.sendall(body)
            return len(body)
        length = {"long-length": len(body) + 100,
                  "short-length": max(0, len(body) - 10)}.get(kind, len(body))
        sock.sendall(self._head(target, ctype, length))
        if kind == "truncate":
            sock.sendall(body[:cut])
            sock.shutdown(socket.SHUT_WR)
            return cut
        if kind == "long-length":
            sock.sendall(body)
            sock.shutdown(socket.SHUT_WR)
            return len(body)
        if kind == "stall":
            sock.sendall(body[:cut])
            return cut        # then wait for the server's read timeout
        if kind == "drop":
            sock.sendall(body[:cut])
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # RST
            return cut
        if kind == "slow":
            step = max(1, len(body) // 5)
            for i in range(0, len(body), step):
                sock.sendall(body[i:i + step])
                time.sleep(self.slow_pause_s)
            return len(body)
        sock.sendall(body)
        return len(body)

    def _read(self, sock: socket.socket) -> tuple[int | None, dict | None, str | None]:
        resp = http.client.HTTPResponse(sock)
        try:
            resp.begin()
            raw = resp.read()
        except (OSError, http.client.HTTPException) as exc:
            return None, None, f"{type(exc).__name__}: {exc}"
        finally:
            resp.close()
        try:
            answer = json.loads(raw) if raw else None
        except ValueError:
            answer = None
        return resp.status, answer, None


def _read_line(sock: socket.socket) -> bytes:
    out = bytearray()
    while not out.endswith(b"\n") and len(out) < 8192:
        got = sock.recv(1)
        if not got:
            break
        out += got
    return bytes(out)


def _replace_token(target: str, token: str) -> str:
    path, _, query = target.partition("?")
    parts = [p for p in query.split("&") if p and not p.startswith("token=")]
    return path + "?" + "&".join(parts + [f"token={token}"])


def _garbage_text(rng: random.Random) -> bytes:
    return rng.choice([b"<html><script>alert(1)</script></html>", b"MZ\x90\x00" + rng.randbytes(200),
                       b"%PDF-1.4\n" + rng.randbytes(100), b"GIF89a" + rng.randbytes(50),
                       rng.randbytes(rng.randrange(1, 500)), b""])
