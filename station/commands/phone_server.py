"""``fpstation phone-server``: run the phone camera endpoint alone and store accepted photos as captures.

Prints the URL (with its token) on the first line of stdout, then one JSON line per stored capture.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from core.capture import DeviceIdentity
from drivers.phone.server import (AcceptedPhoto, PhoneServer, PhoneServerConfig, PhotoStore,
                                  is_loopback, qr_text)
from drivers.phone.upload import DEFAULT_MAX_BYTES, UploadError, check_token_format
from station.errors import UsageError

EPILOG = """\
Open the URL on the phone (same Wi-Fi; bind to the station's Wi-Fi address with --bind), take
the photo and send it. Each accepted photo is stored in --out as <sha256>.<ext> with a capture
record <sha256>.json, and announced on stdout as one JSON line. Refused uploads are logged on
stderr. Stop with Ctrl-C (or --count N to stop after N photos). See docs/protocols/phone-upload.md.
"""


def register(sub) -> None:
    p = sub.add_parser("phone-server", help="serve the phone camera upload page and store the photos",
                       description=__doc__, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="interface address to listen on (default 127.0.0.1, loopback only; "
                        "give the Wi-Fi address, or 0.0.0.0, for a real phone)")
    p.add_argument("--port", type=int, default=8765, metavar="P",
                   help="TCP port (default 8765; 0 picks a free one)")
    p.add_argument("--token", default=None, metavar="T",
                   help="the URL's token (8-128 of A-Z a-z 0-9 - _; default: a fresh random one)")
    p.add_argument("--out", default="phone-photos", metavar="DIR",
                   help="folder for the stored captures (default ./phone-photos)")
    p.add_argument("--max-bytes", type=int, default=DEFAULT_MAX_BYTES, metavar="N",
                   help=f"size limit of one upload in bytes (default {DEFAULT_MAX_BYTES})")
    p.add_argument("--read-timeout", type=float, default=10.0, metavar="S",
                   help="seconds a phone may stay silent mid-upload before it gets 408 (default 10)")
    p.add_argument("--step", default="photo", help="capture step recorded with each photo (default 'photo')")
    p.add_argument("--count", type=int, default=0, metavar="N",
                   help="stop after N stored photos (default 0: run until interrupted)")
    p.add_argument("--qr", action="store_true",
                   help="also draw the URL as a QR code on stderr (needs the 'qrcode' package)")
    p.add_argument("--verbose", action="store_true", help="log every request on stderr")
    p.set_defaults(func=run)


def _config(args) -> PhoneServerConfig:
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port {args.port} is not a TCP port; use 0-65535 (0: any free port)")
    if args.max_bytes <= 0:
        raise UsageError(f"--max-bytes must be a positive number of bytes, got {args.max_bytes}")
    if not args.read_timeout > 0:
        raise UsageError(f"--read-timeout must be positive, got {args.read_timeout}")
    if args.count < 0:
        raise UsageError(f"--count must be 0 or more, got {args.count}")
    if args.token is not None:
        try:
            check_token_format(args.token)
        except UploadError as exc:
            raise UsageError(f"--token: {exc}") from None
    return PhoneServerConfig(bind=args.bind, port=args.port, token=args.token,
                             max_bytes=args.max_bytes, read_timeout_s=args.read_timeout)


def run(args) -> int:
    config = _config(args)
    if args.qr and qr_text("x") is None:
        raise UsageError("--qr needs the 'qrcode' package: pip install qrcode")
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(message)s")
    store = PhotoStore(Path(args.out), step=args.step)
    out_lock = threading.Lock()
    stored = 0
    done = threading.Event()

    def sink(photo: AcceptedPhoto) -> dict:
        nonlocal stored
        extra = store(photo)          # on disk, hashed, before the phone hears 201
        line = {"sha256": photo.sha256, "path": str(store.folder / photo.name),
                "capture": str(store.folder / (photo.sha256 + ".json")), "bytes": len(photo.data),
                "kind": photo.info.kind.name, "width": photo.info.width, "height": photo.info.height,
                "duplicate": extra["duplicate"], "timestamp": photo.received.isoformat()}
        with out_lock:
            print(json.dumps(line), flush=True)
            stored += 1
            if args.count and stored >= args.count:
                done.set()
        return extra

    server = PhoneServer(sink, config)
    server.start()
    try:
        store.device = DeviceIdentity("phone-camera", model="browser upload",
                                      serial=f"{server.host}:{server.port}",
                                      firmware="fpstation-phone/1", url=server.public_url)
        print(server.url, flush=True)
        if not is_loopback(config.bind):
            print(f"fpstation phone-server: listening on {config.bind} (not loopback): anyone on "
                  "this network who has the URL can upload", file=sys.stderr, flush=True)
        if args.qr:
            print(qr_text(server.url), file=sys.stderr, flush=True)
        _wait(done)
    finally:
        server.stop()
    return 0


def _wait(done: threading.Event) -> None:
    """Block until ``done`` is set, Ctrl-C or SIGTERM."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
