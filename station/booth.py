"""An emulated booth: the four emulators on their real transports (serial pty, injected USB
backend, HID, HTTP upload), fed with a phantom subject's fingers as the protocol asks for them.

Used by ``fpstation demo``, the tests and the TUI's pilot tests: the devices it builds are the
real adapters, so everything above them (supervision, the recording tap, the controller) runs
as at a real booth.
"""
from __future__ import annotations

import logging
import threading
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from core.capture import CaptureModality
from core.finger import FingerPosition

log = logging.getLogger(__name__)

__all__ = ["FingerContent", "PhantomBooth", "finger_seed", "simulate_content"]


def finger_seed(seed: int, position: int) -> int:
    """The phantom seed of one finger of the subject with seed ``seed``."""
    return int(seed) * 100 + int(position)


@dataclass(frozen=True)
class FingerContent:
    """What the devices give for one finger: PLY scans, JPEG photos, the roll's frames."""

    position: int
    seed: int
    scans: Mapping[str, bytes]
    photos: Mapping[str, bytes]
    frames: np.ndarray = field(repr=False)
    conditions: Mapping[str, object] = field(default_factory=dict)


def simulate_content(seed: int, position: int, profile: str = "small",
                     conditions: Mapping[str, object] | None = None) -> FingerContent:
    """Simulate one finger's captures (picklable: runs in a worker process)."""
    from core.io.pointcloud_io import ply_bytes
    from core.phantom.simulate import FULL, SMALL, simulate_finger

    fseed = finger_seed(seed, position)
    kind = FingerPosition(position).kind
    finger = simulate_finger(fseed, kind, FULL if profile == "full" else SMALL,
                             **dict(conditions or {}))
    return FingerContent(int(position), fseed, {s.name: ply_bytes(s.cloud) for s in finger.scans},
                         {p.name: bytes(p.jpeg) for p in finger.photos},
                         np.ascontiguousarray(finger.contact.frames), dict(conditions or {}))


class PhantomBooth:
    """Emulated scanner, contact sensor, phone and pedal, and the phantom subject's fingers.

    Parameters
    ----------
    seed : int
        The subject (each finger's phantom seed is :func:`finger_seed`).
    positions : iterable of int
        Fingers to prepare (simulated in this order, ahead of use when ``executor`` is given).
    profile : "small" or "full"
        Phantom profile (``core.phantom.simulate``).
    executor : concurrent.futures.Executor, optional
        Where to simulate (a process pool keeps it off the capture thread); in-process on
        first use when None.
    conditions : mapping of position -> simulate_finger options, optional
        Degraded captures for some fingers (``{2: {"pressure": 0.4}}``); they apply to the
        first capture of each step only, retakes get the normal finger.
    period_ms : float
        Frame period of the emulated FTIR sensor (0: as fast as it is read).
    scan_s : float
        Trigger-to-ready time of the emulated scanner.
    phone_spool : path or "none"
        Where the phone endpoint stores accepted photos before answering 201.
    prepared : mapping of position -> FingerContent, optional
        Content simulated beforehand (tests share it between booths).
    """

    def __init__(self, seed: int = 1, positions=range(1, 11), profile: str = "small", *,
                 executor: Executor | None = None,
                 conditions: Mapping[int, Mapping[str, object]] | None = None,
                 period_ms: float = 0.0, scan_s: float = 0.02,
                 phone_spool: str | Path = "none",
                 prepared: Mapping[int, FingerContent] | None = None):
        self.seed = int(seed)
        self.profile = profile
        self.positions = tuple(int(p) for p in positions)
        self.conditions = {int(k): dict(v) for k, v in (conditions or {}).items()}
        self._executor = executor
        self._futures: dict[tuple[int, bool], Future] = {}
        self._cache: dict[tuple[int, bool], FingerContent] = {
            (int(p), False): c for p, c in (prepared or {}).items()}
        self._lock = threading.Lock()
        self._presented: set[tuple[int, str]] = set()
        self.period_ms = float(period_ms)
        self.scan_s = float(scan_s)
        self.phone_spool = str(phone_spool)
        self._devices: dict | None = None
        if executor is not None:
            for p in self.positions:
                self._prefetch(p, degraded=p in self.conditions)

    # -- content ---------------------------------------------------------------------------

    def _prefetch(self, position: int, degraded: bool) -> None:
        key = (position, degraded)
        with self._lock:
            if key in self._futures or key in self._cache or self._executor is None:
                return
            cond = self.conditions.get(position) if degraded else None
            self._futures[key] = self._executor.submit(simulate_content, self.seed, position,
                                                       self.profile, cond)

    def content(self, position: int, *, degraded: bool = False) -> FingerContent:
        """The finger's simulated captures (waits for the background simulation)."""
        key = (int(position), bool(degraded and position in self.conditions))
        with self._lock:
            if key in self._cache:
                return self._cache[key]
            future = self._futures.get(key)
        if future is not None:
            content = future.result()
        else:
            cond = self.conditions.get(key[0]) if key[1] else None
            content = simulate_content(self.seed, key[0], self.profile, cond)
        with self._lock:
            self._cache[key] = content
            self._futures.pop(key, None)
        return content

    def forget(self, position: int) -> None:
        """Drop a finger's content once it is captured (the full profile's rolls are large)."""
        with self._lock:
            for key in [k for k in self._cache if k[0] == position]:
                del self._cache[key]

    # -- devices ---------------------------------------------------------------------------

    def devices(self) -> dict:
        """The four devices (built once, not opened): real adapters over the emulators."""
        if self._devices is not None:
            return self._devices
        from drivers.hid_pedal.emulator import from_url as pedal_from_url
        from drivers.phone.adapter import PhoneHttpCamera
        from drivers.scanner_serial.adapter import EmulatedSerialScanner
        from drivers.scanner_serial.emulator import ScannerEmulator
        from drivers.usb_sensor.emulator import from_url as contact_from_url
        from drivers.usb_sensor.emulator import ramp_frames

        self.scanner_emulator = ScannerEmulator(seed=self.seed, scans=[b"ply\n"],
                                                scan_s=self.scan_s)
        scanner = EmulatedSerialScanner(self.scanner_emulator, url="emu://scanner",
                                        settings={})
        contact = contact_from_url(f"emu://contact?period_ms={self.period_ms:g}&seed={self.seed}",
                                   frames=ramp_frames(640, 640, 2))
        self.contact_emulator = contact.emulator
        spool = self.phone_spool
        phone = PhoneHttpCamera(f"http://127.0.0.1:0?spool={spool}&read_timeout=5")
        pedal = pedal_from_url("emu://pedal")
        self.pedal_emulator = pedal.hidapi.pedal
        self._devices = {"scanner": scanner, "contact": contact, "phone": phone,
                         "trigger": pedal}
        return self._devices

    def present(self, request, phone_url: str | None = None):
        """Put the finger the request asks for on its device (the subject does what the
        instruction says). For a photo, the phone posts it now (over HTTP, to ``phone_url``);
        returns the post's result then, else None."""
        position, step = int(request.position), request.step
        first = (position, step) not in self._presented
        self._presented.add((position, step))
        content = self.content(position, degraded=first and not request.is_retake)
        nxt = [p for p in self.positions if p > position]
        if nxt and self._executor is not None:
            self._prefetch(nxt[0], degraded=nxt[0] in self.conditions)
        self.devices()
        if request.modality == CaptureModality.SCAN_3D:
            self.scanner_emulator.load_scans([content.scans[step]])
            return None
        if request.modality == CaptureModality.CONTACT_FRAME:
            self.contact_emulator.load_frames(content.frames)
            return None
        if phone_url is None:
            raise ValueError("a photo needs the phone endpoint's URL (controller.phone_url)")
        from drivers.phone.emulator import PhoneEmulator
        result = PhoneEmulator(phone_url).post(content.photos[step], filename=f"{step}.jpg")
        if result.status != 201:
            log.warning("phone upload of %s answered %s", step, result.status)
        return result

    def reject_upload(self, phone_url: str, kind: str = "not-image"):
        """Post an upload the endpoint refuses (a fault of ``drivers.phone.emulator``)."""
        from drivers.phone.emulator import Fault, PhoneEmulator
        return PhoneEmulator(phone_url).post(b"\xff\xd8\xff not really", Fault(kind))

    def press_pedal(self, button: str = "main") -> None:
        """Press the foot pedal once (the operator's foot)."""
        self.devices()
        self.pedal_emulator.press(button)

    def unplug(self, role: str, down_s: float = 0.3) -> None:
        """Pull a device's cable (it comes back after ``down_s`` / a few enumerations)."""
        self.devices()
        if role == "scanner":
            self.scanner_emulator.unplug(down_s)
        elif role == "contact":
            self.contact_emulator.unplug()
        else:
            raise ValueError(f"cannot unplug the {role} of the emulated booth")
