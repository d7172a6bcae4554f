"""The phone endpoint over real HTTP on 127.0.0.1: token and path (403), limits (413), content (415), storage.

Also the PhoneCamera adapter, the ``fpstation phone-server`` command, and a seeded fault run of 60+ faults.
"""
from __future__ import annotations

import hashlib
import http.client
import io
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from PIL import Image

from core.capture import Capture, DeviceIdentity, sha256_file
from core.capture import CaptureModality
from drivers.base import PhoneCamera, PhotoResult
from drivers.errors import DeviceStateError, DeviceTimeoutError, DeviceUnavailableError, DeviceURLError
from drivers.phone.adapter import SPOOL_ENV, PhoneHttpCamera, default_spool_dir
from drivers.phone.emulator import (EXPECTED, Fault, PhoneEmulator, build_form, phantom_photos,
                                    seeded_script)
from drivers.phone.server import PhoneServer, PhoneServerConfig, PhotoStore, lan_address
from drivers.registry import open_device

REPO = Path(__file__).resolve().parents[1]
FUZZ = os.environ.get("FPSTATION_FUZZ") == "1"


@pytest.fixture(autouse=True)
def no_leaked_fds():
    """Fail a test that leaves sockets or files open (like tests/test_drivers_contract.py)."""
    if not Path("/proc/self/fd").is_dir():
        yield
        return
    before = set(os.listdir("/proc/self/fd"))
    yield
    leaked = {fd for fd in set(os.listdir("/proc/self/fd")) - before
              if os.path.exists(f"/proc/self/fd/{fd}")}
    assert not leaked, f"test leaked file descriptors: {[os.readlink(f'/proc/self/fd/{fd}') for fd in leaked]}"


@pytest.fixture(scope="module")
def photos() -> list[bytes]:
    return phantom_photos(seed=4)


@pytest.fixture
def serve(tmp_path):
    """Start PhoneServers (stored in tmp_path/out unless a sink is given); all stopped at the end."""
    started = []

    def start(sink=None, **config) -> PhoneServer:
        server = PhoneServer(sink or PhotoStore(tmp_path / "out"), PhoneServerConfig(**config))
        server.start()
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


def _request(server: PhoneServer, method: str, target: str, body: bytes | None = None,
             headers: dict | None = None) -> tuple[int, dict, bytes]:
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    try:
        conn.request(method, target, body, headers or {})
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), resp.read()
    finally:
        conn.close()


def _post(server: PhoneServer, photo: bytes, target: str | None = None, **form) -> tuple[int, dict]:
    body, ctype = build_form(photo, **form)
    status, _, raw = _request(server, "POST", target or f"/?token={server.token}", body,
                              {"Content-Type": ctype})
    return status, json.loads(raw)


def _raw_exchange(server: PhoneServer, head: bytes) -> tuple[int, bytes]:
    """Send only ``head`` (request line and headers), then read the answer."""
    with socket.create_connection(server.address, timeout=5) as sock:
        sock.sendall(head)
        resp = http.client.HTTPResponse(sock)
        resp.begin()
        return resp.status, resp.read()


def _png(w=40, h=30) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (120, 80, 60)).save(buf, "PNG")
    return buf.getvalue()


def _heic() -> bytes:
    box = lambda t, b: struct.pack(">I", 8 + len(b)) + t + b
    return (box(b"ftyp", b"heic\x00\x00\x00\x00mif1heic") + box(b"meta", b"\x00" * 4 + box(b"hdlr", b"\x00" * 25))
            + box(b"mdat", b"\x01" * 64))


# --------------------------------------------------------------------------- page and token


def test_page_is_served_on_the_tokened_url(serve):
    server = serve()
    assert server.url.startswith("http://127.0.0.1:") and server.url.endswith(f"/?token={server.token}")
    status, headers, body = _request(server, "GET", f"/?token={server.token}")
    page = body.decode()
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert '<input id="photo" type="file" accept="image/*" capture="environment" name="photo" required>' in page
    assert f'action="{server.url}"' in page and 'enctype="multipart/form-data"' in page
    assert headers["Referrer-Policy"] == "no-referrer" and headers["Cache-Control"] == "no-store"
    assert "default-src 'none'" in headers["Content-Security-Policy"]


@pytest.mark.parametrize("target", [
    "/", "/?token=", "/?token=wrong-token-value", "/?tok=RIGHT", "/?token=RIGHT&token=RIGHT",
    "/upload?token=RIGHT", "/../?token=RIGHT", "//?token=RIGHT", "/index.html?token=RIGHT",
    "/?token=RIGHTx", "/?token=%00"])
def test_no_wrong_token_or_other_path_is_403(serve, photos, target):
    got = []
    server = serve(sink=lambda p: got.append(p) or {})
    target = target.replace("RIGHT", server.token)
    status, _, body = _request(server, "GET", target)
    assert status == 403 and ("token" in body.decode() or "path" in body.decode())
    status, answer = _post(server, photos[0], target)
    assert status == 403 and answer["reason"] == "forbidden"
    assert got == [] and server.counts[403] == 2


def test_other_methods(serve):
    server = serve()
    assert _request(server, "PUT", f"/?token={server.token}", b"x")[0] == 405
    assert _request(server, "DELETE", "/?token=nope")[0] == 403


# --------------------------------------------------------------------------- limits


def test_413_is_decided_from_content_length_before_reading(serve):
    server = serve(max_bytes=100_000)
    head = (f"POST /?token={server.token} HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; "
            f"boundary=B\r\nContent-Length: 5000000000\r\n\r\n").encode()
    status, body = _raw_exchange(server, head)      # no byte of the body was ever sent
    assert status == 413 and b"limit is 100000 bytes" in body
    assert server.rejections[-1]["body_read"] == 0


def test_413_answers_expect_100_continue(serve):
    server = serve(max_bytes=1000)
    head = (f"POST /?token={server.token} HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; "
            "boundary=B\r\nContent-Length: 1001\r\nExpect: 100-continue\r\n\r\n").encode()
    status, _ = _raw_exchange(server, head)
    assert status == 413


def test_413_is_enforced_while_reading_a_chunked_body(serve, photos):
    server = serve(max_bytes=200_000)
    result = PhoneEmulator(server.url, max_bytes=200_000).post(photos[0], Fault("oversize-chunked"))
    assert result.status == 413
    assert server.rejections[-1]["body_read"] <= 200_000


def test_body_larger_than_limit_with_honest_length(serve, photos):
    server = serve(max_bytes=len(photos[0]) // 2)
    status, answer = _post(server, photos[0])
    assert status == 413 and answer["reason"] == "too-large"


# --------------------------------------------------------------------------- content


def test_415_for_non_images_and_misleading_names_or_types(serve, photos, tmp_path):
    server = serve()
    cases = [dict(photo=b"<html>hi</html>", filename="photo.jpg"),
             dict(photo=b"MZ\x90\x00" + bytes(200), filename="photo.jpg", content_type="image/jpeg"),
             dict(photo=photos[0], filename="photo.png"),
             dict(photo=photos[0], filename="photo.jpg", content_type="image/png"),
             dict(photo=photos[0], filename="photo.jpg.exe"),
             dict(photo=_png(), filename="photo.jpg", content_type="image/jpeg"),
             dict(photo=photos[0][:len(photos[0]) // 3], filename="photo.jpg")]
    for case in cases:
        status, answer = _post(server, case.pop("photo"), **case)
        assert status == 415, case
        assert answer["reason"] == "unsupported-media" and answer["error"]
    assert server.counts[415] == len(cases) and server.counts[201] == 0
    assert list((tmp_path / "out").iterdir()) == []


def test_415_for_a_non_multipart_body(serve, photos):
    server = serve()
    status, _, body = _request(server, "POST", f"/?token={server.token}", photos[0],
                               {"Content-Type": "image/jpeg"})
    assert status == 415 and b"multipart/form-data" in body


def test_rejections_are_logged(serve, caplog):
    server = serve()
    with caplog.at_level("WARNING", logger="fpstation.phone"):
        _post(server, b"not an image", filename="../../x.jpg")
    line = caplog.records[-1].getMessage()
    assert "refused: 415" in line and "'../../x.jpg'" in line and "127.0.0.1" in line


def test_logs_never_show_the_token(serve, caplog):
    server = serve()
    with caplog.at_level("DEBUG", logger="fpstation.phone"):
        _request(server, "GET", f"/?token={server.token}")
        _raw_exchange(server, f"BAD{server.token} x\r\n\r\n".encode())
    assert "GET /?token=***" in caplog.text and server.token not in caplog.text


# --------------------------------------------------------------------------- storage


def test_accepted_photo_is_stored_as_a_capture_with_its_sha256(serve, photos, tmp_path):
    server = serve()
    status, answer = _post(server, photos[1], filename="IMG_0001.JPG")
    digest = hashlib.sha256(photos[1]).hexdigest()
    assert status == 201 and answer["sha256"] == digest and answer["duplicate"] is False
    assert (answer["width"], answer["height"], answer["kind"]) == (480, 640, "jpeg")
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == [f"{digest}.jpg", f"{digest}.json"]
    assert sha256_file(out / f"{digest}.jpg") == digest
    rec = json.loads((out / f"{digest}.json").read_text())
    cap = Capture(rec["modality"], rec["step"], rec["path"], rec["sha256"],
                  DeviceIdentity.from_dict(rec["device"]),
                  __import__("datetime").datetime.fromisoformat(rec["timestamp"]), rec["quality"], rec["meta"])
    assert cap.modality is CaptureModality.PHOTO and cap.path == f"{digest}.jpg"
    assert _post(server, photos[1])[1]["duplicate"] is True


def test_png_and_heic_are_accepted(serve, tmp_path):
    server = serve()
    png, heic = _png(), _heic()
    assert _post(server, png, filename="a.png", content_type="image/png")[0] == 201
    status, answer = _post(server, heic, filename="IMG_1.HEIC", content_type="image/heic")
    assert status == 201 and answer["kind"] == "heic" and answer["width"] is None
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert f"{hashlib.sha256(heic).hexdigest()}.heic" in names
    assert f"{hashlib.sha256(png).hexdigest()}.png" in names


def test_client_file_names_never_reach_the_file_system(serve, photos, tmp_path):
    server = serve()
    evil = ["../../evil.jpg", "/tmp/evil.jpg", "..\\..\\evil.jpg", "C:\\evil.jpg", "a/../../b.jpg",
            "evil.jpg\x00.png", "~/.ssh/evil.jpg", "x" * 900 + ".jpg", "évil 😀.jpeg"]
    for i, name in enumerate(evil):
        photo = photos[i % 3]
        status, answer = _post(server, photo, filename=name)
        assert status in (201, 415), name
        if status == 201:
            assert answer["path"] == f"{hashlib.sha256(photo).hexdigest()}.jpg"
    out = tmp_path / "out"
    stored = {p.name for p in out.iterdir()}
    assert stored == {f"{hashlib.sha256(p).hexdigest()}.{e}" for p in photos for e in ("jpg", "json")}
    everything = {p.name for p in tmp_path.rglob("*")} | {p.name for p in Path("/tmp").glob("evil*")}
    assert not any("evil" in n or n == "b.jpg" for n in everything)


def test_sink_failure_is_507_and_the_server_goes_on(serve, photos):
    calls = []

    def sink(photo):
        calls.append(photo)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return {}

    server = serve(sink=sink)
    status, answer = _post(server, photos[0])
    assert status == 507 and "could not store" in answer["error"]
    assert _post(server, photos[0])[0] == 201


# --------------------------------------------------------------------------- binding and connections


def _listening(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp{,6}) listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if int(hexport, 16) == port and fields[3] == "0A":  # LISTEN
                found.add(addr)
    return found


def test_default_bind_is_loopback_only(serve):
    server = serve()
    host, port = server.address
    assert host == "127.0.0.1"
    if Path("/proc/net/tcp").exists():
        assert _listening(port) == {"0100007F"}           # 127.0.0.1, nothing on 0.0.0.0 or ::
    lan = lan_address()
    if not lan.startswith("127."):
        with pytest.raises(OSError):
            socket.create_connection((lan, port), timeout=2).close()


def test_other_interfaces_only_when_configured(serve):
    server = serve(bind="0.0.0.0", advertise="station.local")
    assert server.url.startswith(f"http://station.local:{server.port}/?token=")
    if Path("/proc/net/tcp").exists():
        assert _listening(server.port) == {"00000000"}


def test_too_many_connections_get_503(serve):
    server = serve(max_connections=1, read_timeout_s=5.0)
    with socket.create_connection(server.address, timeout=5) as idle:
        idle.sendall(b"GET /?token=")             # holds the only slot: an unfinished request line
        status, _ = _raw_exchange(server, b"GET / HTTP/1.1\r\n\r\n")
        assert status == 503
        idle.sendall(server.token.encode() + b" HTTP/1.1\r\nHost: x\r\n\r\n")
        resp = http.client.HTTPResponse(idle)
        resp.begin()
        assert resp.status == 200
        resp.read()


def test_stop_ends_a_stalled_upload_at_once(photos):
    server = PhoneServer(lambda p: {}, PhoneServerConfig(read_timeout_s=60, request_timeout_s=600))
    server.start()
    body, ctype = build_form(photos[0])
    sock = socket.create_connection(server.address, timeout=30)
    try:
        sock.sendall((f"POST /?token={server.token} HTTP/1.1\r\nHost: x\r\nContent-Type: {ctype}\r\n"
                      f"Content-Length: {len(body)}\r\n\r\n").encode() + body[:1000])
        _request(server, "GET", f"/?token={server.token}")   # the stalled upload is being served
        began = time.monotonic()
        server.stop()
        assert time.monotonic() - began < 30                  # not the 60 s read timeout
        try:
            assert sock.recv(100) == b""                      # the server closed its end
        except ConnectionResetError:
            pass
    finally:
        sock.close()
    assert not any(t.name.startswith("phone-server") for t in threading.enumerate())


def test_bad_port_is_a_clear_error(serve):
    server = serve()
    from drivers.phone.server import PhoneServerError
    with pytest.raises(PhoneServerError, match="cannot listen on 127.0.0.1 port"):
        PhoneServer(lambda p: {}, PhoneServerConfig(port=server.port)).start()


# --------------------------------------------------------------------------- the fault run


def _fault_run(serve, photos, tmp_path, script, threads=1):
    max_bytes = 256 * 1024
    # A good client is never silent for long; the read timeout is far above its pauses (0.01 s) so
    # that a loaded machine cannot turn a good upload into a 408, and only `stall` faults hit it.
    server = serve(max_bytes=max_bytes, read_timeout_s=1.5)
    emu = PhoneEmulator(server.url, timeout_s=5.0, max_bytes=max_bytes)
    results = []
    lock = threading.Lock()

    def work(part):
        got = emu.run(photos, part)
        with lock:
            results.extend(got)

    parts = [script[i::threads] for i in range(threads)]
    workers = [threading.Thread(target=work, args=(p,)) for p in parts]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    wrong = [(r.fault, r.status, r.error) for r in results if not r.as_expected]
    assert not wrong, wrong
    out = tmp_path / "out"
    acked = {r.sha256 for r in results if r.acknowledged}
    for digest in acked:                                  # every acknowledged photo is on disk
        assert sha256_file(out / f"{digest}.jpg") == digest
        assert json.loads((out / f"{digest}.json").read_text())["sha256"] == digest
    assert {p.stem for p in out.glob("*.jpg")} == acked  # and nothing refused was stored
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*"))
    # the server still serves
    assert emu.get_page()[0] == 200
    assert emu.post(photos[0]).status == 201
    return server, results


def test_seeded_fault_run_server_survives_and_keeps_every_acknowledged_photo(serve, photos, tmp_path):
    script = seeded_script(seed=2026, n=66, kinds=[k for k in EXPECTED if k != "stall"])
    script.insert(17, Fault("stall", at=0.4))     # one read timeout (each costs read_timeout_s)
    server, results = _fault_run(serve, photos, tmp_path, script)
    faults = [r for r in results if r.fault.kind not in ("none", "chunked", "slow", "expect-continue")]
    assert len(faults) >= 50
    kinds = {r.fault.kind for r in results}
    assert kinds == set(EXPECTED)                   # every kind of fault struck at least once
    assert server.counts[408] >= 1 and server.counts[413] >= 2


def test_concurrent_fault_run(serve, photos, tmp_path):
    kinds = [k for k in EXPECTED if k != "stall"]
    _fault_run(serve, photos, tmp_path, seeded_script(seed=7, n=40, kinds=kinds), threads=4)


@pytest.mark.skipif(not FUZZ, reason="set FPSTATION_FUZZ=1 for the 10,000-request fault run")
def test_fuzz_fault_run_10k(serve, photos, tmp_path):
    kinds = [k for k in EXPECTED if k != "stall"]
    _fault_run(serve, photos, tmp_path, seeded_script(seed=99, n=10_000, kinds=kinds), threads=4)


# --------------------------------------------------------------------------- the adapter


def test_adapter_is_a_phone_camera_from_the_registry(photos):
    with open_device("http://127.0.0.1:0?token=abcdefgh1234&timeout=2") as cam:
        assert isinstance(cam, PhoneCamera) and isinstance(cam, PhoneHttpCamera)
        assert "abcdefgh1234" not in cam.url and "token=***" in cam.url
        ident = cam.describe()
        assert ident.kind == "phone-camera" and "abcdefgh1234" not in ident.url
        assert cam.phone_url.endswith("/?token=abcdefgh1234")
        emu = PhoneEmulator(cam.phone_url)
        assert emu.post(photos[2], filename="IMG_9.jpg").status == 201
        result = cam.wait_photo(2.0)
        assert isinstance(result, PhotoResult) and result.data == photos[2]
        assert result.content_type == "image/jpeg"
        assert result.filename == hashlib.sha256(photos[2]).hexdigest() + ".jpg"
        assert result.meta["client_filename"] == "IMG_9.jpg" and result.device == ident
        with pytest.raises(DeviceTimeoutError, match="no photo arrived"):
            cam.wait_photo(0.05)


def test_adapter_close_ends_a_wait_and_frees_the_port():
    cam = PhoneHttpCamera("http://")              # no address given: loopback, any free port
    cam.open()
    host, port = cam.server.address
    assert host == "127.0.0.1" and port > 0
    errors = []
    started = threading.Event()

    def wait():
        started.set()
        try:
            cam.wait_photo(30)
        except Exception as exc:  # noqa: BLE001 - the test inspects it
            errors.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    started.wait()
    cam.close()
    t.join(5)
    assert not t.is_alive() and isinstance(errors[0], (DeviceStateError, DeviceUnavailableError))
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))                   # the port is free again


def test_adapter_spool_stores_before_acknowledging(tmp_path, photos):
    with PhoneHttpCamera(f"http://127.0.0.1:0?spool={tmp_path / 'spool'}&queue=1") as cam:
        emu = PhoneEmulator(cam.phone_url)
        first = emu.post(photos[0])
        assert first.status == 201 and (tmp_path / "spool" / f"{first.sha256}.jpg").is_file()
        assert emu.post(photos[1]).status == 507         # queue full: the phone is told to resend
        assert cam.wait_photo(1).data == photos[0]


def test_adapter_spools_by_default_and_only_spool_none_keeps_photos_in_memory(tmp_path, photos,
                                                                              monkeypatch):
    monkeypatch.setenv(SPOOL_ENV, str(tmp_path / "default-spool"))
    assert default_spool_dir() == tmp_path / "default-spool"
    with PhoneHttpCamera("http://127.0.0.1:0") as cam:          # no spool option given
        sent = PhoneEmulator(cam.phone_url).post(photos[0])
        assert sent.status == 201
        stored = tmp_path / "default-spool" / f"{sent.sha256}.jpg"
        assert stored.is_file() and stored.with_suffix(".json").is_file()
        assert hashlib.sha256(stored.read_bytes()).hexdigest() == sent.sha256
    monkeypatch.setenv(SPOOL_ENV, str(tmp_path / "unused"))
    with PhoneHttpCamera("http://127.0.0.1:0?spool=none") as cam:
        assert PhoneEmulator(cam.phone_url).post(photos[1]).status == 201
        assert cam.wait_photo(1).data == photos[1]
    assert not (tmp_path / "unused").exists()


def test_default_spool_dir_follows_the_state_folder(monkeypatch, tmp_path):
    monkeypatch.delenv(SPOOL_ENV, raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    if sys.platform not in ("win32", "darwin"):
        assert default_spool_dir() == tmp_path / "state" / "fpstation" / "phone-spool"
    assert default_spool_dir().name == "phone-spool"


@pytest.mark.parametrize("url, words", [
    ("http://127.0.0.1:0?colour=red", "unknown option"), ("http://127.0.0.1:99999", "out of range"),
    ("http://127.0.0.1:0/upload", "no path"), ("http://127.0.0.1:0?token=short", "token"),
    ("http://127.0.0.1:0?max_bytes=0", "at least")])
def test_adapter_url_errors(url, words):
    with pytest.raises(DeviceURLError, match=words):
        PhoneHttpCamera(url)


def test_adapter_open_fails_clearly_on_a_busy_port():
    with PhoneHttpCamera("http://127.0.0.1:0") as first:
        with pytest.raises(DeviceUnavailableError, match="cannot listen"):
            PhoneHttpCamera(f"http://127.0.0.1:{first.server.port}").open()


# --------------------------------------------------------------------------- the shared contract

try:  # the abstract contract of every PhoneCamera backend (tests/test_drivers_contract.py)
    from test_drivers_contract import PhoneCameraContract
except ImportError:  # pragma: no cover - the contract file is another engineer's
    PhoneCameraContract = None

_CONTRACT_PHOTO: list[bytes] = []


def _contract_photo() -> bytes:
    if not _CONTRACT_PHOTO:
        _CONTRACT_PHOTO.extend(phantom_photos(seed=8, count=1))
    return _CONTRACT_PHOTO[0]


if PhoneCameraContract is not None:
    class TestPhoneHttpCameraContract(PhoneCameraContract):
        """The shared PhoneCamera contract on the real HTTP backend; photos come from the emulator."""

        def make_device(self):
            from drivers.registry import make_device
            return make_device("http://127.0.0.1:0?timeout=10")

        def provide_photo(self, device):
            result = PhoneEmulator(device.phone_url).post(_contract_photo())
            assert result.status == 201, result


# --------------------------------------------------------------------------- the command


def _cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "station.cli", "phone-server", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_phone_server_command_prints_the_url_then_one_json_line_per_capture(tmp_path, photos):
    proc = _cli("--port", "0", "--out", str(tmp_path / "caps"), "--count", "2", "--max-bytes", "300000")
    watchdog = threading.Timer(60, proc.kill)    # a hung command fails the test instead of hanging it
    watchdog.start()
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and "/?token=" in url
        emu = PhoneEmulator(url)
        assert emu.get_page()[0] == 200
        assert emu.post(photos[0], Fault("not-image")).status == 415
        assert emu.post(photos[0], Fault("bad-token")).status == 403
        assert emu.post(photos[0], Fault("oversize")).status == 413
        acked = [emu.post(p) for p in photos[:2]]
        assert [r.status for r in acked] == [201, 201]
        lines = [json.loads(proc.stdout.readline()) for _ in acked]
        assert proc.wait(timeout=10) == 0
    finally:
        watchdog.cancel()
        watchdog.join()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        stderr = proc.stderr.read()
        proc.stdout.close()
        proc.stderr.close()
    assert [ln["sha256"] for ln in lines] == [r.sha256 for r in acked]
    for ln in lines:
        assert sha256_file(ln["path"]) == ln["sha256"] and Path(ln["capture"]).is_file()
    assert "refused: 415" in stderr and "refused: 403" in stderr and "refused: 413" in stderr


def test_phone_server_command_usage_errors(tmp_path, capsys):
    from station.cli import main

    for args, words in ((["--token", "bad token"], "--token"), (["--max-bytes", "0"], "--max-bytes"),
                        (["--port", "70000"], "--port")):
        assert main(["phone-server", *args, "--out", str(tmp_path / "x")]) == 1
        out, err = capsys.readouterr()
        assert words in err and out == ""


def test_qr_text_of_the_url():
    from drivers.phone.server import qr_text

    text = qr_text("http://127.0.0.1:8765/?token=abcdefgh")
    try:
        import qrcode  # noqa: F401
    except ImportError:
        assert text is None
        return
    rows = text.splitlines()
    assert len(rows) > 10 and len(set(map(len, rows))) == 1   # a square block of characters
