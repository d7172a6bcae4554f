"""The recorded-session manifest: protocol steps, manifest dataclasses, the session.json codec.

core/session.py writes and reads session folders with these types (spec: docs/formats/session.md).
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from enum import Enum
from typing import Any, Iterable, Mapping

from core.capture import Capture, CaptureModality, DeviceIdentity
from core.errors import InputError, SessionError, SessionFormatError
from core.finger import FingerKind, FingerPosition
from core.io.sniff import extension_problem, sniff

FORMAT_NAME = "fpstation-session"
FORMAT_VERSION = 1
#: Manifest versions this code reads. A reader rejects any other version (see docs, "Versioning").
READABLE_VERSIONS: tuple[int, ...] = (1,)
MANIFEST_NAME = "session.json"
FINGERS_DIR = "fingers"
TRUTH_DIR = "truth"
CONTACT_DIR = "contact"
#: Frames sampled uniformly from a rolling contact sequence (DESIGN.md, "capture protocol").
SAMPLED_FRAME_COUNT = 8
#: Extensions of contact captures that hold the whole rolling sequence as pages of one file.
MULTIPAGE_EXTENSIONS: tuple[str, ...] = (".tif", ".tiff")

# One path component written by the session writer or accepted by the reader: starts with a
# letter or digit (so never "", "." or ".."), then letters, digits, ".", "_" and "-".
_COMPONENT_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


class SessionWriteError(SessionError):
    """The session writer refuses an operation (existing session, bad name, protocol violation)."""


class SessionLookupError(SessionError, LookupError):
    """A finger, step, capture or truth file asked for is not in the session."""


class StepStatus(str, Enum):
    """Where a protocol step of one finger stands."""

    PENDING = "pending"     # not started, or in progress (e.g. a rolling sequence being recorded)
    DONE = "done"           # complete: the capture(s) the step needs are recorded
    SKIPPED = "skipped"     # the operator skipped it (e.g. finger missing or injured)


@dataclass(frozen=True)
class ProtocolStep:
    """One step of the per-finger capture protocol.

    Attributes
    ----------
    name : str
        Step name as written in the manifest, e.g. ``"scan-left"``.
    modality : CaptureModality
        Modality of every capture of this step.
    extensions : tuple of str
        File extensions a capture of this step may have; the first is the default.
    multi : bool
        True if the step records many captures (the frames of a rolling sequence); False if it
        records one (plus retakes).
    """

    name: str
    modality: CaptureModality
    extensions: tuple[str, ...]
    multi: bool = False

    @property
    def default_extension(self) -> str:
        return self.extensions[0]


#: The protocol, in the order the station visits the steps for each finger.
PROTOCOL_STEPS: tuple[ProtocolStep, ...] = (
    ProtocolStep("scan-left", CaptureModality.SCAN_3D, (".ply",)),
    ProtocolStep("scan-right", CaptureModality.SCAN_3D, (".ply",)),
    ProtocolStep("photo-frontal", CaptureModality.PHOTO, (".jpg", ".jpeg", ".png")),
    ProtocolStep("photo-left", CaptureModality.PHOTO, (".jpg", ".jpeg", ".png")),
    ProtocolStep("photo-right", CaptureModality.PHOTO, (".jpg", ".jpeg", ".png")),
    ProtocolStep("contact-roll", CaptureModality.CONTACT_FRAME, (".png", ".tif", ".tiff"),
                 multi=True),
)
STEP_NAMES: tuple[str, ...] = tuple(s.name for s in PROTOCOL_STEPS)
_STEPS_BY_NAME = {s.name: s for s in PROTOCOL_STEPS}


def protocol_step(name: str) -> ProtocolStep:
    """The protocol step called ``name``.

    Raises
    ------
    SessionLookupError
        If ``name`` is not one of :data:`STEP_NAMES`.
    """
    try:
        return _STEPS_BY_NAME[name]
    except (KeyError, TypeError):
        raise SessionLookupError(
            f"unknown protocol step {name!r}; the steps are {', '.join(STEP_NAMES)}") from None


def sample_indices(frame_count: int, count: int = SAMPLED_FRAME_COUNT) -> list[int]:
    """Indices of ``count`` frames sampled uniformly from a sequence of ``frame_count`` frames.

    The first and last frames are always included (``floor(i * (n - 1) / (count - 1) + 0.5)``);
    the recorder and the phantom generator use it so that both mark the same frames.

    Raises
    ------
    SessionError
        If the sequence has fewer than ``count`` frames.
    """
    if frame_count < count or count < 1:
        raise SessionError(f"a rolling sequence of {frame_count} frames cannot give {count} "
                           "sampled frames; record a longer roll")
    return uniform_indices(frame_count, count)


def uniform_indices(frame_count: int, count: int) -> list[int]:
    """``floor(i * (n - 1) / (count - 1) + 0.5)`` for i = 0 .. count - 1: the one rounding rule
    of frame sampling (halves round up), without :func:`sample_indices`' length check (a sequence
    shorter than ``count`` repeats frames)."""
    if count == 1:
        return [0]
    return [math.floor(i * (frame_count - 1) / (count - 1) + 0.5) for i in range(count)]


def finger_folder_name(position: int | FingerPosition) -> str:
    """Folder name of a finger inside ``fingers/``, e.g. ``"02-right-index"``."""
    pos = FingerPosition(position)
    if pos == FingerPosition.UNKNOWN:
        raise SessionLookupError("finger position 0 (unknown) cannot be recorded; use 1..10")
    return f"{int(pos):02d}-{pos.hand}-{pos.kind.value}"


def format_timestamp(moment: datetime) -> str:
    """ISO 8601 UTC text with a ``Z``; microseconds only when non-zero (stable bytes)."""
    if moment.tzinfo is None:
        raise InputError(f"timestamp {moment.isoformat()} has no time zone; pass UTC times")
    moment = moment.astimezone(timezone.utc)
    text = moment.strftime("%Y-%m-%dT%H:%M:%S")
    if moment.microsecond:
        text += f".{moment.microsecond:06d}"
    return text + "Z"


def parse_timestamp(text: str) -> datetime:
    """Parse ISO 8601 text with a zone (``Z`` or an offset) into an aware UTC datetime."""
    try:
        moment = datetime.fromisoformat(text)
    except (TypeError, ValueError):
        raise InputError(f"{text!r} is not an ISO 8601 timestamp") from None
    if moment.tzinfo is None:
        raise InputError(f"timestamp {text!r} has no time zone; write UTC with a trailing Z")
    return moment.astimezone(timezone.utc)


def relpath_problem(rel: Any) -> str | None:
    """Why ``rel`` is not a safe relative POSIX path inside a session, or None if it is.

    Safe means: a non-empty string of ``/``-separated components, each starting with a letter or
    digit and made of letters, digits, ``.``, ``_`` and ``-`` (so no ``..``, no absolute path,
    no backslash, no drive letter, no hidden file).
    """
    if not isinstance(rel, str) or not rel:
        return f"path {rel!r} must be a non-empty string"
    parts = rel.split("/")
    for part in parts:
        if part in ("", ".", ".."):
            return f"path {rel!r} must be relative to the session and must not contain '..'"
        if not _COMPONENT_RE.match(part):
            return (f"path {rel!r} has a component {part!r} that is not a plain file name "
                    "(letters, digits, '.', '_' and '-', starting with a letter or digit)")
    return None


def is_safe_component(name: Any) -> bool:
    """True if ``name`` is one plain file name the session accepts (see :func:`relpath_problem`)."""
    return isinstance(name, str) and bool(_COMPONENT_RE.match(name)) and ".." not in name


def extension_of(name: str) -> str:
    """Lower-case extension of a file name, with its dot (``""`` if none)."""
    base = name.rsplit("/", 1)[-1]
    return "." + base.rsplit(".", 1)[1].lower() if "." in base else ""


def payload_problem(ext: str, data: bytes) -> str | None:
    """Why ``data`` does not look like a file of extension ``ext``, or None if it does
    (:func:`core.io.sniff.extension_problem`, the one sniffing rule of the project)."""
    problem = extension_problem(ext, data)
    return None if problem is None else f"the payload {problem}"


def sniff_extension(data: bytes, allowed: Iterable[str]) -> str | None:
    """The first extension in ``allowed`` whose format signature ``data`` starts with."""
    kind = sniff(data)
    if kind is None:
        return None
    return next((ext for ext in allowed if ext in kind.extensions), None)


def normalise_quality(quality: Mapping[str, Any] | None) -> dict[str, float]:
    """Quality figures as ``{name: float}``; rejects non-string names and non-finite numbers."""
    out: dict[str, float] = {}
    for key, value in (quality or {}).items():
        if not isinstance(key, str):
            raise InputError(f"quality figure names must be strings, got {key!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"quality figure {key!r} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(f"quality figure {key!r} must be finite, got {value!r}")
        out[key] = value
    return out


def normalise_meta(meta: Mapping[str, Any] | None) -> dict:
    """``meta`` as it reads back from JSON (tuples become lists); rejects what JSON can't hold."""
    if meta is None:
        return {}
    if not isinstance(meta, Mapping):
        raise InputError(f"meta must be a mapping, got {type(meta).__name__}")
    try:
        return json.loads(json.dumps(dict(meta), sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InputError(f"meta must be JSON data with string keys and finite numbers: {exc}") \
            from None


@dataclass(frozen=True)
class SessionCapture(Capture):
    """A :class:`core.capture.Capture` as a session records it, with its place in the session.

    Attributes
    ----------
    id : str
        Identifier unique in the session (the writer uses ``"<NN>-<step>-<k>"``).
    position : FingerPosition
        The finger it belongs to.
    size : int
        File size in bytes (the manifest's ``"bytes"``).
    frame_index : int or None
        Index of a contact frame in its rolling sequence (None for other modalities and for a
        multi-page sequence file).
    sampled : bool
        True for the contact frames sampled for processing (eight per sequence).
    sampled_pages : tuple of int
        For a multi-page sequence file: the page indices sampled.
    retake_of : str or None
        Id of the capture this one replaces (that capture stays in the session).
    """

    id: str = ""
    position: FingerPosition = FingerPosition.UNKNOWN
    size: int = 0
    frame_index: int | None = None
    sampled: bool = False
    sampled_pages: tuple[int, ...] = ()
    retake_of: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "position", FingerPosition(self.position))
        object.__setattr__(self, "sampled_pages", tuple(self.sampled_pages))

    @property
    def sampled_count(self) -> int:
        """How many sampled frames this capture holds (1 or 0 per frame; pages for a sequence)."""
        return len(self.sampled_pages) if self.sampled_pages else int(self.sampled)

    def to_dict(self) -> dict:
        """The capture's manifest entry."""
        entry: dict[str, Any] = {
            "id": self.id, "file": self.path, "sha256": self.sha256, "bytes": self.size,
            "device": self.device.to_dict(), "timestamp": format_timestamp(self.timestamp),
            "quality": dict(self.quality), "meta": self.meta, "retake_of": self.retake_of,
        }
        if self.modality == CaptureModality.CONTACT_FRAME:
            entry["frame_index"] = self.frame_index
            entry["sampled"] = self.sampled
            if self.sampled_pages:
                entry["sampled_pages"] = list(self.sampled_pages)
        return entry


def current_captures(captures: Iterable[SessionCapture]) -> list[SessionCapture]:
    """The captures no other capture replaces (``retake_of``), in their order."""
    captures = list(captures)
    replaced = {c.retake_of for c in captures if c.retake_of}
    return [c for c in captures if c.id not in replaced]


@dataclass(frozen=True)
class StepRecord:
    """One protocol step of one finger: its status and every capture made for it (retakes too)."""

    name: str
    modality: CaptureModality
    status: StepStatus
    captures: tuple[SessionCapture, ...] = ()
    #: Why the operator skipped the step (only with status ``skipped``; optional in the format).
    reason: str | None = None

    @property
    def current(self) -> list[SessionCapture]:
        """The captures in use: those not replaced by a retake."""
        return current_captures(self.captures)

    def to_dict(self) -> dict:
        out = {"name": self.name, "modality": self.modality.value, "status": self.status.value,
               "captures": [c.to_dict() for c in self.captures]}
        if self.reason is not None:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True)
class FingerRecord:
    """One finger of the session with its protocol steps in protocol order."""

    position: FingerPosition
    steps: tuple[StepRecord, ...]

    @property
    def kind(self) -> FingerKind:
        return self.position.kind

    @property
    def hand(self) -> str:
        return self.position.hand

    @property
    def folder(self) -> str:
        """The finger's folder relative to the session, e.g. ``fingers/02-right-index``."""
        return f"{FINGERS_DIR}/{finger_folder_name(self.position)}"

    def step(self, name: str) -> StepRecord:
        protocol_step(name)
        for record in self.steps:
            if record.name == name:
                return record
        raise SessionLookupError(f"finger {self.position.label} has no step {name!r}")

    def to_dict(self) -> dict:
        return {"position": int(self.position), "kind": self.kind.value, "hand": self.hand,
                "steps": [s.to_dict() for s in self.steps]}


@dataclass(frozen=True)
class StationInfo:
    id: str
    software_version: str


@dataclass(frozen=True)
class SessionManifest:
    """The content of ``session.json`` (see ``docs/formats/session.md``).

    ``truth`` maps session-relative paths (``"truth/..."``) to sha256, or is None when the session
    has no ``truth`` section (only phantom sessions have one).
    """

    session_id: str
    station: StationInfo
    operator: str
    subject_pseudonym: str
    started: datetime
    finished: datetime | None
    fingers: tuple[FingerRecord, ...]
    truth: dict[str, str] | None = None
    format_version: int = FORMAT_VERSION

    def finger(self, position: int | FingerPosition) -> FingerRecord:
        for record in self.fingers:
            if record.position == position:
                return record
        raise SessionLookupError(f"the session has no finger at position {int(position)}")

    def all_captures(self) -> list[SessionCapture]:
        """Every capture (retakes included) in manifest order: finger, step, recording order."""
        return [c for f in self.fingers for s in f.steps for c in s.captures]

    def to_dict(self) -> dict:
        data: dict[str, Any] = {
            "format": FORMAT_NAME, "format_version": self.format_version,
            "session_id": self.session_id,
            "station": {"id": self.station.id, "software_version": self.station.software_version},
            "operator": self.operator, "subject": {"pseudonym": self.subject_pseudonym},
            "started": format_timestamp(self.started),
            "finished": format_timestamp(self.finished) if self.finished else None,
            "fingers": [f.to_dict() for f in self.fingers],
        }
        if self.truth is not None:
            data["truth"] = {"files": dict(self.truth)}
        return data

    def to_json(self) -> bytes:
        """Canonical bytes of the manifest: UTF-8, sorted keys, indent 2, trailing newline.

        Floats are written by Python's shortest round-trip ``repr``, so equal content always gives
        equal bytes.
        """
        text = json.dumps(self.to_dict(), sort_keys=True, indent=2, ensure_ascii=False,
                          allow_nan=False)
        return (text + "\n").encode("utf-8")

    @classmethod
    def from_json(cls, raw: bytes, *, source: str = MANIFEST_NAME) -> "SessionManifest":
        """Parse manifest bytes; ``source`` names the file in error messages.

        Raises
        ------
        SessionFormatError
            If the bytes are not UTF-8 JSON or the manifest is not a valid version-1 manifest.
        """
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SessionFormatError(f"{source}: not UTF-8 text ({exc}); the manifest is "
                                     "corrupted") from None

        def no_constants(name: str) -> None:
            raise ValueError(f"{name} is not allowed")

        try:
            data = json.loads(text, parse_constant=no_constants)
        except json.JSONDecodeError as exc:
            raise SessionFormatError(f"{source}: not valid JSON ({exc.msg} at line {exc.lineno}, "
                                     f"column {exc.colno}); the manifest is corrupted") from None
        except (ValueError, RecursionError) as exc:
            raise SessionFormatError(f"{source}: not valid JSON ({exc})") from None
        return cls.from_dict(data, source=source)

    @classmethod
    def from_dict(cls, data: Any, *, source: str = MANIFEST_NAME) -> "SessionManifest":
        """Build and validate a manifest from parsed JSON; see :meth:`from_json`."""
        return _Parser(source).manifest(data)


class _Parser:
    """Validates parsed manifest JSON; every error names the file and where in it."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, what: str) -> SessionFormatError:
        return SessionFormatError(f"{self.source}: {where}: {what}")

    def obj(self, value: Any, where: str) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a JSON object, got {_describe(value)}")
        return value

    def field(self, obj: dict, key: str, kind: type | tuple, where: str, *,
              optional: bool = False, default: Any = None, nullable: bool = False) -> Any:
        if key not in obj:
            if optional:
                return default
            raise self.fail(where, f"missing required field '{key}'")
        value = obj[key]
        if value is None and nullable:
            return None
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if (not isinstance(value, kinds)) or (isinstance(value, bool) and bool not in kinds):
            names = " or ".join(_JSON_NAMES.get(k, k.__name__) for k in kinds)
            raise self.fail(where, f"field '{key}' must be {names}"
                                   f"{' or null' if nullable else ''}, got {_describe(value)}")
        return value

    def text(self, obj: dict, key: str, where: str, **kw: Any) -> Any:
        value = self.field(obj, key, str, where, **kw)
        if isinstance(value, str) and not value:
            raise self.fail(where, f"field '{key}' must not be empty")
        return value

    def timestamp(self, obj: dict, key: str, where: str, *, nullable: bool = False) -> Any:
        value = self.field(obj, key, str, where, nullable=nullable)
        if value is None:
            return None
        try:
            return parse_timestamp(value)
        except InputError as exc:
            raise self.fail(where, f"field '{key}': {exc}") from None

    def manifest(self, data: Any) -> SessionManifest:
        if not isinstance(data, dict):
            raise SessionFormatError(f"{self.source}: the manifest must be a JSON object, got "
                                     f"{_describe(data)}")
        fmt = data.get("format")
        if fmt != FORMAT_NAME:
            raise SessionFormatError(f"{self.source}: not an fpstation session manifest: field "
                                     f"'format' is {fmt!r}, expected {FORMAT_NAME!r}")
        version = data.get("format_version")
        readable = ", ".join(str(v) for v in READABLE_VERSIONS)
        if isinstance(version, bool) or not isinstance(version, int) \
                or version not in READABLE_VERSIONS:
            raise SessionFormatError(
                f"{self.source}: format_version {version!r} is not one this code reads "
                f"(it reads version {readable}); use an fpstation release that knows it")
        top = "the manifest"
        session_id = self.text(data, "session_id", top)
        station = self.obj(self.field(data, "station", dict, top), "station")
        station_info = StationInfo(self.text(station, "id", "station"),
                                   self.text(station, "software_version", "station"))
        operator = self.text(data, "operator", top)
        subject = self.field(data, "subject", dict, top)
        pseudonym = self.text(subject, "pseudonym", "subject")
        started = self.timestamp(data, "started", top)
        finished = self.timestamp(data, "finished", top, nullable=True)
        fingers_raw = self.field(data, "fingers", list, top)
        fingers = [self.finger(f, i) for i, f in enumerate(fingers_raw)]
        seen_pos: set[int] = set()
        for record in fingers:
            if record.position in seen_pos:
                raise self.fail(f"finger {int(record.position):02d}", "listed twice")
            seen_pos.add(record.position)
        fingers.sort(key=lambda f: int(f.position))
        truth = None
        if "truth" in data:
            truth = self.truth(self.field(data, "truth", dict, top))
        self.check_unique(fingers, truth or {})
        return SessionManifest(session_id=session_id, station=station_info, operator=operator,
                               subject_pseudonym=pseudonym, started=started, finished=finished,
                               fingers=tuple(fingers), truth=truth, format_version=version)

    def finger(self, raw: Any, index: int) -> FingerRecord:
        where = f"fingers[{index}]"
        raw = self.obj(raw, where)
        code = self.field(raw, "position", int, where)
        if not 1 <= code <= 10:
            raise self.fail(where, f"position {code} is not an ISO finger position 1..10")
        pos = FingerPosition(code)
        where = f"finger {code:02d} ({pos.label})"
        kind = self.text(raw, "kind", where)
        hand = self.text(raw, "hand", where)
        if kind != pos.kind.value or hand != pos.hand:
            raise self.fail(where, f"kind/hand {hand!r} {kind!r} do not match position {code} "
                                   f"({pos.label})")
        steps_raw = self.field(raw, "steps", list, where)
        steps: dict[str, StepRecord] = {}
        for i, step_raw in enumerate(steps_raw):
            record = self.step(step_raw, pos, f"{where}, steps[{i}]")
            if record.name in steps:
                raise self.fail(where, f"step {record.name!r} is listed twice")
            steps[record.name] = record
        for name in STEP_NAMES:
            if name not in steps:
                raise self.fail(where, f"step {name!r} is missing (every finger lists all of "
                                       f"{', '.join(STEP_NAMES)})")
        return FingerRecord(pos, tuple(steps[n] for n in STEP_NAMES))

    def step(self, raw: Any, pos: FingerPosition, where: str) -> StepRecord:
        raw = self.obj(raw, where)
        name = self.text(raw, "name", where)
        if name not in _STEPS_BY_NAME:
            raise self.fail(where, f"unknown step {name!r}; the steps are {', '.join(STEP_NAMES)}")
        proto = _STEPS_BY_NAME[name]
        where = f"finger {int(pos):02d} ({pos.label}), step {name!r}"
        modality = self.text(raw, "modality", where)
        if modality != proto.modality.value:
            raise self.fail(where, f"modality {modality!r} is wrong; step {name!r} records "
                                   f"{proto.modality.value!r}")
        status_text = self.text(raw, "status", where)
        try:
            status = StepStatus(status_text)
        except ValueError:
            raise self.fail(where, f"status {status_text!r} is not one of "
                                   f"{', '.join(s.value for s in StepStatus)}") from None
        caps_raw = self.field(raw, "captures", list, where)
        captures = [self.capture(c, pos, proto, f"{where}, captures[{i}]")
                    for i, c in enumerate(caps_raw)]
        reason = raw.get("reason")
        if reason is not None and (not isinstance(reason, str) or status != StepStatus.SKIPPED):
            raise self.fail(where, "reason must be a string, and only a skipped step has one")
        record = StepRecord(name, proto.modality, status, tuple(captures), reason)
        problem = step_problem(record, pos)
        if problem:
            raise self.fail(where, problem)
        return record

    def capture(self, raw: Any, pos: FingerPosition, proto: ProtocolStep,
                where: str) -> SessionCapture:
        raw = self.obj(raw, where)
        cap_id = self.text(raw, "id", where)
        where = f"{where} (id {cap_id!r})"
        rel = self.text(raw, "file", where)
        problem = relpath_problem(rel)
        if problem:
            raise self.fail(where, f"file {problem}")
        folder = f"{FINGERS_DIR}/{finger_folder_name(pos)}/"
        if not rel.startswith(folder):
            raise self.fail(where, f"file {rel!r} is not inside the finger's folder {folder}")
        ext = extension_of(rel)
        if ext not in proto.extensions:
            raise self.fail(where, f"file {rel!r} has extension {ext!r}; step {proto.name!r} "
                                   f"takes {', '.join(proto.extensions)}")
        sha = self.text(raw, "sha256", where)
        if not _SHA256_RE.match(sha):
            raise self.fail(where, f"sha256 must be 64 lowercase hex digits, got {sha!r}")
        size = self.field(raw, "bytes", int, where)
        if size < 0:
            raise self.fail(where, f"bytes must be >= 0, got {size}")
        device_raw = self.field(raw, "device", dict, where)
        try:
            device = DeviceIdentity.from_dict(device_raw)
        except InputError as exc:
            raise self.fail(where, f"field 'device': {exc}") from None
        timestamp = self.timestamp(raw, "timestamp", where)
        try:
            quality = normalise_quality(self.field(raw, "quality", dict, where, optional=True,
                                                   default={}))
        except InputError as exc:
            raise self.fail(where, f"field 'quality': {exc}") from None
        meta = self.field(raw, "meta", dict, where, optional=True, default={})
        retake_of = self.field(raw, "retake_of", str, where, optional=True, nullable=True)
        frame_index = self.field(raw, "frame_index", int, where, optional=True, nullable=True)
        sampled = self.field(raw, "sampled", bool, where, optional=True, default=False)
        pages_raw = self.field(raw, "sampled_pages", list, where, optional=True, default=[])
        if proto.modality != CaptureModality.CONTACT_FRAME:
            if frame_index is not None or sampled or pages_raw:
                raise self.fail(where, "frame_index, sampled and sampled_pages belong to "
                                       "contact frames only")
        multipage = ext in MULTIPAGE_EXTENSIONS
        if multipage and (frame_index is not None or sampled):
            raise self.fail(where, "a multi-page sequence file marks its sampled frames in "
                                   "'sampled_pages', not with frame_index/sampled")
        if pages_raw and not multipage:
            raise self.fail(where, "sampled_pages is only for multi-page (TIFF) sequence files")
        if any(isinstance(p, bool) or not isinstance(p, int) or p < 0 for p in pages_raw) \
                or len(set(pages_raw)) != len(pages_raw):
            raise self.fail(where, f"sampled_pages must be distinct page indices >= 0, got "
                                   f"{pages_raw!r}")
        if frame_index is not None and frame_index < 0:
            raise self.fail(where, f"frame_index must be >= 0, got {frame_index}")
        if proto.modality == CaptureModality.CONTACT_FRAME and not multipage \
                and frame_index is None:
            raise self.fail(where, "missing required field 'frame_index' (contact frame)")
        try:
            return SessionCapture(
                modality=proto.modality, step=proto.name, path=rel, sha256=sha, device=device,
                timestamp=timestamp, quality=quality, meta=meta, id=cap_id, position=pos,
                size=size, frame_index=frame_index, sampled=sampled,
                sampled_pages=tuple(sorted(pages_raw)), retake_of=retake_of)
        except InputError as exc:
            raise self.fail(where, str(exc)) from None

    def truth(self, raw: dict) -> dict[str, str]:
        files = self.field(raw, "files", dict, "truth")
        out: dict[str, str] = {}
        for rel, sha in files.items():
            problem = relpath_problem(rel)
            if problem:
                raise self.fail("truth", f"file {problem}")
            if not rel.startswith(TRUTH_DIR + "/"):
                raise self.fail("truth", f"file {rel!r} is not inside {TRUTH_DIR}/")
            if not isinstance(sha, str) or not _SHA256_RE.match(sha):
                raise self.fail("truth", f"sha256 of {rel!r} must be 64 lowercase hex digits, "
                                         f"got {sha!r}")
            out[rel] = sha
        return dict(sorted(out.items()))

    def check_unique(self, fingers: list[FingerRecord], truth: dict[str, str]) -> None:
        ids: set[str] = set()
        files: set[str] = set(truth)
        for record in fingers:
            for step in record.steps:
                for cap in step.captures:
                    if cap.id in ids:
                        raise self.fail(f"capture {cap.id!r}", "capture id is used twice")
                    if cap.path in files:
                        raise self.fail(f"capture {cap.id!r}", f"file {cap.path!r} is listed "
                                                               "twice")
                    ids.add(cap.id)
                    files.add(cap.path)


def step_problem(record: StepRecord, pos: FingerPosition) -> str | None:
    """Why a step's captures break the protocol rules, or None (shared by reader and writer).

    Rules: ``retake_of`` names an earlier capture of the same step, replaced at most once; a
    single-capture step has at most one current capture (exactly one when done); current contact
    frames have distinct frame indices; a done contact step has exactly eight sampled frames.
    """
    seen: set[str] = set()
    replaced: set[str] = set()
    for cap in record.captures:
        if cap.retake_of is not None:
            if cap.retake_of not in seen:
                return (f"capture {cap.id!r} has retake_of {cap.retake_of!r}, which is not an "
                        "earlier capture of this step")
            if cap.retake_of in replaced:
                return f"capture {cap.retake_of!r} is replaced by more than one retake"
            replaced.add(cap.retake_of)
        seen.add(cap.id)
    current = [c for c in record.captures if c.id not in replaced]
    proto = _STEPS_BY_NAME[record.name]
    if not proto.multi:
        if len(current) > 1:
            return (f"{len(current)} captures are in use ({', '.join(c.id for c in current)}); "
                    "a second capture must be a retake (retake_of)")
        if record.status == StepStatus.DONE and not current:
            return "status is 'done' but the step has no capture"
        return None
    indices = [c.frame_index for c in current if c.frame_index is not None]
    if len(indices) != len(set(indices)):
        dup = sorted({i for i in indices if indices.count(i) > 1})
        return f"frame_index {dup[0]} is used by more than one frame in use"
    if record.status == StepStatus.DONE:
        count = sum(c.sampled_count for c in current)
        if count != SAMPLED_FRAME_COUNT:
            return (f"status is 'done' but {count} frames are marked sampled; a rolling "
                    f"sequence has exactly {SAMPLED_FRAME_COUNT}")
    return None


_JSON_NAMES = {str: "a string", int: "an integer", float: "a number", bool: "true or false",
               dict: "an object", list: "an array"}


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    kind = _JSON_NAMES.get(type(value), type(value).__name__)
    text = repr(value)
    return f"{kind} {text if len(text) <= 40 else text[:37] + '...'}"
