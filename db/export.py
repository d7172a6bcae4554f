"""``fpstation export``: the database as ISO/ANSI templates, 500 ppi PNGs, PLYs and a manifest.

Streaming (one subject in memory at a time) and reproducible (same database, same bytes); the
layout is docs/formats/export.md. :func:`import_export` reads an export back (round trip).
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import hmac
import json
import os
import re
import secrets
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import selectinload

from core.atomic import fsync_dir
from core.capture import sha256_bytes
from core.errors import FpstationError
from core.finger import FingerPosition
from core.image import DEFAULT_PPI, FingerImage, ImageModality
from core.minutia import Minutia
from core.session import SessionManifest, finger_folder_name
from db.engine import Database
from db.blobstore import BlobNotFoundError
from db.errors import DatabaseError
from db.parts import PARTS
from db.models import (RESULT_DETAILS, RESULT_FIGURES, Artifact, Blob, CaptureRecord, EnrollmentSession, Finger,
                       PipelineRun, Result, SessionFile, Subject)

FORMAT_NAME = "fpstation-export"
FORMAT_VERSION = 1
MARKER = "export.json"
EXPORT_PPI = 500.0
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
ANON_OPERATOR = "anonymized"
FILE_COLUMNS = ("subject", "session", "finger", "finger_label", "item", "source", "step",
                "modality", "format", "path", "sha256", "bytes", "minutiae")
RESULT_COLUMNS = ("subject", "session", "finger", "finger_label", "stage", *RESULT_FIGURES,
                  *RESULT_DETAILS, "capture", "figures", "run_code_version", "run_status", "run_duration_s",
                  "run_error_message", "created_at")
#: ppi between two resolutions an ISO/ANSI record can hold (it stores whole pixels per cm).
_PPCM_STEP = 2.54
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
_EXTENSIONS = {"image/png": ".png", "image/jpeg": ".jpg", "image/tiff": ".tif",
               "application/x-ply": ".ply", "application/json": ".json",
               "application/x-fmr": ".fmr", "application/x-npz": ".npz"}


class ExportError(DatabaseError):
    """The export cannot be written (bad options, output in the way, unreadable stored file)."""


class ExportFormatError(DatabaseError):
    """A folder is not a readable fpstation export."""


class ExportIntegrityError(ExportError):
    """A stored file the export would copy is missing or its bytes no longer match their sha256."""


@dataclass
class ExportOptions:
    """What to export. ``parts`` is a subset of :data:`PARTS`; ``subjects`` pseudonyms or None."""

    out: Path
    subjects: list[str] | None = None
    parts: tuple[str, ...] = PARTS
    anonymize: bool = False
    #: With --anonymize: a secret that makes the codes reproducible (HMAC of the pseudonym).
    anonymize_key: str | None = None
    zip: bool = False
    #: Minutiae of an image that has no stored template: ``minutiae(FingerImage) -> (list of
    #: Minutia, finger quality 0-100)``. The station passes its extract stage's function
    #: (``station.stages.extract.image_minutiae``); ``db`` extracts nothing itself. None: such an
    #: image gets no template (counted in ``ExportSummary.without_template``).
    minutiae: Callable[[FingerImage], tuple[list, int]] | None = None
    #: Leave out stored files that are missing or damaged (listed in the summary, manifest.json
    #: and export.json) instead of stopping with :class:`ExportIntegrityError`.
    skip_damaged: bool = False
    #: Folders 0750 and files 0640 (readable by the owner's group) instead of 0700 and 0600.
    group_readable: bool = False
    #: Replace an existing export at ``out`` (only an fpstation export, once the new one is done).
    replace: bool = False
    #: Processes that run ``minutiae`` for images without a stored template (1: in this
    #: process). More than one needs a picklable ``minutiae`` (a module-level function); the
    #: export is the same bytes whatever the count.
    workers: int = 1

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        unknown = [p for p in self.parts if p not in PARTS]
        if unknown or not self.parts:
            raise ExportError(f"unknown export format(s) {unknown or '(none)'}; choose from "
                              f"{', '.join(PARTS)}")
        self.parts = tuple(p for p in PARTS if p in self.parts)


@dataclass
class ExportSummary:
    path: Path
    subjects: int = 0
    files: int = 0
    bytes: int = 0
    templates: int = 0
    extracted: int = 0
    #: Images exported without a template (none stored and no ``minutiae`` function given).
    without_template: int = 0
    problems: list[str] = field(default_factory=list)
    #: Stored files left out with ``skip_damaged``: path in the export, sha256, what it is, why.
    left_out: list[dict] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# Sinks: a folder or a zip file, both written under a temporary name beside --out and renamed
# into place at the end, so that --out is either a complete export or absent.
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ExportModes:
    """Permission bits of what an export writes (folders and files; zip entries alike)."""

    folder: int = 0o700
    file: int = 0o600

    @classmethod
    def for_group(cls, group_readable: bool) -> "ExportModes":
        return cls(0o750, 0o640) if group_readable else cls()


def _hashing_copy(src: Path, out) -> tuple[str, int]:
    """Copy the file at ``src`` into the open binary file ``out``; its sha256 and size."""
    digest = hashlib.sha256()
    size = 0
    with open(src, "rb") as fh:
        while block := fh.read(1 << 20):
            digest.update(block)
            out.write(block)
            size += len(block)
    return digest.hexdigest(), size


def _output_error(out: Path, exc: OSError) -> ExportError:
    return ExportError(f"cannot write the export at {out}: {exc.strerror or exc}"
                       f"{' (' + str(exc.filename) + ')' if exc.filename else ''}; choose another "
                       "--out, or a folder you may write to")


def _temporary_sibling(out: Path, suffix: str) -> Path:
    """``.<name>.<random><suffix>`` beside ``out`` (its parent created); private to the owner."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if suffix in (".partial", ".old"):
            return Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent))
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent)
        os.close(fd)
        return Path(tmp)
    except OSError as exc:
        raise _output_error(out, exc) from exc


def _is_export_zip(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as zf:
            return MARKER in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


class _DirSink:
    def __init__(self, out: Path, modes: ExportModes, replace: bool):
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            if not out.is_dir() or not (out / MARKER).is_file():
                raise ExportError(f"{out} exists and is neither an empty folder nor an fpstation "
                                  "export; choose a new --out")
            if not replace:
                raise ExportError(f"{out} holds an export; choose a new --out, or pass --force to "
                                  "replace it")
        self.final = out
        self.modes = modes
        self.root = _temporary_sibling(out, ".partial")
        os.chmod(self.root, modes.folder)
        self._folders: set[Path] = {self.root}

    def _target(self, name: str) -> Path:
        path = self.root / name
        missing = []
        folder = path.parent
        while folder not in self._folders:
            missing.append(folder)
            folder = folder.parent
        for folder in reversed(missing):
            folder.mkdir(exist_ok=True)
            os.chmod(folder, self.modes.folder)
            self._folders.add(folder)
        return path

    def _open(self, path: Path):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, self.modes.file)
        os.fchmod(fd, self.modes.file)  # whatever the umask
        return os.fdopen(fd, "wb")

    def write(self, name: str, data: bytes) -> None:
        with self._open(self._target(name)) as out:
            out.write(data)
            out.flush()
            os.fsync(out.fileno())

    def write_file(self, name: str, src: Path) -> tuple[str, int]:
        with self._open(self._target(name)) as out:
            result = _hashing_copy(src, out)
            out.flush()
            os.fsync(out.fileno())
        return result

    def close(self, marker: bytes) -> None:
        self.write(MARKER, marker)
        fsync_dir(self.root)
        old = None
        if self.final.is_dir():  # the empty folder --out named, or the export it replaces
            old = _temporary_sibling(self.final, ".old")
            os.rmdir(old)
            os.rename(self.final, old)
        os.rename(self.root, self.final)
        fsync_dir(self.final.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


class _ZipSink:
    def __init__(self, out: Path, modes: ExportModes, replace: bool):
        self.final = out if out.suffix.lower() == ".zip" else out.with_name(out.name + ".zip")
        if self.final.exists():
            if not _is_export_zip(self.final):
                raise ExportError(f"{self.final} exists and is not an fpstation export; choose a "
                                  "new --out")
            if not replace:
                raise ExportError(f"{self.final} exists; choose a new --out, or pass --force to "
                                  "replace it")
        self.modes = modes
        self.tmp = _temporary_sibling(self.final, ".tmp")
        os.chmod(self.tmp, modes.file)
        self.zf = zipfile.ZipFile(self.tmp, "w", compression=zipfile.ZIP_DEFLATED,
                                  compresslevel=6, allowZip64=True)
        self._folders: set[str] = set()

    def _info(self, name: str) -> zipfile.ZipInfo:
        parts = name.split("/")[:-1]
        for k in range(1, len(parts) + 1):  # folder entries, so that unzip applies their mode
            folder = "/".join(parts[:k]) + "/"
            if folder not in self._folders:
                self._folders.add(folder)
                entry = zipfile.ZipInfo(folder, date_time=ZIP_DATE)
                entry.create_system = 3
                entry.external_attr = ((0o040000 | self.modes.folder) << 16) | 0x10
                self.zf.writestr(entry, b"")
        info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
        info.compress_type = zipfile.ZIP_DEFLATED
        info.external_attr = (0o100000 | self.modes.file) << 16
        info.create_system = 3
        return info

    def write(self, name: str, data: bytes) -> None:
        self.zf.writestr(self._info(name), data, compresslevel=6)

    def write_file(self, name: str, src: Path) -> tuple[str, int]:
        info = self._info(name)
        info.file_size = src.stat().st_size
        big = info.file_size >= 1 << 31
        with self.zf.open(info, "w", force_zip64=big) as out:
            return _hashing_copy(src, out)

    def close(self, marker: bytes) -> None:
        self.write(MARKER, marker)
        self.zf.close()
        with open(self.tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(self.tmp, self.final)
        fsync_dir(self.final.parent)

    def abort(self) -> None:
        try:
            self.zf.close()
        except Exception:  # noqa: BLE001 - the file is deleted anyway
            pass
        finally:
            self.tmp.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------

def _safe(name: str) -> str:
    cleaned = _SAFE.sub("_", name).strip("._") or "x"
    return cleaned[:100]


def _iso(moment: datetime | None) -> str | None:
    return moment.isoformat().replace("+00:00", "Z") if moment is not None else None


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":"))


def _clean_float(value):
    if value is None:
        return None
    value = float(value)
    return value if np.isfinite(value) else None


def _to_500ppi(pixels: np.ndarray, ppi: float) -> tuple[np.ndarray, float]:
    """Pixels resampled to 500 ppi (deterministic) and the scale factor applied."""
    if abs(ppi - EXPORT_PPI) < 1e-6:
        return pixels, 1.0
    import cv2
    scale = EXPORT_PPI / ppi
    h, w = pixels.shape
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(pixels, size, interpolation=interp), scale


# --------------------------------------------------------------------------------------------
# Export
# --------------------------------------------------------------------------------------------

class _Exporter:
    def __init__(self, database: Database, options: ExportOptions,
                 progress: Callable[[str], None] | None):
        self.db = database
        self.opt = options
        self.say = progress or (lambda _m: None)
        self.summary = ExportSummary(options.out)
        self._key = (options.anonymize_key or secrets.token_hex(32)).encode()
        self._codes: set[str] = set()
        self._code_of: dict[int, str] = {}
        self._subject_left_out: list[dict] = []
        self._results = 0
        self._pool = None
        self._workers = max(1, int(options.workers))
        #: Images of the current finger whose minutiae are being extracted, in export order.
        self._pending: list[_Pending] = []

    # -- subject codes ---------------------------------------------------------------------
    def code_for(self, subject: Subject) -> str:
        if not self.opt.anonymize:
            name = _safe(subject.pseudonym)
            return name if name == subject.pseudonym else f"{name}-{subject.id}"
        return self._code_of[subject.id]

    def _code(self, pseudonym: str) -> str:
        digest = hmac.new(self._key, pseudonym.encode(), hashlib.sha256).hexdigest()
        code = f"ANON-{digest[:12].upper()}"
        while code in self._codes:  # (practically never)
            digest = hashlib.sha256(digest.encode()).hexdigest()
            code = f"ANON-{digest[:12].upper()}"
        self._codes.add(code)
        return code

    # -- output ------------------------------------------------------------------------------
    def emit(self, name: str, data: bytes, row: dict) -> dict:
        self.sink.write(name, data)
        sha = hashlib.sha256(data).hexdigest()
        return self._record(name, sha, len(data), row)

    def emit_blob(self, name: str, sha: str, size: int, row: dict, what: str) -> dict | None:
        """Copy a stored file into the export, hashing it as it is written; None if left out.

        ``what`` names the file for a person (the capture or artifact it belongs to).
        """
        path = self.db.blobs.path(sha)
        if self.opt.skip_damaged:
            problem = self.blob_problem(sha)
            if problem is not None:
                self.leave_out(name, sha, what, problem)
                return None
        try:
            got, got_size = self.sink.write_file(name, path)
        except FileNotFoundError:
            raise self.damaged(sha, what, "missing") from None
        if got != sha:
            raise self.damaged(sha, what, f"corrupted (its bytes now hash to {got})")
        return self._record(name, sha, got_size, row)

    def blob_bytes(self, sha: str, what: str, name: str) -> bytes | None:
        """A stored file's bytes, checked against their sha256; None if left out."""
        try:
            data = self.db.blobs.path(sha).read_bytes()
        except FileNotFoundError:
            problem = "missing"
        else:
            got = hashlib.sha256(data).hexdigest()
            if got == sha:
                return data
            problem = f"corrupted (its bytes now hash to {got})"
        if not self.opt.skip_damaged:
            raise self.damaged(sha, what, problem)
        self.leave_out(name, sha, what, problem)
        return None

    def blob_problem(self, sha: str) -> str | None:
        try:
            got = self.db.blobs.hash_of(sha)
        except BlobNotFoundError:
            return "missing"
        return None if got == sha else f"corrupted (its bytes now hash to {got})"

    def damaged(self, sha: str, what: str, problem: str) -> ExportIntegrityError:
        return ExportIntegrityError(
            f"stored file {sha} ({what}) is {problem}; nothing was exported. Run `fpstation db "
            "verify` to list every damaged file and restore them from a backup or by importing "
            "the session again, or export with --skip-damaged to leave such files out")

    def leave_out(self, name: str, sha: str, what: str, problem: str) -> None:
        entry = {"path": name, "sha256": sha, "what": what, "problem": problem}
        self.summary.left_out.append(entry)
        self._subject_left_out.append(entry)

    def _record(self, name: str, sha: str, size: int, row: dict) -> dict:
        self.summary.files += 1
        self.summary.bytes += size
        full = {**{c: "" for c in FILE_COLUMNS}, **row, "path": name, "sha256": sha, "bytes": size}
        self.files_csv.writerow([full[c] if full[c] is not None else "" for c in FILE_COLUMNS])
        return {"path": name, "sha256": sha, "bytes": size}

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> ExportSummary:
        opt = self.opt
        modes = ExportModes.for_group(opt.group_readable)
        sink = _ZipSink if opt.zip else _DirSink
        self.sink = sink(opt.out, modes, opt.replace)
        self.summary.path = self.sink.final
        work = Path(tempfile.mkdtemp(prefix="fpstation-export."))
        try:
            with open(work / "manifest.json", "w", encoding="utf-8", newline="\n") as mj, \
                    open(work / "manifest.csv", "w", encoding="utf-8", newline="") as fc, \
                    open(work / "results.csv", "w", encoding="utf-8", newline="") as rc:
                self.files_csv = csv.writer(fc, lineterminator="\n")
                self.files_csv.writerow(FILE_COLUMNS)
                self.results_csv = csv.writer(rc, lineterminator="\n")
                self.results_csv.writerow(RESULT_COLUMNS)
                header = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                          "anonymized": opt.anonymize, "parts": list(opt.parts),
                          "ppi": EXPORT_PPI}
                head = _canonical(header)[:-1]
                mj.write(head + ',"subjects":[\n')
                first = True
                for subject_id in self._subject_ids():
                    entry = self.subject(subject_id)
                    mj.write(("" if first else ",\n") + _canonical(entry))
                    first = False
                    self.summary.subjects += 1
                mj.write("\n]}\n")
            hashes = {}
            names = ["manifest.json", "manifest.csv"] + (["results.csv"] if self._results else [])
            for name in names:  # results.csv only when there are results
                hashes[name] = self.sink.write_file(name, work / name)[0]
            marker = {**header, "subjects": self.summary.subjects, "files": self.summary.files,
                      "manifests": hashes}
            if opt.skip_damaged:
                marker["left_out"] = self.summary.left_out
            self.sink.close((json.dumps(marker, sort_keys=True, indent=2) + "\n").encode())
        except OSError as exc:
            self.sink.abort()
            raise _output_error(self.sink.final, exc) from exc
        except BaseException:
            self.sink.abort()
            raise
        finally:
            shutil.rmtree(work, ignore_errors=True)
            if self._pool is not None:
                self._pool.shutdown(cancel_futures=True)
        return self.summary

    def _subject_ids(self) -> list[int]:
        with self.db.read_session() as s:
            stmt = select(Subject.id, Subject.pseudonym).order_by(Subject.pseudonym)
            rows = s.execute(stmt).all()
        if self.opt.subjects:
            wanted = set(self.opt.subjects)
            found = {p for _, p in rows}
            missing = sorted(wanted - found)
            if missing:
                raise ExportError(f"no subject {', '.join(missing)} in the database; "
                                  "`fpstation db info` counts the subjects stored")
            rows = [r for r in rows if r[1] in wanted]
        if self.opt.anonymize:  # in code order, so that the order tells nothing about pseudonyms
            self._code_of = {i: self._code(p) for i, p in rows}
            rows = sorted(rows, key=lambda r: self._code_of[r[0]])
        return [i for i, _ in rows]

    def subject(self, subject_id: int) -> dict:
        with self.db.read_session() as s:
            subject = s.get(Subject, subject_id)
            code = self.code_for(subject)
            self.say(f"subject {code}")
            base = f"subjects/{code}"
            sessions = s.scalars(select(EnrollmentSession)
                                 .where(EnrollmentSession.subject_id == subject_id,
                                        EnrollmentSession.status == "complete")
                                 .order_by(EnrollmentSession.uid)).all()
            uid_of = {x.id: x.uid for x in sessions}
            entry: dict[str, Any] = {
                "code": code, "consent": subject.consent,
                "consent_scope": subject.consent_scope, "consent_at": _iso(subject.consent_at),
                "created_at": _iso(subject.created_at), "sessions": [], "fingers": [],
                "pipeline_runs": []}
            if not self.opt.anonymize:
                entry["pseudonym"] = subject.pseudonym
            self._subject_left_out = []
            if self.opt.skip_damaged:
                entry["left_out"] = self._subject_left_out
            for sess in sessions:
                entry["sessions"].append(self.session_entry(s, sess, base, code))
            fingers = s.scalars(select(Finger).where(Finger.subject_id == subject_id)
                                .order_by(Finger.position)).all()
            run_ids: set[int] = set()
            for finger in fingers:
                entry["fingers"].append(self.finger_entry(s, finger, base, code, uid_of, run_ids))
            if run_ids:
                for run in s.scalars(select(PipelineRun).where(PipelineRun.id.in_(run_ids))
                                     .order_by(PipelineRun.id)):
                    entry["pipeline_runs"].append({
                        "run": run.id, "stage": run.stage, "code_version": run.code_version,
                        "parameters": run.parameters, "started_at": _iso(run.started_at),
                        "duration_s": _clean_float(run.duration_s), "status": run.status,
                        "error_message": run.error_message,
                        "session": uid_of.get(run.session_id),
                        "finger": (s.get(Finger, run.finger_id).position
                                   if run.finger_id else None)})
        return entry

    def session_entry(self, s, sess: EnrollmentSession, base: str, code: str) -> dict:
        out: dict[str, Any] = {
            "uid": sess.uid, "station": sess.station,
            "operator": None if self.opt.anonymize else sess.operator,
            "started_at": _iso(sess.started_at), "finished_at": _iso(sess.finished_at),
            "software_version": sess.meta.get("software_version"), "files": []}
        if "raw" not in self.opt.parts:
            return out
        folder = f"{base}/sessions/{_safe(sess.uid)}"
        out["folder"] = folder
        files = s.scalars(select(SessionFile).where(SessionFile.session_id == sess.id)
                          .order_by(SessionFile.path)).all()
        row = {"subject": code, "session": sess.uid}
        for f in files:
            blob = s.get(Blob, f.blob_sha256)
            what = f"{f.role} file {f.path} of session {sess.uid}"
            name = f"{folder}/{f.path}"
            if f.role == "manifest" and self.opt.anonymize:
                raw = self.blob_bytes(f.blob_sha256, what, name)
                if raw is None:
                    continue
                manifest = SessionManifest.from_json(raw)
                data = dataclasses.replace(manifest, operator=ANON_OPERATOR,
                                           subject_pseudonym=code).to_json()
                rec = self.emit(name, data, {**row, "item": "session-manifest", "format": "json"})
            else:
                rec = self.emit_blob(name, f.blob_sha256, blob.size,
                                     {**row, "item": f"session-{f.role}",
                                      "format": Path(f.path).suffix.lstrip(".")}, what)
                if rec is None:
                    continue
            out["files"].append({**rec, "role": f.role, "source_path": f.path})
        caps = s.execute(select(CaptureRecord.source_path, CaptureRecord.blob_sha256,
                                CaptureRecord.size, CaptureRecord.source_id, CaptureRecord.step,
                                CaptureRecord.modality, Finger.position)
                         .join(Finger, Finger.id == CaptureRecord.finger_id)
                         .where(CaptureRecord.session_id == sess.id)
                         .order_by(CaptureRecord.source_path)).all()
        for path, sha, size, source_id, step, modality, position in caps:
            self.emit_blob(f"{folder}/{path}", sha, size, {
                **row, "finger": position, "finger_label": FingerPosition(position).label,
                "item": "capture", "source": source_id, "step": step, "modality": modality,
                "format": Path(path).suffix.lstrip(".")},
                f"capture {source_id} ({path}) of session {sess.uid}")
        return out

    def finger_entry(self, s, finger: Finger, base: str, code: str, uid_of: dict[int, str],
                     run_ids: set[int]) -> dict:
        pos = FingerPosition(finger.position)
        fdir = f"{base}/fingers/{finger_folder_name(pos) if pos else '00-unknown'}"
        row = {"subject": code, "finger": int(pos), "finger_label": pos.label}
        captures = s.scalars(select(CaptureRecord)
                             .where(CaptureRecord.finger_id == finger.id,
                                    CaptureRecord.session_id.in_(list(uid_of)))
                             .order_by(CaptureRecord.session_id, CaptureRecord.id)).all()
        source_of = {c.id: c.source_id for c in captures}
        artifacts = s.scalars(select(Artifact).where(Artifact.finger_id == finger.id)
                              .order_by(Artifact.id)).all()
        templates_by_capture: dict[int, Artifact] = {}
        templates_by_artifact: dict[int, Artifact] = {}
        for art in artifacts:
            if art.kind == "template":
                if art.source_capture_id is not None:
                    templates_by_capture.setdefault(art.source_capture_id, art)
                elif art.source_artifact_id is not None:
                    templates_by_artifact.setdefault(art.source_artifact_id, art)
        entry: dict[str, Any] = {"position": int(pos), "kind": finger.kind, "label": pos.label,
                                 "captures": [], "images": [], "clouds": [], "artifacts": [],
                                 "results": []}
        for c in captures:
            uid = uid_of[c.session_id]
            entry["captures"].append({
                "session": uid, "id": c.source_id, "step": c.step, "modality": c.modality,
                "frame_index": c.frame_index, "sample_index": c.sample_index,
                "superseded": c.superseded, "retake_of": source_of.get(c.retake_of_id),
                "sha256": c.blob_sha256, "bytes": c.size, "media_type": c.media_type,
                "source_path": c.source_path, "captured_at": _iso(c.captured_at),
                "device": {"kind": c.device_kind, "model": c.device_model,
                           "serial": c.device_serial, "firmware": c.device_firmware,
                           "url": c.device_url},
                "quality": c.quality})
            stem = f"{_safe(uid)}_{_safe(Path(c.source_path).stem)}"  # as the session names it
            what = f"capture {c.source_id} ({c.source_path}) of session {uid}"
            crow = {**row, "session": uid, "source": c.source_id, "step": c.step,
                    "modality": c.modality}
            if c.modality == "contact-frame" and (c.sample_index is not None or (
                    not c.superseded and c.meta.get("_session", {}).get("sampled_pages"))):
                pages = c.meta.get("_session", {}).get("sampled_pages") or None
                for image in self.images_of(c.blob_sha256, pages, None, ImageModality.CONTACT,
                                            templates_by_capture.get(c.id), fdir, stem, crow,
                                            impression=0, what=what):
                    # the entry itself: templates extracted meanwhile are added to it later
                    image.update(session=uid, capture=c.source_id, sample_index=c.sample_index)
                    entry["images"].append(image)
            if c.modality == "scan-3d" and "ply" in self.opt.parts:
                rec = self.cloud(c.blob_sha256, c.size, c.media_type, f"{fdir}/clouds/{stem}.ply",
                                 {**crow, "item": "cloud"}, what)
                if rec is not None:
                    entry["clouds"].append({**rec, "session": uid, "capture": c.source_id})
        for art in artifacts:
            if art.pipeline_run_id:
                run_ids.add(art.pipeline_run_id)
            stem = f"artifact-{art.id}_{_safe(art.name)}"
            what = f"artifact {art.id} {art.name!r} ({art.kind}) of finger {pos.label}"
            arow = {**row, "source": f"artifact-{art.id}", "modality": art.subtype}
            rec: dict[str, Any] = {
                "artifact": art.id, "kind": art.kind, "subtype": art.subtype, "name": art.name,
                "sha256": art.blob_sha256, "media_type": art.media_type, "ppi": art.ppi,
                "meta": art.meta, "created_at": _iso(art.created_at), "run": art.pipeline_run_id,
                "source_capture": None,
                "source_artifact": art.source_artifact_id}
            if "raw" in self.opt.parts:
                ext = _EXTENSIONS.get(art.media_type, "")
                blob = s.get(Blob, art.blob_sha256)
                copied = self.emit_blob(f"{fdir}/artifacts/{stem}{ext}", art.blob_sha256,
                                        blob.size, {**arow, "item": f"artifact-{art.kind}",
                                                    "format": ext.lstrip(".")}, what)
                if copied is not None:
                    rec["file"] = copied["path"]
            if art.source_capture_id is not None:
                src = s.get(CaptureRecord, art.source_capture_id)
                rec["source_capture"] = {"session": uid_of.get(src.session_id), "id": src.source_id}
            entry["artifacts"].append(rec)
            if art.kind == "image":
                try:
                    modality = ImageModality(art.subtype)
                except ValueError:
                    modality = ImageModality.OTHER
                for image in self.images_of(art.blob_sha256, None, art.ppi, modality,
                                            templates_by_artifact.get(art.id), fdir, stem, arow,
                                            impression=0, what=what):
                    image["artifact"] = art.id
                    entry["images"].append(image)
            elif art.kind == "cloud" and "ply" in self.opt.parts:
                blob = s.get(Blob, art.blob_sha256)
                cloud = self.cloud(art.blob_sha256, blob.size, art.media_type,
                                   f"{fdir}/clouds/{stem}.ply", {**arow, "item": "cloud"}, what)
                if cloud is not None:
                    entry["clouds"].append({**cloud, "artifact": art.id})
        self.finish_extractions(pos)
        results = s.scalars(select(Result).where(Result.finger_id == finger.id)
                            .options(selectinload(Result.pipeline_run))
                            .order_by(Result.id)).all()
        for res in results:
            if res.pipeline_run_id:
                run_ids.add(res.pipeline_run_id)
            figures = {k: _clean_float(getattr(res, k)) for k in RESULT_FIGURES}
            details = {k: getattr(res, k) for k in RESULT_DETAILS}
            capture = None
            if res.capture_id is not None:
                src = s.get(CaptureRecord, res.capture_id)
                capture = {"session": uid_of.get(src.session_id), "id": src.source_id}
            entry["results"].append({"stage": res.stage, "session": uid_of.get(res.session_id),
                                     "run": res.pipeline_run_id, **figures, **details,
                                     "capture": capture, "figures": res.figures,
                                     "created_at": _iso(res.created_at)})
            run = res.pipeline_run
            self._results += 1
            self.results_csv.writerow([
                code, uid_of.get(res.session_id, ""), int(pos), pos.label, res.stage,
                *["" if figures[k] is None else repr(figures[k]) for k in RESULT_FIGURES],
                *["" if details[k] is None else str(details[k]) for k in RESULT_DETAILS],
                capture["id"] if capture else "", _canonical(res.figures), run.code_version if run else "",
                run.status if run else "", "" if not run or run.duration_s is None
                else repr(run.duration_s), (run.error_message or "") if run else "",
                _iso(res.created_at)])
        return entry

    # -- images, templates, clouds --------------------------------------------------------
    def images_of(self, sha: str, pages, stored_ppi: float | None, modality: ImageModality,
                  stored_template: Artifact | None, fdir: str, stem: str, row: dict,
                  impression: int, what: str) -> list[dict]:
        from core.io.image_io import read_image_pages
        data = self.blob_bytes(sha, what, f"{fdir}/images/{stem}")
        if data is None:
            return []
        try:
            frames = read_image_pages(data, pages, name=f"stored image {sha} ({what})")
        except FpstationError as exc:
            problem = f"{fdir}/{stem}: the stored image {sha} cannot be read ({exc})"
            self.summary.problems.append(problem)
            return [{"name": stem, "error": problem}]
        out = []
        for page, (pixels, file_ppi) in zip(pages or [None], frames):
            ppi = stored_ppi or file_ppi or DEFAULT_PPI
            name = stem if page is None else f"{stem}_p{page:03d}"
            pixels500, scale = _to_500ppi(pixels, ppi)
            h, w = pixels500.shape
            rec: dict[str, Any] = {"name": name, "width": w, "height": h, "ppi": EXPORT_PPI,
                                   "source_ppi": ppi}
            if "png" in self.opt.parts:
                from core.io.image_io import encode_image
                rec["png"] = self.emit(f"{fdir}/images/{name}.png",
                                       encode_image(pixels500, "png", ppi=EXPORT_PPI),
                                       {**row, "item": "image", "format": "png"})
            if "iso" in self.opt.parts or "ansi" in self.opt.parts:
                self.templates(rec, pixels500, scale, ppi, modality, stored_template, fdir, name,
                               row, impression, int(row.get("finger") or 0))
            out.append(rec)
        return out

    def stored_minutiae(self, scale, source_ppi, stored: Artifact,
                        name: str) -> tuple[list, str, int] | None:
        """The image's minutiae from its stored template, "stored" and the template's finger
        quality (0-100); None when the stored template is damaged and left out.

        A stored template made at the image's own resolution is scaled as the image was
        (``scale``): its record keeps whole pixels per cm (500 ppi reads back as 500.38), and
        scaling by that rounded figure would move minutiae by up to a pixel."""
        from core.templates import read_template
        raw = self.blob_bytes(stored.blob_sha256,
                              f"template artifact {stored.id} {stored.name!r}", name)
        if raw is None:
            return None
        template = read_template(raw)
        factor = scale
        if template.x_ppi and abs(template.x_ppi - source_ppi) > _PPCM_STEP / 2 + 1e-6:
            factor = EXPORT_PPI / template.x_ppi     # made at another resolution
        views = template.views[:1]
        minutiae = [Minutia(m.x * factor, m.y * factor, m.direction, m.type, m.quality)
                    for v in views for m in v.minutiae]
        return minutiae, "stored", (views[0].finger_quality if views else 0)

    def templates(self, rec: dict, pixels500, scale, source_ppi, modality, stored, fdir, name,
                  row, impression, position) -> None:
        """Add the image's templates to ``rec`` (its manifest entry): from its stored template,
        else from the ``minutiae`` function (written by :meth:`finish_extractions`, at the end
        of the finger, so that the extraction can run in other processes meanwhile)."""
        h, w = pixels500.shape
        where = _TemplateSpot(rec, w, h, fdir, name, row, impression, position)
        if stored is None or stored.meta.get("page"):
            if self.opt.minutiae is None:
                self.summary.without_template += 1
                return
            self._pending.append(_Pending(where, self.extraction(pixels500, modality)))
            return
        try:
            found = self.stored_minutiae(scale, source_ppi, stored, f"{fdir}/templates/{name}")
        except FpstationError as exc:
            self.no_minutiae(where, str(exc))
            return
        if found is not None:
            self.write_templates(where, *found)

    def extraction(self, pixels500, modality) -> Callable[[], tuple[list, int]]:
        """A function giving the image's (minutiae, finger quality): computed by the pool when
        there is one (started now), else here when called."""
        image = FingerImage(pixels500, EXPORT_PPI, modality)
        pool = self.pool()
        if pool is None:
            fn = self.opt.minutiae
            return lambda: _minutiae_and_quality(fn(image))
        future = pool.submit(_extract_minutiae, self.opt.minutiae, image)

        def result() -> tuple[list, int]:
            error, value = future.result()
            if error is not None:
                raise FpstationError(error)
            return value
        return result

    def pool(self):
        """The extraction processes (started on first use), or None to extract here."""
        if self._pool is None and self._workers > 1:
            import pickle
            try:
                pickle.dumps(self.opt.minutiae)
            except (pickle.PicklingError, AttributeError, TypeError):
                self._workers = 1             # a lambda or a local function: extract here
                return None
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(self._workers, mp_context=mp.get_context("spawn"))
        return self._pool

    def finish_extractions(self, finger: FingerPosition) -> None:
        """Write the templates of the finger's images whose minutiae were being extracted."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        self.say(f"finger {finger.label}: minutiae of {len(pending)} image(s) without a stored "
                 f"template ({self._workers} process{'es' if self._workers > 1 else ''})")
        for item in pending:
            try:
                minutiae, quality = item.result()
            except FpstationError as exc:
                self.no_minutiae(item.where, str(exc))
                continue
            self.summary.extracted += 1
            self.write_templates(item.where, minutiae, "extracted", quality)

    def no_minutiae(self, where: "_TemplateSpot", error: str) -> None:
        self.summary.problems.append(f"{where.fdir}/{where.name}: no minutiae ({error})")
        where.rec["minutiae_error"] = error

    def write_templates(self, where: "_TemplateSpot", minutiae: list, origin: str,
                        quality: int) -> None:
        from core.templates import (TemplateFormat, fit_view, template_from_minutiae, write_ansi,
                                    write_iso)
        w, h = where.width, where.height
        minutiae = fit_view(minutiae, w, h)
        rec = where.rec
        rec.update({"minutiae": len(minutiae), "minutiae_origin": origin,
                    "finger_quality": quality})
        for part, fmt, writer in (("iso", TemplateFormat.ISO_19794_2_2005, write_iso),
                                  ("ansi", TemplateFormat.ANSI_378_2004, write_ansi)):
            if part not in self.opt.parts:
                continue
            template = template_from_minutiae(minutiae, width=w, height=h, ppi=EXPORT_PPI,
                                              finger_position=where.position,
                                              impression_type=where.impression,
                                              finger_quality=quality, format=fmt)
            rec[part] = self.emit(f"{where.fdir}/templates/{where.name}.{part}.fmr",
                                  writer(template), {**where.row, "item": f"template-{part}",
                                                     "format": part, "minutiae": len(minutiae)})
            self.summary.templates += 1

    def cloud(self, sha: str, size: int, media: str, name: str, row: dict,
              what: str) -> dict | None:
        if media == "application/x-ply":
            return self.emit_blob(name, sha, size, {**row, "format": "ply"}, what)
        from core.io.pointcloud_io import parse_point_cloud, ply_bytes
        ext = {"model/stl": "stl", "application/x-xyz": "xyz"}.get(media, "ply")
        data = self.blob_bytes(sha, what, name)
        if data is None:
            return None
        cloud = parse_point_cloud(data, ext, name=sha)
        return self.emit(name, ply_bytes(cloud), {**row, "format": "ply"})


@dataclass(frozen=True)
class _TemplateSpot:
    """Where an image's templates go: its manifest entry, 500 ppi size, names, CSV row."""

    rec: dict
    width: int
    height: int
    fdir: str
    name: str
    row: dict
    impression: int
    position: int


@dataclass(frozen=True)
class _Pending:
    where: _TemplateSpot
    result: Callable[[], tuple[list, int]]


def _minutiae_and_quality(found) -> tuple[list, int]:
    minutiae, quality = found
    return list(minutiae), int(quality)


def _extract_minutiae(minutiae, image: FingerImage) -> tuple[str | None, tuple | None]:
    """(None, (minutiae, quality)) or (the error's message, None): in an extraction process
    (the project's errors are sent back as text, so that an error that does not pickle
    reaches the export all the same)."""
    try:
        return None, _minutiae_and_quality(minutiae(image))
    except FpstationError as exc:
        return str(exc), None


def export(database: Database, options: ExportOptions,
           progress: Callable[[str], None] | None = None) -> ExportSummary:
    """Write the export described by ``options``; see docs/formats/export.md for the layout.

    Raises
    ------
    ExportError
        The output exists, an option is wrong, or a subject asked for is not stored.
    """
    return _Exporter(database, options, progress).run()


# --------------------------------------------------------------------------------------------
# Reading an export back (round trip)
# --------------------------------------------------------------------------------------------

def read_export_manifest(folder: str | os.PathLike) -> dict:
    """The export's manifest.json, checked against the hashes in export.json."""
    folder = Path(folder)
    try:
        marker = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ExportFormatError(f"{folder / MARKER}: cannot be read ({exc}); {folder} is not a "
                                "complete fpstation export") from exc
    if marker.get("format") != FORMAT_NAME or marker.get("format_version") != FORMAT_VERSION:
        raise ExportFormatError(f"{folder / MARKER}: format {marker.get('format')!r} version "
                                f"{marker.get('format_version')!r} is not {FORMAT_NAME} "
                                f"{FORMAT_VERSION}")
    raw = (folder / "manifest.json").read_bytes()
    expected = marker.get("manifests", {}).get("manifest.json")
    if sha256_bytes(raw) != expected:
        raise ExportFormatError(f"{folder / 'manifest.json'} does not match the sha256 in "
                                f"{MARKER}; the export was changed or is damaged")
    return json.loads(raw)


def import_export(database: Database, folder: str | os.PathLike,
                  progress: Callable[[str], None] | None = None) -> dict:
    """Import an export: its session folders, derived files (artifacts), runs and results.

    Sessions are imported (idempotently) by :func:`db.importer.import_session`; runs, artifacts
    and results already present (same finger, stage, times, hashes) are not added twice.
    """
    from db.importer import import_session, insert_ignore
    from db.models import utc_now
    folder = Path(folder)
    say = progress or (lambda _m: None)
    manifest = read_export_manifest(folder)
    if "raw" not in manifest.get("parts", []):
        raise ExportFormatError(f"{folder}: the export was made without the 'raw' part (no "
                                "session folders); it cannot be imported")
    summary = {"sessions": 0, "results": 0, "artifacts": 0}
    for subj in manifest["subjects"]:
        uids = []
        for sess in subj["sessions"]:
            import_session(database, folder / sess["folder"], progress=say)
            uids.append(sess["uid"])
            summary["sessions"] += 1
        pseudonym = subj.get("pseudonym") or subj["code"]
        # artifact files first, outside any transaction
        for f in subj["fingers"]:
            for art in f["artifacts"]:
                database.blobs.put_file(folder / art["file"], art["sha256"])
        with database.session() as s:
            subject = s.scalar(select(Subject).where(Subject.pseudonym == pseudonym))
            if subject is None:
                raise ExportFormatError(f"{folder}: subject {pseudonym} has no session in the export")
            created = _parse(subj.get("created_at"))
            if created is not None and created < subject.created_at:
                subject.created_at = created  # the subject was first enrolled elsewhere
            if subj.get("consent") is not None and subject.consent is None:
                subject.consent = subj["consent"]
                subject.consent_scope = subj.get("consent_scope")
                subject.consent_at = _parse(subj.get("consent_at"))
            fingers = {p: fid for fid, p in s.execute(
                select(Finger.id, Finger.position).where(Finger.subject_id == subject.id))}
            sessions = {u: i for i, u in s.execute(
                select(EnrollmentSession.id, EnrollmentSession.uid)
                .where(EnrollmentSession.uid.in_(uids)))}
            runs: dict[int, int] = {}
            for run in subj["pipeline_runs"]:
                sid = sessions.get(run["session"])
                started = _parse(run["started_at"])
                existing = s.scalar(select(PipelineRun.id).where(
                    PipelineRun.stage == run["stage"], PipelineRun.code_version == run["code_version"],
                    PipelineRun.started_at == started,
                    PipelineRun.session_id.is_(None) if sid is None else PipelineRun.session_id == sid))
                if existing is None:
                    new = PipelineRun(stage=run["stage"], code_version=run["code_version"],
                                      parameters=run["parameters"], started_at=started,
                                      duration_s=run["duration_s"], status=run["status"],
                                      error_message=run["error_message"], session_id=sid,
                                      finger_id=fingers.get(run["finger"]))
                    s.add(new)
                    s.flush()
                    existing = new.id
                runs[run["run"]] = existing
            for f in subj["fingers"]:
                fid = fingers.get(f["position"])
                if fid is None:
                    raise ExportFormatError(f"{folder}: finger {f['position']} of {pseudonym} has "
                                            "no capture in the export's sessions")
                new_ids: dict[int, int] = {}
                links = []
                for art in f["artifacts"]:
                    created = _parse(art["created_at"])
                    existing = s.scalar(select(Artifact.id).where(
                        Artifact.finger_id == fid, Artifact.blob_sha256 == art["sha256"],
                        Artifact.kind == art["kind"], Artifact.name == art["name"],
                        Artifact.created_at == created))
                    if existing is None:
                        size = (folder / art["file"]).stat().st_size
                        insert_ignore(s, database, Blob.__table__, [{
                            "sha256": art["sha256"], "size": size, "media_type": art["media_type"],
                            "created_at": utc_now()}], ["sha256"])
                        src = art["source_capture"]
                        cap_id = None
                        if src:
                            cap_id = s.scalar(select(CaptureRecord.id).where(
                                CaptureRecord.session_id == sessions.get(src["session"]),
                                CaptureRecord.source_id == src["id"]))
                        new = Artifact(finger_id=fid, kind=art["kind"], subtype=art["subtype"],
                                       name=art["name"], blob_sha256=art["sha256"],
                                       media_type=art["media_type"], ppi=art["ppi"],
                                       meta=art["meta"], created_at=created,
                                       pipeline_run_id=runs.get(art["run"]),
                                       source_capture_id=cap_id)
                        s.add(new)
                        s.flush()
                        existing = new.id
                        summary["artifacts"] += 1
                        if art["source_artifact"] is not None:
                            links.append((new, art["source_artifact"]))
                    new_ids[art["artifact"]] = existing
                for new, old_source in links:
                    new.source_artifact_id = new_ids.get(old_source)
                for res in f["results"]:
                    created = _parse(res["created_at"])
                    sid = sessions.get(res["session"])
                    src = res.get("capture")
                    cap_id = None
                    if src:
                        cap_id = s.scalar(select(CaptureRecord.id).where(
                            CaptureRecord.session_id == sessions.get(src["session"]),
                            CaptureRecord.source_id == src["id"]))
                    existing = s.scalar(select(Result.id).where(
                        Result.finger_id == fid, Result.stage == res["stage"],
                        Result.created_at == created, Result.capture_id.is_(None) if cap_id is None
                        else Result.capture_id == cap_id))
                    if existing is not None:
                        continue
                    s.add(Result(finger_id=fid, session_id=sid, stage=res["stage"],
                                 pipeline_run_id=runs.get(res["run"]), figures=res["figures"],
                                 created_at=created, capture_id=cap_id,
                                 **{k: res.get(k) for k in RESULT_FIGURES + RESULT_DETAILS}))
                    summary["results"] += 1
    return summary


def _parse(text: str | None) -> datetime | None:
    if text is None:
        return None
    return datetime.fromisoformat(text.replace("Z", "+00:00"))

