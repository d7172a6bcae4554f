"""Recorded sessions on disk: the crash-safe SessionWriter, read_session and verify_session.

A session is a folder holding session.json and the raw captures (spec: docs/formats/session.md).
"""
from __future__ import annotations

import contextlib
import os
import threading
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping, Sequence

from core.atomic import TEMP_SUFFIX, atomic_write_bytes, fsync_dir
from core.capture import (Capture, CaptureModality, DeviceIdentity, sha256_bytes, sha256_file,
                          utc_now)
from core.errors import InputError, SessionError, SessionFormatError, SessionIntegrityError
from core.finger import FingerPosition
from core.session_manifest import (CONTACT_DIR, FINGERS_DIR, FORMAT_NAME, FORMAT_VERSION,
                                   MANIFEST_NAME, MULTIPAGE_EXTENSIONS, PROTOCOL_STEPS,
                                   READABLE_VERSIONS, SAMPLED_FRAME_COUNT, STEP_NAMES, TRUTH_DIR,
                                   FingerRecord, ProtocolStep, SessionCapture, SessionLookupError,
                                   SessionManifest, SessionWriteError, StationInfo, StepRecord,
                                   StepStatus, current_captures, extension_of,
                                   finger_folder_name, format_timestamp, is_safe_component,
                                   normalise_meta, normalise_quality, parse_timestamp,
                                   payload_problem, protocol_step, relpath_problem, sample_indices,
                                   sniff_extension, step_problem)

__all__ = [
    "CONTACT_DIR", "FINGERS_DIR", "FORMAT_NAME", "FORMAT_VERSION", "MANIFEST_NAME",
    "PROTOCOL_STEPS", "READABLE_VERSIONS", "SAMPLED_FRAME_COUNT", "STEP_NAMES", "TRUTH_DIR",
    "FingerRecord", "ProtocolStep", "Session", "SessionCapture", "SessionLookupError",
    "SessionManifest", "SessionProblem", "SessionWriteError", "SessionWriter", "StationInfo",
    "StepRecord", "StepStatus", "finger_folder_name", "format_timestamp", "parse_timestamp",
    "protocol_step", "read_session", "sample_indices", "verify_session",
]


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------

class _StepState:
    """Mutable state of one step while recording."""

    def __init__(self, status: StepStatus = StepStatus.PENDING,
                 captures: Iterable[SessionCapture] = (), reason: str | None = None):
        self.status = status
        self.captures: list[SessionCapture] = list(captures)
        self.reason = reason


class SessionWriter:
    """Records a session folder, crash-safely, one capture at a time.

    Every payload is written atomically (temporary file, fsync, rename) and hashed before
    :meth:`add_capture` returns — the return is the acknowledgement — and the manifest is then
    rewritten atomically, so after a crash at any point ``session.json`` parses and lists only
    complete files. Use it as a context manager: a clean exit calls :meth:`finish`; an exception
    leaves the session unfinished (``"finished": null``) but readable.

    Parameters
    ----------
    folder : path
        The session folder. It must not exist, or be empty, unless ``resume`` is true.
    session_id, station_id, software_version, operator, subject_pseudonym : str
        Header fields of the manifest (required for a new session; when resuming they may be
        omitted and, if given, must match the recorded ones).
    started : datetime, optional
        Timezone-aware start time; defaults to ``clock()``.
    clock : callable, optional
        Returns the current aware UTC datetime; defaults to :func:`core.capture.utc_now`. Phantom
        sessions pass a synthetic clock so that the output is byte-identical per seed.
    fingers : iterable of int, optional
        Finger positions to declare at once with every step pending; other fingers are added when
        first used.
    resume : bool
        Continue the unfinished session already in ``folder`` (it is verified first). A folder
        without a manifest gets a new session.

    Raises
    ------
    SessionWriteError
        The folder already holds a session (and ``resume`` is false), or is not empty, or a
        header field is missing, or the session to resume is finished or differs.
    """

    def __init__(self, folder: str | os.PathLike, *, session_id: str | None = None,
                 station_id: str | None = None, software_version: str | None = None,
                 operator: str | None = None, subject_pseudonym: str | None = None,
                 started: datetime | None = None,
                 clock: Callable[[], datetime] | None = None,
                 fingers: Iterable[int] | None = None, resume: bool = False):
        self.folder = Path(folder)
        self._clock = clock or utc_now
        self._lock = threading.RLock()
        self._batch_depth = 0
        self._dirty = False
        self._closed = False
        self._fingers: dict[FingerPosition, dict[str, _StepState]] = {}
        self._truth: dict[str, str] = {}
        self._files: set[str] = set()
        self._ids: set[str] = set()
        self._finished: datetime | None = None
        self._synced_dirs: set[Path] = set()
        fingers = list(fingers or ())
        header = {"session_id": session_id, "station_id": station_id,
                  "software_version": software_version, "operator": operator,
                  "subject_pseudonym": subject_pseudonym}
        manifest_path = self.folder / MANIFEST_NAME
        if manifest_path.exists():
            if not resume:
                raise SessionWriteError(
                    f"{manifest_path}: a session is already recorded here; pass resume=True to "
                    "continue it, or choose a new folder")
            self._load(header)
        else:
            if self.folder.exists() and (not self.folder.is_dir() or any(
                    not p.name.endswith(TEMP_SUFFIX) for p in self.folder.iterdir())):
                raise SessionWriteError(
                    f"{self.folder}: not an empty folder and holds no {MANIFEST_NAME}; a new "
                    "session needs a new or empty folder")
            missing = [k for k, v in header.items() if not v]
            if missing:
                raise SessionWriteError(f"{self.folder}: a new session needs "
                                        f"{', '.join(missing)} (non-empty strings)")
            bad = [k for k, v in header.items() if not isinstance(v, str)]
            if bad:
                raise SessionWriteError(f"{self.folder}: {', '.join(bad)} must be strings")
            self._header = header
            self._started = self._aware(started if started is not None else self._clock(),
                                        "started")
        for position in fingers:
            self._finger(position)
        if not manifest_path.exists() or fingers:
            try:
                self._ensure_dir(self.folder)
            except OSError as exc:
                raise SessionWriteError(f"{self.folder}: cannot create the session folder: "
                                        f"{exc}") from exc
            self._write_manifest()

    # -- context manager ------------------------------------------------------------------

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            if not self._closed:
                self.finish()
            return
        with contextlib.suppress(SessionError):  # keep the original exception visible
            self.close()

    def close(self) -> None:
        """Stop writing without finishing: the session stays resumable (``finished`` is null)."""
        with self._lock:
            if self._dirty and not self._closed:
                self._write_manifest()
            self._closed = True

    # -- public operations ----------------------------------------------------------------

    @property
    def manifest(self) -> SessionManifest:
        """The manifest as it stands (what ``session.json`` holds outside a :meth:`batch`)."""
        with self._lock:
            return self._build()

    @contextlib.contextmanager
    def batch(self) -> Iterator["SessionWriter"]:
        """Defer manifest rewrites to the end of the block (for the many frames of a roll).

        Payloads are still written atomically and hashed before each :meth:`add_capture`
        returns; ``session.json`` is rewritten once when the block ends (also on an exception),
        so after a crash it lists a prefix of the complete files.
        """
        with self._lock:
            self._batch_depth += 1
        try:
            yield self
        finally:
            with self._lock:
                self._batch_depth -= 1
                if self._batch_depth == 0 and self._dirty and not self._closed:
                    self._write_manifest()

    def add_capture(self, position: int | FingerPosition, step: str, data: bytes, *,
                    device: DeviceIdentity, timestamp: datetime | None = None,
                    filename: str | None = None, quality: Mapping[str, float] | None = None,
                    meta: Mapping | None = None, frame_index: int | None = None,
                    sampled: bool = False, sampled_pages: Sequence[int] | None = None,
                    retake_of: str | None = None) -> SessionCapture:
        """Write one raw capture, hash it, list it in the manifest and return it.

        Parameters
        ----------
        position : int
            ISO finger position 1..10.
        step : str
            One of :data:`STEP_NAMES`.
        data : bytes
            The payload in the step's standard format (PLY, JPEG/PNG, PNG frame or multi-page
            TIFF); its first bytes are checked against the format.
        device : DeviceIdentity
            The device that made the capture.
        timestamp : datetime, optional
            Aware capture time; defaults to ``clock()``.
        filename : str, optional
            A plain file name (no ``/``, no ``..``) with an extension the step accepts; it is
            placed in the finger's folder (``contact/`` for contact frames). By default the writer
            names the file (``scan-left.ply``, ``contact/frame-007.png``, ``...-retake1...``) and
            picks the extension from the payload's signature.
        quality : mapping of str to float, optional
            Quality figures (finite numbers).
        meta : mapping, optional
            Any JSON data the device or stage wants kept with the capture.
        frame_index : int, optional
            Contact frames: index in the rolling sequence (default: the next index, or the
            replaced frame's index for a retake).
        sampled : bool
            Contact frames: one of the eight sampled frames.
        sampled_pages : sequence of int, optional
            Multi-page sequence file: the sampled page indices.
        retake_of : str, optional
            Id of the capture this one replaces (same finger and step); the earlier file stays.

        Returns
        -------
        SessionCapture
            The capture as the manifest lists it (path relative to the session).

        Raises
        ------
        SessionWriteError
            Bad arguments, a protocol violation, a finished writer, or the disk refused the
            write (then nothing was recorded and the manifest is unchanged).
        SessionIntegrityError
            The file read back does not match the payload's hash.
        """
        with self._lock:
            self._check_open()
            pos = self._position(position)
            proto = self._step(step)
            where = f"finger {int(pos):02d} ({pos.label}), step {proto.name!r}"
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise SessionWriteError(f"{where}: the payload must be bytes, got "
                                        f"{type(data).__name__}")
            data = bytes(data)
            if not data:
                raise SessionWriteError(f"{where}: the payload is empty; nothing to record")
            if not isinstance(device, DeviceIdentity):
                raise SessionWriteError(f"{where}: device must be a DeviceIdentity, got "
                                        f"{type(device).__name__}")
            moment = self._aware(timestamp if timestamp is not None else self._clock(),
                                 f"{where}: timestamp")
            try:
                quality_n = normalise_quality(quality)
                meta_n = normalise_meta(meta)
            except InputError as exc:
                raise SessionWriteError(f"{where}: {exc}") from None
            state = self._finger(pos)[proto.name]
            current = current_captures(state.captures)
            replaced = None
            if retake_of is not None:
                replaced = next((c for c in state.captures if c.id == retake_of), None)
                if replaced is None:
                    raise SessionWriteError(f"{where}: retake_of {retake_of!r} is not a capture "
                                            "of this finger and step")
                if replaced.id not in {c.id for c in current}:
                    newer = next(c.id for c in state.captures if c.retake_of == retake_of)
                    raise SessionWriteError(f"{where}: capture {retake_of!r} was already "
                                            f"replaced by {newer!r}; retake that one instead")
            elif not proto.multi and current:
                raise SessionWriteError(f"{where}: the step already has capture "
                                        f"{current[0].id!r}; pass retake_of={current[0].id!r} "
                                        "to retake it")
            ext = self._extension(proto, filename, data, where)
            multipage = ext in MULTIPAGE_EXTENSIONS
            pages: tuple[int, ...] = ()
            if proto.modality != CaptureModality.CONTACT_FRAME:
                if frame_index is not None or sampled or sampled_pages:
                    raise SessionWriteError(f"{where}: frame_index, sampled and sampled_pages "
                                            "are for contact frames only")
            elif multipage:
                if frame_index is not None or sampled:
                    raise SessionWriteError(f"{where}: a multi-page sequence file marks its "
                                            "sampled frames with sampled_pages")
                pages = tuple(sorted(set(sampled_pages or ())))
                if any(isinstance(p, bool) or not isinstance(p, int) or p < 0 for p in pages):
                    raise SessionWriteError(f"{where}: sampled_pages must be page indices >= 0")
            else:
                if sampled_pages:
                    raise SessionWriteError(f"{where}: sampled_pages is only for multi-page "
                                            f"files ({', '.join(MULTIPAGE_EXTENSIONS)})")
                if frame_index is None:
                    if replaced is not None and replaced.frame_index is not None:
                        frame_index = replaced.frame_index
                    else:
                        used = [c.frame_index for c in state.captures
                                if c.frame_index is not None]
                        frame_index = max(used) + 1 if used else 0
                if isinstance(frame_index, bool) or not isinstance(frame_index, int) \
                        or frame_index < 0:
                    raise SessionWriteError(f"{where}: frame_index must be an integer >= 0, "
                                            f"got {frame_index!r}")
                clash = [c.id for c in current
                         if c.frame_index == frame_index and c is not replaced]
                if clash:
                    raise SessionWriteError(f"{where}: frame {frame_index} is already recorded "
                                            f"as {clash[0]!r}; pass retake_of={clash[0]!r} to "
                                            "replace it")
            rel = self._name(pos, proto, filename, ext, frame_index, multipage, replaced, where)
            cap_id = self._new_id(pos, proto, len(state.captures) + 1)
            candidate = SessionCapture(
                modality=proto.modality, step=proto.name, path=rel, sha256="0" * 64,
                device=device, timestamp=moment, quality=quality_n, meta=meta_n, id=cap_id,
                position=pos, size=len(data), frame_index=frame_index if not multipage else None,
                sampled=bool(sampled), sampled_pages=pages, retake_of=retake_of)
            new_status = state.status
            if not proto.multi:
                new_status = StepStatus.DONE
            elif state.status == StepStatus.SKIPPED:
                new_status = StepStatus.PENDING
            problem = step_problem(StepRecord(proto.name, proto.modality, new_status,
                                              tuple(state.captures) + (candidate,)), pos)
            if problem is None and proto.multi:
                count = sum(c.sampled_count for c in current_captures(
                    state.captures + [candidate]))
                if count > SAMPLED_FRAME_COUNT:
                    problem = (f"this would mark {count} frames sampled; a rolling sequence has "
                               f"exactly {SAMPLED_FRAME_COUNT}")
            if problem:
                raise SessionWriteError(f"{where}: {problem}")
            sha = self._write_file(rel, data, where)
            capture = replace(candidate, sha256=sha)
            old_status, old_reason = state.status, state.reason
            state.captures.append(capture)
            state.status = new_status
            if new_status != StepStatus.SKIPPED:
                state.reason = None
            try:
                self._changed()
            except BaseException:
                state.captures.pop()
                state.status, state.reason = old_status, old_reason
                raise
            self._files.add(rel)
            self._ids.add(cap_id)
            return capture

    def add_truth_file(self, relpath: str, data: bytes) -> str:
        """Write a ground-truth file under ``truth/`` (phantom sessions) and list its hash.

        Parameters
        ----------
        relpath : str
            Path inside ``truth/``, ``/``-separated plain names (no ``..``), e.g.
            ``"poses.json"`` or ``"02/minutiae.json"``.
        data : bytes
            The file's content.

        Returns
        -------
        str
            The file's path relative to the session (``"truth/..."``), the manifest key.
        """
        with self._lock:
            self._check_open()
            problem = relpath_problem(relpath)
            if problem:
                raise SessionWriteError(f"{self.folder}: truth file {problem}")
            if not isinstance(data, (bytes, bytearray, memoryview)):
                raise SessionWriteError(f"truth file {relpath!r}: data must be bytes")
            rel = f"{TRUTH_DIR}/{relpath}"
            if rel in self._truth or rel in self._files:
                raise SessionWriteError(f"{self.folder}: truth file {rel} is already recorded")
            sha = self._write_file(rel, bytes(data), f"truth file {relpath!r}")
            self._truth[rel] = sha
            try:
                self._changed()
            except BaseException:
                del self._truth[rel]
                raise
            self._files.add(rel)
            return rel

    def mark_step(self, position: int | FingerPosition, step: str,
                  status: StepStatus | str, *, reason: str | None = None) -> None:
        """Set a step's status (``"done"``, ``"skipped"`` or ``"pending"``).

        Scan and photo steps become done by themselves when captured; a rolling sequence is
        pending until marked done, which needs exactly eight sampled frames. ``reason`` says
        why a step is skipped (kept in the manifest; only for ``"skipped"``).
        """
        with self._lock:
            self._check_open()
            pos = self._position(position)
            proto = self._step(step)
            try:
                status = StepStatus(status)
            except ValueError:
                raise SessionWriteError(
                    f"status {status!r} is not one of "
                    f"{', '.join(s.value for s in StepStatus)}") from None
            where = f"finger {int(pos):02d} ({pos.label}), step {proto.name!r}"
            if reason is not None and (status != StepStatus.SKIPPED or not isinstance(reason, str)
                                       or not reason.strip()):
                raise SessionWriteError(f"{where}: a reason (a non-empty string) is given only "
                                        "when a step is skipped")
            state = self._finger(pos)[proto.name]
            problem = step_problem(StepRecord(proto.name, proto.modality, status,
                                              tuple(state.captures)), pos)
            if problem:
                raise SessionWriteError(f"{where}: cannot mark it {status.value}: {problem}")
            old = state.status, state.reason
            state.status = status
            state.reason = reason.strip() if reason is not None else None
            try:
                self._changed()
            except BaseException:
                state.status, state.reason = old
                raise

    def finish(self, finished: datetime | None = None) -> SessionManifest:
        """Record the end time, write the final manifest and close the writer."""
        with self._lock:
            self._check_open()
            moment = self._aware(finished if finished is not None else self._clock(), "finished")
            self._finished = moment
            try:
                self._write_manifest()
            except BaseException:
                self._finished = None
                raise
            self._closed = True
            return self._build()

    # -- internals ------------------------------------------------------------------------

    def _load(self, header: dict) -> None:
        session = read_session(self.folder, verify=True)
        m = session.manifest
        recorded = {"session_id": m.session_id, "station_id": m.station.id,
                    "software_version": m.station.software_version, "operator": m.operator,
                    "subject_pseudonym": m.subject_pseudonym}
        differ = [k for k, v in header.items() if v is not None and v != recorded[k]]
        if differ:
            raise SessionWriteError(
                f"{self.folder / MANIFEST_NAME}: cannot resume: {', '.join(differ)} differ from "
                f"the recorded session ({', '.join(f'{k}={recorded[k]!r}' for k in differ)})")
        if m.finished is not None:
            raise SessionWriteError(f"{self.folder / MANIFEST_NAME}: the session finished at "
                                    f"{format_timestamp(m.finished)}; it cannot be resumed")
        self._header = recorded
        self._started = m.started
        for record in m.fingers:
            self._fingers[record.position] = {
                s.name: _StepState(s.status, s.captures, s.reason) for s in record.steps}
            for s in record.steps:
                for c in s.captures:
                    self._files.add(c.path)
                    self._ids.add(c.id)
        self._truth = dict(m.truth or {})
        self._files.update(self._truth)

    def _check_open(self) -> None:
        if self._closed:
            raise SessionWriteError(f"{self.folder}: the session writer is closed (finished or "
                                    "closed); open it again with resume=True to add more")

    def _aware(self, moment: datetime, what: str) -> datetime:
        if not isinstance(moment, datetime) or moment.tzinfo is None:
            raise SessionWriteError(f"{self.folder}: {what} must be a timezone-aware datetime "
                                    f"(UTC), got {moment!r}")
        return moment.astimezone(timezone.utc)

    def _position(self, position: int | FingerPosition) -> FingerPosition:
        try:
            if isinstance(position, bool):
                raise ValueError
            pos = FingerPosition(position)
        except (ValueError, TypeError):
            pos = FingerPosition.UNKNOWN
        if pos == FingerPosition.UNKNOWN:
            raise SessionWriteError(f"{self.folder}: finger position {position!r} is not an ISO "
                                    "finger position 1..10")
        return pos

    def _step(self, step: str) -> ProtocolStep:
        try:
            return protocol_step(step)
        except SessionLookupError as exc:
            raise SessionWriteError(str(exc)) from None

    def _finger(self, position: int | FingerPosition) -> dict[str, _StepState]:
        pos = self._position(position)
        if pos not in self._fingers:
            self._fingers[pos] = {name: _StepState() for name in STEP_NAMES}
            self._dirty = True
        return self._fingers[pos]

    def _extension(self, proto: ProtocolStep, filename: str | None, data: bytes,
                   where: str) -> str:
        if filename is not None:
            if not is_safe_component(filename) or "/" in filename:
                raise SessionWriteError(
                    f"{where}: filename {filename!r} must be a plain file name (letters, digits, "
                    "'.', '_', '-'; no '/' or '..')")
            ext = extension_of(filename)
            if ext not in proto.extensions:
                raise SessionWriteError(f"{where}: filename {filename!r} must end in one of "
                                        f"{', '.join(proto.extensions)}")
        else:
            ext = sniff_extension(data, proto.extensions) or proto.default_extension
        problem = payload_problem(ext, data)
        if problem:
            raise SessionWriteError(f"{where}: {problem}; pass the raw file in its standard "
                                    "format")
        return ext

    def _name(self, pos: FingerPosition, proto: ProtocolStep, filename: str | None, ext: str,
              frame_index: int | None, multipage: bool, replaced: SessionCapture | None,
              where: str) -> str:
        base = f"{FINGERS_DIR}/{finger_folder_name(pos)}"
        if proto.multi:
            base += f"/{CONTACT_DIR}"
        if filename is not None:
            rel = f"{base}/{filename}"
            if rel in self._files:
                raise SessionWriteError(f"{where}: {rel} is already recorded in this session; "
                                        "choose another filename")
            return rel
        if proto.multi:
            stem = "sequence" if multipage else f"frame-{frame_index:03d}"
        else:
            stem = proto.name
        if replaced is None:
            rel, k = f"{base}/{stem}{ext}", 2
            while rel in self._files:
                rel, k = f"{base}/{stem}-{k}{ext}", k + 1
        else:
            rel, k = f"{base}/{stem}-retake1{ext}", 2
            while rel in self._files:
                rel, k = f"{base}/{stem}-retake{k}{ext}", k + 1
        return rel

    def _new_id(self, pos: FingerPosition, proto: ProtocolStep, k: int) -> str:
        while f"{int(pos):02d}-{proto.name}-{k}" in self._ids:
            k += 1
        return f"{int(pos):02d}-{proto.name}-{k}"

    def _ensure_dir(self, folder: Path) -> None:
        """Create ``folder`` and make its entry durable (fsync every parent it was created in)."""
        if folder in self._synced_dirs:
            return
        created = []
        probe = folder
        while not probe.exists():
            created.append(probe)
            probe = probe.parent
        folder.mkdir(parents=True, exist_ok=True)
        for made in created:
            fsync_dir(made.parent)
        self._synced_dirs.add(folder)

    def _write_file(self, rel: str, data: bytes, where: str) -> str:
        target = self.folder / rel
        sha = sha256_bytes(data)
        try:
            self._ensure_dir(target.parent)
            atomic_write_bytes(target, data)
            actual = sha256_file(target)
        except OSError as exc:
            raise SessionWriteError(f"{where}: could not write {rel} in {self.folder}: {exc}; "
                                    "check free space and permissions (nothing was recorded)") \
                from exc
        if actual != sha:
            raise SessionIntegrityError(f"{where}: {rel} in {self.folder} reads back with "
                                        f"sha256 {actual}, expected {sha}; the disk is faulty")
        return sha

    def _changed(self) -> None:
        self._dirty = True
        if self._batch_depth == 0:
            self._write_manifest()

    def _build(self) -> SessionManifest:
        fingers = tuple(
            FingerRecord(pos, tuple(
                StepRecord(p.name, p.modality, steps[p.name].status,
                           tuple(steps[p.name].captures), steps[p.name].reason)
                for p in PROTOCOL_STEPS))
            for pos, steps in sorted(self._fingers.items()))
        return SessionManifest(
            session_id=self._header["session_id"],
            station=StationInfo(self._header["station_id"], self._header["software_version"]),
            operator=self._header["operator"], subject_pseudonym=self._header["subject_pseudonym"],
            started=self._started, finished=self._finished, fingers=fingers,
            truth=dict(sorted(self._truth.items())) if self._truth else None)

    def _write_manifest(self) -> None:
        path = self.folder / MANIFEST_NAME
        try:
            raw = self._build().to_json()
        except ValueError as exc:
            raise SessionWriteError(f"{path}: cannot encode the manifest: {exc}") from exc
        try:
            atomic_write_bytes(path, raw)
        except OSError as exc:
            raise SessionWriteError(f"{path}: could not rewrite the manifest: {exc}; check free "
                                    "space and permissions") from exc
        self._dirty = False


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SessionProblem:
    """One problem :func:`verify_session` found.

    ``kind`` is ``"format"`` (the manifest cannot be trusted), ``"missing"``, ``"size"``,
    ``"hash"``, ``"outside"`` (a link leading out of the session) or ``"unlisted"`` (a file the
    manifest does not list: a warning, e.g. the leftover of a crash); ``file`` is relative to the
    session.
    """

    kind: str
    file: str | None
    message: str
    severity: str = "error"
    expected: str | None = None
    actual: str | None = None


class Session:
    """A recorded session read from disk (see :func:`read_session`)."""

    def __init__(self, folder: Path, manifest: SessionManifest,
                 manifest_bytes: bytes | None = None):
        self.folder = Path(folder).resolve()
        self.manifest = manifest
        #: The manifest file as read (``manifest`` was parsed from these very bytes): hash or
        #: store these, not a second read of the file, which a live writer may have replaced.
        self.manifest_bytes = manifest_bytes

    def __repr__(self) -> str:
        return f"Session({str(self.folder)!r}, id={self.manifest.session_id!r})"

    @property
    def fingers(self) -> tuple[FingerRecord, ...]:
        return self.manifest.fingers

    def finger(self, position: int | FingerPosition) -> FingerRecord:
        return self.manifest.finger(position)

    def captures(self, position: int | FingerPosition | None = None, step: str | None = None,
                 modality: CaptureModality | str | None = None, *,
                 include_retaken: bool = False) -> list[SessionCapture]:
        """Captures in manifest order, filtered by finger, step and modality.

        By default only captures in use are listed; ``include_retaken=True`` adds the ones a
        retake replaced (they stay in the session).
        """
        if step is not None:
            protocol_step(step)
        if modality is not None:
            modality = CaptureModality(modality)
        out: list[SessionCapture] = []
        for record in self.manifest.fingers:
            if position is not None and record.position != position:
                continue
            for s in record.steps:
                if (step is not None and s.name != step) or \
                        (modality is not None and s.modality != modality):
                    continue
                out.extend(s.captures if include_retaken else s.current)
        return out

    def capture(self, capture_id: str) -> SessionCapture:
        for cap in self.manifest.all_captures():
            if cap.id == capture_id:
                return cap
        raise SessionLookupError(f"{self.folder}: no capture with id {capture_id!r}")

    def path_of(self, capture: Capture | str) -> Path:
        """Absolute path of a capture (or of a session-relative path)."""
        rel = capture.path if isinstance(capture, Capture) else capture
        problem = relpath_problem(rel)
        if problem:
            raise SessionLookupError(f"{self.folder}: {problem}")
        return self.folder / rel

    def sampled_frames(self, position: int | FingerPosition) -> list[SessionCapture]:
        """The sampled contact frames of a finger, by frame index.

        For a sequence stored as one multi-page file, that capture is returned once; its
        ``sampled_pages`` says which pages.
        """
        self.finger(position)
        frames = [c for c in self.captures(position, "contact-roll") if c.sampled_count]
        return sorted(frames, key=lambda c: (c.frame_index is None, c.frame_index or 0))

    @property
    def truth_files(self) -> dict[str, str]:
        """Session-relative truth paths and their sha256 (empty for a real session)."""
        return dict(self.manifest.truth or {})

    def truth_path(self, relpath: str) -> Path:
        """Absolute path of a truth file, named inside ``truth/`` (``"truth/"`` prefix optional)."""
        truth = self.manifest.truth or {}
        key = relpath if relpath in truth else f"{TRUTH_DIR}/{relpath}"
        if key not in truth:
            raise SessionLookupError(f"{self.folder}: the manifest lists no truth file "
                                     f"{relpath!r}" + ("" if truth else
                                                       " (this session has no truth section)"))
        return self.folder / key


def _load_manifest(folder: Path) -> tuple[SessionManifest, bytes]:
    path = folder / MANIFEST_NAME
    if not folder.is_dir():
        raise SessionFormatError(f"{folder}: not a folder; a recorded session is a folder "
                                 f"holding {MANIFEST_NAME}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SessionFormatError(f"{path}: missing; {folder} is not a recorded session (or its "
                                 "manifest was lost)") from None
    except OSError as exc:
        raise SessionFormatError(f"{path}: cannot be read: {exc}") from exc
    return SessionManifest.from_json(raw, source=str(path)), raw


def _listed_files(manifest: SessionManifest) -> list[tuple[str, str, int | None]]:
    files = [(c.path, c.sha256, c.size) for c in manifest.all_captures()]
    files += [(rel, sha, None) for rel, sha in (manifest.truth or {}).items()]
    return files


def _check_files(folder: Path, manifest: SessionManifest, *,
                 hashes: bool) -> list[SessionProblem]:
    problems: list[SessionProblem] = []
    root = folder.resolve()
    for rel, sha, size in _listed_files(manifest):
        path = folder / rel
        where = f"session {folder}: file {rel}"
        try:
            resolved = path.resolve()
            resolved.relative_to(root)
        except ValueError:
            problems.append(SessionProblem("outside", rel, f"{where} leads outside the session "
                                                           f"folder (to {resolved})"))
            continue
        try:
            st = path.stat()
        except FileNotFoundError:
            problems.append(SessionProblem(
                "missing", rel, f"{where} is listed in {MANIFEST_NAME} but missing; restore it "
                                "from a backup of the session", expected=sha))
            continue
        except OSError as exc:
            problems.append(SessionProblem("missing", rel, f"{where} cannot be read: {exc}"))
            continue
        if not path.is_file():
            problems.append(SessionProblem("missing", rel, f"{where} is not a regular file"))
            continue
        if size is not None and st.st_size != size:
            problems.append(SessionProblem(
                "size", rel, f"{where} has {st.st_size} bytes, the manifest says {size}; the "
                             "file was changed or truncated after recording",
                expected=str(size), actual=str(st.st_size)))
            continue
        if hashes:
            try:
                actual = sha256_file(path)
            except OSError as exc:
                problems.append(SessionProblem("missing", rel, f"{where} cannot be read: {exc}"))
                continue
            if actual != sha:
                problems.append(SessionProblem(
                    "hash", rel, f"{where} does not match the manifest: expected sha256 {sha}, "
                                 f"actual {actual}; the file was changed or corrupted after "
                                 "recording", expected=sha, actual=actual))
    return problems


def read_session(folder: str | os.PathLike, *, verify: bool = True) -> Session:
    """Read and check a recorded session.

    Parameters
    ----------
    folder : path
        The session folder (holding ``session.json``).
    verify : bool
        Re-hash every listed file (chunked) against the manifest. Without it, files are only
        checked to exist with the recorded size.

    Returns
    -------
    Session

    Raises
    ------
    SessionFormatError
        No manifest, invalid JSON, a wrong ``format``, an unknown ``format_version``, a missing
        or ill-typed field, an unsafe path, or a protocol rule broken (e.g. a done rolling
        sequence without exactly eight sampled frames).
    SessionIntegrityError
        A listed file is missing, has another size, or (``verify``) another hash; the message
        names the file relative to the session and the expected and actual values.
    """
    folder = Path(folder)
    manifest, raw = _load_manifest(folder)
    problems = _check_files(folder, manifest, hashes=verify)
    if problems:
        more = f" (and {len(problems) - 1} more problems; run verify_session for the list)" \
            if len(problems) > 1 else ""
        raise SessionIntegrityError(problems[0].message + more)
    return Session(folder, manifest, raw)


def verify_session(folder: str | os.PathLike) -> list[SessionProblem]:
    """Every problem of a session, instead of stopping at the first; empty if it is sound.

    A manifest that cannot be parsed gives a single ``"format"`` problem. Files in the folder
    that the manifest does not list are reported as ``"unlisted"`` warnings (severity
    ``"warning"``): after a crash they are captures that were never acknowledged, or temporary
    files.
    """
    folder = Path(folder)
    try:
        manifest, _raw = _load_manifest(folder)
    except SessionFormatError as exc:
        return [SessionProblem("format", MANIFEST_NAME, str(exc))]
    problems = _check_files(folder, manifest, hashes=True)
    listed = {rel for rel, _, _ in _listed_files(manifest)} | {MANIFEST_NAME}
    found: list[str] = []
    for dirpath, _dirs, names in os.walk(folder):  # does not follow links to folders
        for name in names:
            found.append((Path(dirpath) / name).relative_to(folder).as_posix())
    for rel in sorted(found):
        if rel not in listed:
            what = "a temporary file left by an interrupted write" \
                if rel.endswith(TEMP_SUFFIX) else "not listed in the manifest"
            problems.append(SessionProblem("unlisted", rel, f"session {folder}: file {rel} is "
                                                            f"{what}", severity="warning"))
    return problems
