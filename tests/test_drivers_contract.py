"""Contract tests: one abstract class per device interface, run on every backend.

Backends subclass a contract (here: scanner emulator, folder, replay, recording tap; other files
add theirs) and implement ``make_device``; set FPSTATION_DEVICE_SCANNER=URL to run it on hardware.
"""
from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import pytest

from core.io.pointcloud_io import parse_point_cloud
from drivers.base import (ContactFrame, ContactSensor, Device, DeviceState, PhoneCamera,
                          PhotoResult, RetryResult, Scanner3D, ScanResult, SequenceResult,
                          TriggerEvent, TriggerInput)
from drivers.errors import (DeviceStateError, DeviceTimeoutError, DeviceUnavailableError,
                            DriverError)
from drivers.registry import make_device

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "fixtures" / "phantom-small-seed7-index"


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


@pytest.fixture(autouse=True)
def no_leaked_fds():
    """Fail a test that leaves file descriptors (ptys, sockets, files) open."""
    before = open_fds()
    yield
    leaked = open_fds() - before
    # listdir's own descriptor is closed again; anything else is a leak
    leaked = {fd for fd in leaked if os.path.exists(f"/proc/self/fd/{fd}")}
    assert not leaked, f"test leaked file descriptors: " \
        f"{[os.readlink(f'/proc/self/fd/{fd}') for fd in leaked]}"


class DeviceContract:
    """What every device does. Subclasses implement :meth:`make_device` (an unopened device)."""

    kind: str = ""
    #: generous: the machine is shared; no test asserts on elapsed time
    timeout: float = 10.0

    def make_device(self) -> Device:
        raise NotImplementedError

    def cleanup(self) -> None:
        """Release what make_device created besides the device (servers, folders)."""

    @pytest.fixture
    def device(self):
        dev = self.make_device()
        try:
            yield dev
        finally:
            dev.close()
            self.cleanup()

    @pytest.fixture
    def opened(self, device):
        device.open()
        return device

    def test_kind(self, device):
        assert device.kind == self.kind
        assert isinstance(device, Device)

    def test_starts_closed_and_opens(self, device):
        assert device.state == DeviceState.CLOSED
        assert device.open() is device
        assert device.state == DeviceState.READY
        device.open()  # idempotent
        assert device.state == DeviceState.READY

    def test_close_is_idempotent_and_reopen_works(self, device):
        device.open()
        device.close()
        device.close()
        assert device.state == DeviceState.CLOSED
        device.open()
        assert device.state == DeviceState.READY

    def test_context_manager(self, device):
        with device as d:
            assert d.state == DeviceState.READY
        assert device.state == DeviceState.CLOSED

    def test_describe(self, opened):
        ident = opened.describe()
        assert ident.kind == self.kind
        assert ident.model and ident.serial

    def test_events_on_open_and_close(self, device):
        seen = []
        unsubscribe = device.subscribe(lambda e: seen.append((e.old, e.new)))
        device.open()
        device.close()
        unsubscribe()
        device.open()
        assert seen[0] == (DeviceState.CLOSED, DeviceState.OPENING)
        assert (DeviceState.OPENING, DeviceState.READY) in seen
        assert seen[-1][1] == DeviceState.CLOSED
        assert len(seen) == 3

    def test_a_broken_listener_does_not_break_the_device(self, device):
        device.subscribe(lambda e: 1 / 0)
        device.open()
        assert device.state == DeviceState.READY

    def test_bad_timeout_is_refused(self, opened):
        with pytest.raises(ValueError):
            self.call(opened, -1)
        with pytest.raises(ValueError):
            self.call(opened, float("nan"))
        assert opened.state == DeviceState.READY

    def test_call_on_closed_device_raises(self, device):
        with pytest.raises(DeviceStateError):
            self.call(device, self.timeout)

    def call(self, device, timeout):
        """The kind's main call (capture, wait_photo, ...)."""
        raise NotImplementedError


class ScannerContract(DeviceContract):
    kind = "scanner-3d"

    def prepare_capture(self, device) -> None:
        """Make a scan available (drop a file, ...); default: the device scans on its own."""

    def call(self, device, timeout):
        return device.capture(timeout)

    def test_capture_gives_ply(self, opened):
        assert isinstance(opened, Scanner3D)
        self.prepare_capture(opened)
        busy = []
        opened.subscribe(lambda e: busy.append(e.new))
        result = opened.capture(self.timeout)
        assert isinstance(result, ScanResult) and not result.retry
        assert result.data.startswith(b"ply")
        cloud = parse_point_cloud(result.data, "ply")
        assert len(cloud.points) > 100
        assert result.device.kind == self.kind
        assert result.timestamp.tzinfo is not None
        assert busy == [DeviceState.BUSY, DeviceState.READY]
        assert opened.state == DeviceState.READY

    def test_two_captures(self, opened):
        for _ in range(2):
            self.prepare_capture(opened)
            assert isinstance(opened.capture(self.timeout), (ScanResult, RetryResult))


class ContactSensorContract(DeviceContract):
    kind = "contact-sensor"
    n_frames = 8

    def prepare_capture(self, device) -> None:
        """Put a finger on the sensor (emulators); default: nothing."""

    def call(self, device, timeout):
        return device.capture_sequence(self.n_frames, timeout)

    def test_capture_sequence(self, opened):
        assert isinstance(opened, ContactSensor)
        self.prepare_capture(opened)
        result = opened.capture_sequence(self.n_frames, self.timeout)
        assert isinstance(result, SequenceResult)
        assert 1 <= len(result.frames) <= self.n_frames
        for frame in result.frames:
            assert isinstance(frame, ContactFrame)
            assert frame.png().startswith(b"\x89PNG")
            img = frame.array()
            assert img.ndim == 2 and img.dtype.name == "uint8"
        assert opened.state == DeviceState.READY

    def test_bad_frame_count_is_refused(self, opened):
        with pytest.raises(ValueError):
            opened.capture_sequence(0, self.timeout)

    def test_read_frame(self, opened):
        self.prepare_capture(opened)
        frame = opened.read_frame(self.timeout)
        assert isinstance(frame, (ContactFrame, RetryResult))


class PhoneCameraContract(DeviceContract):
    kind = "phone-camera"

    def provide_photo(self, device) -> None:
        """Make the phone send a photo (upload from a test client); default: nothing."""

    def make_idle(self, device) -> None:
        """Arrange that no photo comes (default: nothing is sent unless provided)."""

    def call(self, device, timeout):
        return device.wait_photo(timeout)

    def test_wait_photo(self, opened):
        assert isinstance(opened, PhoneCamera)
        self.provide_photo(opened)
        result = opened.wait_photo(self.timeout)
        assert isinstance(result, PhotoResult)
        assert result.content_type in ("image/jpeg", "image/png", "image/heic")
        assert result.data[:3] == b"\xff\xd8\xff" or result.data.startswith(b"\x89PNG") \
            or result.content_type == "image/heic"
        assert result.filename

    def test_wait_photo_times_out(self, opened):
        self.make_idle(opened)
        with pytest.raises(DeviceTimeoutError):
            opened.wait_photo(0.2)
        assert opened.state == DeviceState.READY


class TriggerInputContract(DeviceContract):
    kind = "trigger"

    def press(self, device) -> None:
        """Press the pedal (emulators)."""
        raise NotImplementedError

    def call(self, device, timeout):
        return device.wait_press(timeout)

    def test_wait_press(self, opened):
        assert isinstance(opened, TriggerInput)
        self.press(opened)
        event = opened.wait_press(self.timeout)
        assert isinstance(event, TriggerEvent)
        assert event.button

    def test_wait_press_times_out(self, opened):
        with pytest.raises(DeviceTimeoutError):
            opened.wait_press(0.2)
        assert opened.state == DeviceState.READY


# ------------------------------------------------------------------------------ our backends

class TestEmulatedSerialScanner(ScannerContract):
    def make_device(self):
        return make_device("emu://scanner?seed=4&spacing_mm=0.3")

    def test_close_from_another_thread_ends_a_capture(self):
        dev = make_device("emu://scanner?seed=4&spacing_mm=0.3&scan_s=60")
        dev.open()
        errors = []
        started = threading.Event()
        dev.subscribe(lambda e: started.set() if e.new == DeviceState.BUSY else None)

        def run():
            try:
                dev.capture(120)
            except DriverError as exc:
                errors.append(exc)
        t = threading.Thread(target=run)
        t.start()
        assert started.wait(10)
        dev.close()
        t.join()
        assert len(errors) == 1 and isinstance(errors[0], DeviceStateError)
        assert dev.state == DeviceState.CLOSED


class TestRecordingTapScanner(ScannerContract):
    """The tap is a device of the same kind; what it captures is on disk (test_replay.py)."""

    def make_device(self):
        import tempfile

        from core.session import SessionWriter
        from drivers.record import record
        self._dir = Path(tempfile.mkdtemp(prefix="fpstation-tap-"))
        writer = SessionWriter(self._dir / "s", session_id="s1", station_id="t",
                               software_version="test", operator="op", subject_pseudonym="p")
        dev, self.recorder = record(make_device("emu://scanner?seed=4&spacing_mm=0.3"), writer)
        self._steps = iter([(2, "scan-left"), (2, "scan-right"), (3, "scan-left")])
        return dev

    def prepare_capture(self, device):
        self.recorder.set_target(*next(self._steps))

    def cleanup(self):
        shutil.rmtree(self._dir, ignore_errors=True)


class TestFolderScanner(ScannerContract):
    def make_device(self):
        import tempfile
        self._dir = Path(tempfile.mkdtemp(prefix="fpstation-export-"))
        self._n = 0
        return make_device(f"folder://{self._dir}?settle_s=0.02&poll_s=0.01")

    def prepare_capture(self, device):
        self._n += 1
        src = FIXTURE / "fingers" / "02-right-index" / ("scan-left.ply" if self._n % 2
                                                         else "scan-right.ply")
        tmp = self._dir / f".scan{self._n}.part"
        shutil.copyfile(src, tmp)
        os.replace(tmp, self._dir / f"scan{self._n}.ply")

    def cleanup(self):
        shutil.rmtree(self._dir, ignore_errors=True)

    def test_a_file_is_imported_only_when_complete(self, opened):
        data = (FIXTURE / "fingers" / "02-right-index" / "scan-left.ply").read_bytes()
        path = self._dir / "late.ply"
        path.write_bytes(data[:len(data) // 2])        # the vendor software is still writing
        with pytest.raises(DeviceTimeoutError, match="no new complete"):
            opened.capture(0.3)
        with open(path, "ab") as fh:
            fh.write(data[len(data) // 2:])
        result = opened.capture(self.timeout)
        assert result.data == data and result.meta["source_file"] == "late.ply"

    def test_stl_is_converted_and_existing_files_are_skipped_or_imported(self, device):
        (self._dir / "old.ply").write_bytes(
            (FIXTURE / "fingers" / "02-right-index" / "scan-right.ply").read_bytes())
        device.open()
        stl = "solid t\n" + "".join(
            f"facet normal 0 0 1\nouter loop\nvertex {i} 0 0\nvertex {i} 1 0\n"
            f"vertex {i} 0 1\nendloop\nendfacet\n" for i in range(5)) + "endsolid t\n"
        (self._dir / "new.stl").write_text(stl)
        result = device.capture(self.timeout)
        assert result.meta["source_file"] == "new.stl"
        assert result.meta["source_format"] == "stl" and result.data.startswith(b"ply")
        assert len(parse_point_cloud(result.data, "ply").points) == result.meta["points"]
        other = make_device(f"folder://{self._dir}?existing=import&settle_s=0&poll_s=0.01")
        with other:
            names = {other.capture(self.timeout).meta["source_file"] for _ in range(2)}
        assert names == {"old.ply", "new.stl"}

    def test_an_unreadable_export_is_refused_and_the_next_one_imported(self, tmp_path):
        from drivers.folder_adapter import ExportFileError
        with make_device(f"folder://{tmp_path}?settle_s=0&give_up_s=0&poll_s=0.01") as dev:
            (tmp_path / "a-broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 9\n")
            with pytest.raises(ExportFileError, match="a-broken.ply"):
                dev.capture(self.timeout)
            shutil.copyfile(FIXTURE / "fingers" / "02-right-index" / "scan-left.ply",
                            tmp_path / "b.ply")
            assert dev.capture(self.timeout).meta["source_file"] == "b.ply"
        with pytest.raises(DeviceUnavailableError, match="does not exist"):
            make_device(f"folder://{tmp_path}/absent").open()


class TestReplayScanner(ScannerContract):
    def make_device(self):
        return make_device(f"replay://{FIXTURE}?device=scanner&loop=true")


class TestReplayContactSensor(ContactSensorContract):
    def make_device(self):
        return make_device(f"replay://{FIXTURE}?device=contact&loop=true")


class TestReplayPhoneCamera(PhoneCameraContract):
    def make_device(self):
        return make_device(f"replay://{FIXTURE}?device=phone")

    def make_idle(self, device):
        while device.remaining:
            device.wait_photo(self.timeout)


@pytest.mark.skipif(not os.environ.get("FPSTATION_DEVICE_SCANNER"),
                    reason="set FPSTATION_DEVICE_SCANNER=serial:///dev/ttyUSB0 to run on hardware")
class TestHardwareScanner(ScannerContract):
    def make_device(self):
        return make_device(os.environ["FPSTATION_DEVICE_SCANNER"])
