"""An emulated FTIR contact sensor as a pyusb backend: ``usb.core.find(backend=FtirEmulator(...))``.

Descriptors, vendor requests and a bulk-in stream of phantom frames, with scripted faults as data;
``emu://contact?seed=..&faults=..`` opens the real USB adapter over it. Deterministic by seed.
"""
from __future__ import annotations

# URL grammar (``emu://contact``), every option optional:
#   seed=INT           phantom finger and fault randomness (default 0)
#   finger=KIND        phantom finger kind (thumb, index, ...; default index)
#   frames=phantom|ramp  frame content: phantom FTIR frames (default) or a cheap synthetic ramp
#   size=WxH           frame size of the ramp source (phantom frames are 640x640)
#   period_ms=FLOAT    sensor frame period (default 20 ms = 50 frames/s; 0 = as fast as read)
#   faults=SPEC        comma-separated ``kind@frame[:param]``, or ``random:N`` (N random faults)
#   span=INT           frames over which random faults are spread (default 120)
#   serial=TEXT        the emulated serial number (default EMU-FTIR-<seed>)
#   no_answer_ms, slow_ms, unplug_ms, unplug_polls, garbage_bytes: default fault parameters
#   timeout=FLOAT, transfer_ms=INT, exposure_us=INT: passed to the adapter
# Fault kinds (the frame number counts frames the sensor tries to send since it was created):
#   unplug      the sensor vanishes before that frame; it re-enumerates after ``unplug_polls``
#               enumerations (or ``unplug_ms`` on the emulator clock when polls=0) with the same
#               serial, a new bus address and its sequence counter restarted at 0
#   no_answer   neither bulk nor control transfers answer for ``param`` ms (then it resumes)
#   slow        that frame comes ``param`` ms late
#   garbage     ``param`` random bytes (with a false magic in them) precede the frame
#   corrupt     random bytes of the frame (header or payload) are changed
#   crc         one payload byte is changed (header intact, the payload CRC fails)
#   truncate    the transfer ends after ``param`` bytes (default: a random cut)
#   drop        the frame is never sent (its sequence number is skipped)
#   stall       the next vendor control request is answered with a STALL (EPIPE)
import array
import errno
import random
import threading
import time
import zlib
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable, Iterable

import numpy as np
import usb.backend
import usb.core

from drivers.faults import ScriptedFault
from drivers.usb_sensor import protocol as P

__all__ = ["VID", "PID", "FAULT_KINDS", "Fault", "parse_faults", "random_faults",
           "EmulatorConfig", "FtirEmulator", "phantom_frames", "ramp_frames", "from_url",
           "emu_options"]

#: Placeholder IDs from the pid.codes open-source vendor (the real sensor's go in the config).
VID = 0x1209
PID = 0x7F01

FAULT_KINDS = ("unplug", "no_answer", "slow", "garbage", "corrupt", "crc", "truncate", "drop",
               "stall")
#: Kinds ``random:N`` draws from, with weights (unplugs are rarer: each costs a reconnection).
_RANDOM_WEIGHTS = {"unplug": 1, "no_answer": 2, "slow": 2, "garbage": 3, "corrupt": 3, "crc": 3,
                   "truncate": 3, "drop": 3, "stall": 1}

_STRINGS = {1: "fpstation emulator", 2: "FTIR contact sensor (emulated)"}
_LANGID_EN_US = 0x0409
_EP_IN = 0x81
_PACKET = 512


class Fault(ScriptedFault):
    """One scripted fault: ``kind`` at emitted frame number ``at``; ``param`` depends on kind."""

    KINDS = FAULT_KINDS
    FIRST = 0
    UNIT = "frame"


def parse_faults(text: str, *, seed: int = 0, span: int = 120) -> list[Fault]:
    """Parse ``kind@frame[:param],...`` or ``random:N``; raises ValueError naming the bad item."""
    faults: list[Fault] = []
    for item in (t.strip() for t in (text or "").split(",")):
        if not item:
            continue
        if item.startswith("random:"):
            try:
                n = int(item[7:])
            except ValueError:
                raise ValueError(f"fault {item!r}: expected random:N with N an integer") from None
            faults += random_faults(n, seed=seed, span=span)
            continue
        kind, at_sign, rest = item.partition("@")
        if not at_sign:
            raise ValueError(f"fault {item!r}: expected kind@frame[:param], e.g. garbage@3:100")
        at, colon, param = rest.partition(":")
        try:
            faults.append(Fault(kind, int(at), float(param) if colon else None))
        except ValueError as exc:
            raise ValueError(f"fault {item!r}: {exc}") from None
    return sorted(faults, key=lambda f: f.at)


def random_faults(n: int, *, seed: int = 0, span: int = 120,
                  kinds: Iterable[str] | None = None) -> list[Fault]:
    """``n`` faults drawn by seed, spread over frames ``1..span`` (several may share a frame)."""
    if n < 0 or span < 1:
        raise ValueError(f"random faults need n >= 0 and span >= 1, got n={n}, span={span}")
    rng = random.Random(f"faults-{seed}")
    names = list(kinds or _RANDOM_WEIGHTS)
    weights = [_RANDOM_WEIGHTS.get(k, 1) for k in names]
    out = [Fault(rng.choices(names, weights)[0], rng.randint(1, span)) for _ in range(n)]
    return sorted(out, key=lambda f: f.at)


def phantom_frames(seed: int = 0, kind: str = "index") -> np.ndarray:
    """The (F, 640, 640) uint8 rolling sequence of a small-profile phantom (cached, read-only)."""
    return _phantom_frames(int(seed), str(getattr(kind, "value", kind)))


@lru_cache(maxsize=4)
def _phantom_frames(seed: int, kind: str) -> np.ndarray:
    from core.phantom.simulate import SMALL, simulate_finger
    frames = np.ascontiguousarray(simulate_finger(seed, kind, SMALL).contact.frames, np.uint8)
    frames.setflags(write=False)
    return frames


def ramp_frames(width: int = 640, height: int = 640, count: int = 4) -> np.ndarray:
    """Cheap synthetic frames (diagonal ramps, distinct per frame) for fast protocol tests."""
    y, x = np.mgrid[0:height, 0:width]
    frames = np.stack([((x + y + 37 * k) % 251).astype(np.uint8) for k in range(count)])
    frames.setflags(write=False)
    return frames


@dataclass
class EmulatorConfig:
    """Everything the emulated sensor does; all times in seconds on the emulator clock."""

    seed: int = 0
    serial: str | None = None
    model: str = "FTIR-EMU-640"
    firmware: str = "1.4.2"
    ppi: int = 500
    frame_period_s: float = 0.02
    faults: list[Fault] = field(default_factory=list)
    no_answer_s: float = 0.05
    slow_s: float = 0.03
    unplug_s: float = 0.05
    unplug_polls: int = 2          # > 0: back after this many enumerations while absent
    garbage_bytes: int = 300
    buffer_frames: int = 0         # > 0: frames the host did not read in time are dropped
    exposure_us: int = 2000
    vid: int = VID
    pid: int = PID
    permission_denied: bool = False  # open() fails with EACCES (as without the udev rule)

    def __post_init__(self) -> None:
        if self.serial is None:
            self.serial = f"EMU-FTIR-{self.seed}"


class _Desc:
    """A descriptor: pyusb reads its fields as attributes."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


class _DevId:
    """What ``enumerate_devices`` yields: one plug-in of the sensor (a new one after a replug)."""

    def __init__(self, generation: int, address: int):
        self.generation = generation
        self.address = address


class _Handle:
    def __init__(self, dev: _DevId):
        self.dev = dev
        self.claimed: set[int] = set()
        self.open = True


def _usb_error(text: str, code: int) -> usb.core.USBError:
    cls = usb.core.USBTimeoutError if code == errno.ETIMEDOUT else usb.core.USBError
    return cls(text, None, code)


class FtirEmulator(usb.backend.IBackend):
    """A pyusb backend whose one device is an emulated FTIR sensor.

    Parameters
    ----------
    frames : (F, H, W) uint8 array
        Frame content; the stream plays it back and forth (a rolling finger). Default: the seed's
        phantom rolling sequence.
    config : EmulatorConfig
    clock : callable returning seconds (default ``time.monotonic``); waits use it too, through
        ``wait(seconds)`` (default: an event wait that :meth:`shutdown` interrupts).

    Attributes
    ----------
    emitted : list of dict
        One record per frame the sensor tried to send: ``n`` (emission number), ``generation``
        (plug-in count), ``sequence``, ``content`` (index into ``frames``), ``faults`` (kinds
        applied), ``ready`` (``time.perf_counter()`` when the frame was available).
    log : list of str
        Control requests and fault events, for tests and the docs.
    """

    def __init__(self, frames: np.ndarray | None = None, config: EmulatorConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self.config = config or EmulatorConfig()
        if frames is None:
            frames = phantom_frames(self.config.seed)
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.dtype != np.uint8 or len(frames) == 0:
            raise ValueError(f"frames must be a non-empty (F, H, W) uint8 array, got "
                             f"{frames.dtype} {frames.shape}")
        self.frames = frames
        self.height, self.width = int(frames.shape[1]), int(frames.shape[2])
        self._payloads = [np.ascontiguousarray(f).tobytes() for f in frames]
        self._crcs = [zlib.crc32(p) for p in self._payloads]
        self.clock = clock
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._rng = random.Random(f"emulator-{self.config.seed}")
        self._faults: dict[int, list[Fault]] = {}
        for f in self.config.faults:
            self._faults.setdefault(int(f.at), []).append(f)
        self.emitted: list[dict] = []
        self.log: list[str] = []
        self.boot = self.clock()
        self.generation = 0
        self.address = 5
        self.present = True
        self._absent_polls = 0
        self._back_at = 0.0
        self._emission = 0            # frames the sensor tried to send, over its whole life
        self._content = 0             # position in the back-and-forth playback
        self._sequence = 0
        self._streaming = False
        self._next_ready = 0.0
        self._pending = memoryview(b"")
        self._mute_until = 0.0        # no answer until then
        self._stall_next = False
        self._configured = 0
        self.exposure_us = self.config.exposure_us
        self.unplugs = 0
        self.replugs = 0
        self._closed = False

    def load_frames(self, frames: np.ndarray) -> None:
        """Play this (F, H, W) uint8 content from its first frame on (another finger on the
        glass); the frame size must stay the one IDENTIFY announced."""
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.dtype != np.uint8 or len(frames) == 0 or \
                frames.shape[1:] != (self.height, self.width):
            raise ValueError(f"frames must be a non-empty (F, {self.height}, {self.width}) uint8 "
                             f"array, got {frames.dtype} {frames.shape}")
        payloads = [np.ascontiguousarray(f).tobytes() for f in frames]
        crcs = [zlib.crc32(p) for p in payloads]
        with self._lock:
            self.frames, self._payloads, self._crcs = frames, payloads, crcs
            self._content = 0

    # -- scripted events ----------------------------------------------------------------

    def unplug(self) -> None:
        """Pull the cable now (stays away until :meth:`replug` or the configured polls/time)."""
        with self._lock:
            if self.present:
                self.present = False
                self.unplugs += 1
                self._streaming = False
                self._pending = memoryview(b"")
                self._absent_polls = 0
                self._back_at = self.clock() + self.config.unplug_s
                self.log.append(f"unplug (generation {self.generation})")
            self._wake.set()

    def replug(self) -> None:
        """Plug the sensor back in: a new generation and bus address, sequence restarted."""
        with self._lock:
            if not self.present:
                self.present = True
                self.replugs += 1
                self.generation += 1
                self.address += 1
                self._sequence = 0
                self._configured = 0
                self._mute_until = 0.0
                self.exposure_us = self.config.exposure_us
                self.log.append(f"replug (generation {self.generation})")

    def mute(self, seconds: float) -> None:
        """Answer no transfer for ``seconds`` from now (``float("inf")``: never; 0: answer again)."""
        with self._lock:
            self._mute_until = self.clock() + seconds if seconds > 0 else 0.0
            self.log.append(f"mute {seconds:g} s" if seconds > 0 else "unmute")
        self._wake.set()

    def shutdown(self) -> None:
        """End every wait at once (used when a test or the station tears down)."""
        self._closed = True
        self._wake.set()

    def _maybe_back(self) -> None:
        cfg = self.config
        if self.present:
            return
        if cfg.unplug_polls > 0:
            self._absent_polls += 1
            if self._absent_polls > cfg.unplug_polls:
                self.replug()
        elif self.clock() >= self._back_at:
            self.replug()

    # -- waiting ------------------------------------------------------------------------

    def _wait(self, seconds: float) -> None:
        if seconds > 0 and not self._closed:
            self._wake.wait(seconds)
            self._wake.clear()

    def _check(self, handle: _Handle) -> None:
        if self._closed:
            raise _usb_error("emulator shut down", errno.ENODEV)
        if not self.present or handle.dev.generation != self.generation or not handle.open:
            raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)

    # -- enumeration and descriptors ----------------------------------------------------

    def enumerate_devices(self):
        with self._lock:
            self._maybe_back()
            if self.present:
                return [_DevId(self.generation, self.address)]
            return []

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev):
        c = self.config
        return _Desc(bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0,
                     bDeviceSubClass=0, bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=c.vid,
                     idProduct=c.pid, bcdDevice=0x0142, iManufacturer=1, iProduct=2,
                     iSerialNumber=3, bNumConfigurations=1, address=dev.address, bus=1,
                     port_number=3, port_numbers=(3,), speed=3)

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError(config)
        return _Desc(bLength=9, bDescriptorType=2, wTotalLength=25, bNumInterfaces=1,
                     bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=50,
                     extra_descriptors=[])

    def get_interface_descriptor(self, dev, intf, alt, config):
        if intf != 0 or alt != 0 or config != 0:
            raise IndexError((intf, alt, config))
        return _Desc(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
                     bNumEndpoints=1, bInterfaceClass=0xFF, bInterfaceSubClass=0,
                     bInterfaceProtocol=0, iInterface=0, extra_descriptors=[])

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if ep != 0 or intf != 0 or alt != 0 or config != 0:
            raise IndexError((ep, intf, alt, config))
        return _Desc(bLength=7, bDescriptorType=5, bEndpointAddress=_EP_IN, bmAttributes=0x02,
                     wMaxPacketSize=_PACKET, bInterval=0, bRefresh=0, bSynchAddress=0,
                     extra_descriptors=[])

    # -- handles ------------------------------------------------------------------------

    def open_device(self, dev):
        with self._lock:
            if not self.present or dev.generation != self.generation:
                raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)
            if self.config.permission_denied:
                raise _usb_error("Access denied (insufficient permissions)", errno.EACCES)
            return _Handle(dev)

    def close_device(self, dev_handle):
        dev_handle.open = False

    def set_configuration(self, dev_handle, config_value):
        with self._lock:
            self._check(dev_handle)
            self._configured = config_value

    def get_configuration(self, dev_handle):
        with self._lock:
            self._check(dev_handle)
            return self._configured

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        with self._lock:
            self._check(dev_handle)

    def claim_interface(self, dev_handle, intf):
        with self._lock:
            self._check(dev_handle)
            dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle, intf):
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        return None

    def attach_kernel_driver(self, dev_handle, intf):
        return None

    def clear_halt(self, dev_handle, ep):
        with self._lock:
            self._check(dev_handle)

    def reset_device(self, dev_handle):
        with self._lock:
            self._check(dev_handle)
            self._streaming = False
            self._pending = memoryview(b"")

    # -- control transfers --------------------------------------------------------------

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        with self._lock:
            self._check(dev_handle)
            mute = self._mute_until - self.clock()
        if mute > 0:
            self._wait(min(mute, timeout / 1000.0))
            with self._lock:
                self._check(dev_handle)
                if self._mute_until > self.clock():
                    raise _usb_error("Operation timed out", errno.ETIMEDOUT)
        with self._lock:
            self._check(dev_handle)
            rtype = bmRequestType & 0x60
            if rtype == 0x00 and bRequest == 6 and bmRequestType & 0x80:  # GET_DESCRIPTOR
                return self._answer(data, self._descriptor(wValue >> 8, wValue & 0xFF))
            if rtype != 0x40:
                raise _usb_error("Pipe error (request not supported)", errno.EPIPE)
            if self._stall_next:
                self._stall_next = False
                self.log.append(f"stall request {bRequest:#x}")
                raise _usb_error("Pipe error (endpoint stalled)", errno.EPIPE)
            return self._vendor(bmRequestType, bRequest, wValue, data)

    @staticmethod
    def _answer(buff, payload: bytes):
        n = min(len(buff), len(payload))
        buff[:n] = array.array("B", payload[:n])
        return n

    def _descriptor(self, dtype: int, index: int) -> bytes:
        if dtype != 3:
            raise _usb_error("Pipe error (descriptor not supported)", errno.EPIPE)
        if index == 0:
            return bytes([4, 3]) + _LANGID_EN_US.to_bytes(2, "little")
        text = {**_STRINGS, 3: self.config.serial}.get(index)
        if text is None:
            raise _usb_error("Pipe error (no such string)", errno.EPIPE)
        raw = text.encode("utf-16-le")
        return bytes([2 + len(raw), 3]) + raw

    def _vendor(self, rtype: int, req: int, value: int, data):
        inbound = bool(rtype & 0x80)
        if req == P.REQ_IDENTIFY and inbound:
            ident = P.Identity(P.VERSION, self.config.firmware, self.width, self.height,
                               self.config.ppi, int(self.config.frame_period_s * 1e6),
                               self.config.model)
            return self._answer(data, P.encode_identity(ident))
        if req == P.REQ_GET_EXPOSURE and inbound:
            return self._answer(data, self.exposure_us.to_bytes(4, "little"))
        if req == P.REQ_GET_STATUS and inbound:
            status = int(self._streaming) | ((self._sequence & 0xFFFF) << 8)
            return self._answer(data, status.to_bytes(4, "little"))
        if req == P.REQ_SET_EXPOSURE and not inbound:
            try:
                self.exposure_us = P.decode_exposure(bytes(data))
            except P.ProtocolError:
                raise _usb_error("Pipe error (bad exposure request)", errno.EPIPE) from None
            if not P.EXPOSURE_MIN_US <= self.exposure_us <= P.EXPOSURE_MAX_US:
                raise _usb_error("Pipe error (exposure out of range)", errno.EPIPE)
            self.log.append(f"exposure {self.exposure_us}")
            return len(data)
        if req == P.REQ_START and not inbound:
            self._streaming = True
            self._pending = memoryview(b"")
            self._next_ready = self.clock()
            self.log.append("start")
            return 0
        if req == P.REQ_STOP and not inbound:
            self._streaming = False
            self._pending = memoryview(b"")
            self.log.append("stop")
            return 0
        raise _usb_error(f"Pipe error (unknown vendor request {req:#x})", errno.EPIPE)

    # -- the bulk-in stream -------------------------------------------------------------

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        deadline = self.clock() + timeout / 1000.0
        while True:
            with self._lock:
                self._check(dev_handle)
                if ep != _EP_IN:
                    raise _usb_error("Pipe error (no such endpoint)", errno.EPIPE)
                now = self.clock()
                if len(self._pending) and self._mute_until <= now:
                    n = min(len(buff), len(self._pending))
                    memoryview(buff).cast("B")[:n] = self._pending[:n]
                    self._pending = self._pending[n:]
                    return n
                wait = None
                if self._mute_until > now:
                    wait = self._mute_until - now
                elif not self._streaming:
                    wait = deadline - now
                elif self._next_ready > now:
                    wait = self._next_ready - now
                else:
                    wait = self._emit(now)
                    if wait is None:
                        continue
            left = deadline - self.clock()
            if left <= 0:
                raise _usb_error("Operation timed out", errno.ETIMEDOUT)
            self._wait(min(wait, left))
            if self._closed:
                raise _usb_error("emulator shut down", errno.ENODEV)

    def _emit(self, now: float) -> float | None:
        """Prepare the next transfer; returns None when one is ready, else seconds to wait."""
        cfg = self.config
        n = self._emission
        faults = self._faults.pop(n, [])
        kinds = [f.kind for f in faults]
        for f in faults:
            if f.kind == "unplug":
                self.log.append(f"fault {f}")
                self.unplug()
                self._faults.setdefault(n, []).extend(x for x in faults if x.kind != "unplug")
                raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)
            if f.kind == "no_answer":
                self._mute_until = now + (cfg.no_answer_s if f.param is None else f.param / 1000)
                self._faults.setdefault(n, []).extend(x for x in faults if x.kind != "no_answer")
                self.log.append(f"fault {f}")
                return self._mute_until - now
            if f.kind == "slow":
                self._next_ready = now + (cfg.slow_s if f.param is None else f.param / 1000)
                self._faults.setdefault(n, []).extend(x for x in faults if x.kind != "slow")
                self.log.append(f"fault {f}")
                return self._next_ready - now
            if f.kind == "stall":
                self._stall_next = True
        if cfg.buffer_frames > 0 and cfg.frame_period_s > 0:
            late = int((now - self._next_ready) / cfg.frame_period_s)
            if late > cfg.buffer_frames:  # the sensor's buffer overflowed while nobody read
                lost = late - cfg.buffer_frames
                self._sequence += lost
                self._emission += lost
                self._next_ready += lost * cfg.frame_period_s
                self.log.append(f"overflow: {lost} frames lost")
        self._emission += 1
        seq = self._sequence
        self._sequence = (self._sequence + 1) & 0xFFFFFFFF
        content = self._next_content()
        self._next_ready = max(self._next_ready + cfg.frame_period_s, now) \
            if cfg.frame_period_s > 0 else now
        record = {"n": n, "generation": self.generation, "sequence": seq, "content": content,
                  "faults": kinds, "ready": time.perf_counter()}
        self.emitted.append(record)
        if "drop" in kinds:
            return 0.0 if cfg.frame_period_s <= 0 else max(self._next_ready - now, 0.0)
        ts = int((now - self.boot) * 1e6)
        data = P.encode_frame(seq, self.width, self.height, self._payloads[content], ts,
                              crc=self._crcs[content])
        for kind in kinds:
            data = self._damage(kind, data, faults)
        self._pending = memoryview(data)
        return None

    def _next_content(self) -> int:
        count = len(self.frames)
        if count == 1:
            return 0
        period = 2 * (count - 1)
        k = self._content % period
        self._content += 1
        return k if k < count else period - k

    def _damage(self, kind: str, data: bytes, faults: list[Fault]) -> bytes:
        rng = self._rng
        param = next((f.param for f in faults if f.kind == kind), None)
        if kind == "garbage":
            size = int(param) if param is not None else self.config.garbage_bytes
            junk = bytearray(rng.getrandbits(8) for _ in range(size))
            if size >= 8:  # a false magic inside the garbage, as a resync test
                at = rng.randrange(0, size - 4)
                junk[at:at + 4] = P.MAGIC
            return bytes(junk) + data
        if kind == "corrupt":
            buf = bytearray(data)
            for _ in range(rng.randint(1, 8)):
                buf[rng.randrange(len(buf))] ^= 1 + rng.randrange(255)
            return bytes(buf)
        if kind == "crc":
            buf = bytearray(data)
            buf[P.HEADER_SIZE + rng.randrange(len(buf) - P.HEADER_SIZE)] ^= 0x40
            return bytes(buf)
        if kind == "truncate":
            keep = int(param) if param is not None else rng.randrange(1, len(data))
            return data[:max(0, min(keep, len(data) - 1))]
        return data


def emu_options():
    """The ``emu://contact`` URL options (see the grammar at the top of this module)."""
    from drivers.url import Option
    return [
        Option("seed", int, 0, minimum=0, help="phantom and fault seed"),
        Option("finger", str, "index", help="phantom finger kind"),
        Option("frames", str, "phantom", choices=("phantom", "ramp")),
        Option("size", str, "640x640", help="WxH of the ramp frames"),
        Option("period_ms", float, 20.0, minimum=0.0),
        Option("faults", str, ""),
        Option("span", int, 120, minimum=1),
        Option("serial", str, None),
        Option("no_answer_ms", float, 50.0, minimum=0.0),
        Option("slow_ms", float, 30.0, minimum=0.0),
        Option("unplug_ms", float, 50.0, minimum=0.0),
        Option("unplug_polls", int, 2, minimum=0),
        Option("garbage_bytes", int, 300, minimum=0),
        Option("timeout", float, 10.0, minimum=0.001),
        Option("transfer_ms", int, 200, minimum=1),
        Option("exposure_us", int, 2000, minimum=P.EXPOSURE_MIN_US, maximum=P.EXPOSURE_MAX_US),
    ]


def from_url(url="emu://contact", **kwargs):
    """The ``emu://contact`` factory: a :class:`~drivers.usb_sensor.adapter.UsbContactSensor`
    (not yet opened) over a fresh :class:`FtirEmulator`, which is its ``.emulator`` attribute.

    Keyword arguments override :class:`EmulatorConfig` fields (``faults=[Fault(...)]``,
    ``permission_denied=True``, ...); ``frames=`` gives the frame content directly.
    """
    from drivers.errors import DeviceURLError
    from drivers.url import format_url, parse_url
    from drivers.usb_sensor.adapter import UsbContactSensor

    parsed = parse_url(url)
    if parsed.netloc not in ("contact", "ftir"):
        raise DeviceURLError(f"{url}: the FTIR emulator is emu://contact, not emu://{parsed.netloc}")
    opts = parsed.options(emu_options())
    try:
        faults = parse_faults(opts["faults"], seed=opts["seed"], span=opts["span"])
    except ValueError as exc:
        raise DeviceURLError(f"{url}: {exc}") from None
    if opts["frames"] == "ramp":
        try:
            w, h = (int(v) for v in opts["size"].lower().split("x"))
        except ValueError:
            raise DeviceURLError(f"{url}: size must be WxH, e.g. 640x640") from None
        frames = ramp_frames(w, h)
    else:
        frames = phantom_frames(opts["seed"], opts["finger"])
    config = EmulatorConfig(seed=opts["seed"], serial=opts["serial"],
                            frame_period_s=opts["period_ms"] / 1000.0, faults=faults,
                            no_answer_s=opts["no_answer_ms"] / 1000.0,
                            slow_s=opts["slow_ms"] / 1000.0, unplug_s=opts["unplug_ms"] / 1000.0,
                            unplug_polls=opts["unplug_polls"],
                            garbage_bytes=opts["garbage_bytes"])
    frames = kwargs.pop("frames", frames)
    unknown = sorted(k for k in kwargs if not hasattr(config, k))
    if unknown:
        raise TypeError(f"emu://contact: unknown keyword argument(s) {', '.join(unknown)}")
    config = replace(config, **kwargs)
    emu = FtirEmulator(frames, config)
    usb_url = format_url("usb", f"{config.vid:04x}:{config.pid:04x}", "",
                         {"serial": config.serial, "transfer_ms": opts["transfer_ms"],
                          "exposure_us": opts["exposure_us"]})
    sensor = UsbContactSensor(usb_url, backend=emu, timeout=opts["timeout"])
    sensor.emulator = emu
    return sensor
