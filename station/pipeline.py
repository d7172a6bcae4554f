"""The pipeline runner: each captured finger's stages in worker processes, with per-stage
progress and cancellation, every result stored through ``db`` as soon as its stage finishes.

The runner owns running stages (``db`` stores and exports, ``core`` computes). A stage is a
module ``station/stages/<key>.py`` (interface: docs/station.md); stages whose module does not
exist yet are listed as "not available".
"""
from __future__ import annotations

import importlib
import logging
import multiprocessing as mp
import os
import queue as queue_mod
import threading
import time
import traceback
from concurrent.futures import BrokenExecutor, Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from core.capture import CaptureModality, sha256_file, utc_now
from core.errors import FpstationError
from core.session import Session, read_session
from station.errors import StationError

log = logging.getLogger(__name__)

__all__ = ["STAGE_ORDER", "CaptureRef", "FingerInputs", "FingerState", "PipelineRunner",
           "RunnerSnapshot", "StageDeclined", "StageCancelled", "StageEvent", "StageInfo",
           "StageState", "StoreContext", "available_stages", "stage_infos",
           "unprocessed_fingers"]

#: The stages in the order they run: (module key in ``station/stages/``, title, issue that
#: builds it). A stage joins by adding its module; a new stage is one more entry here.
STAGE_ORDER: tuple[tuple[str, str, int | None], ...] = (
    ("unwrap", "visualise and unwrap both scans", None),
    ("fusion", "fuse the two scans", 12),
    ("pose", "normalise the pose", 13),
    ("contact_registration", "register the eight contact frames", 14),
    ("contactless_registration", "register the three photos", 15),
    ("extract", "extract and store templates", None),
)


class StageDeclined(FpstationError):
    """Raised by a stage's ``compute`` when it cannot run on this finger (a skipped scan, too
    few correspondences): recorded as a result with this reason, not as a failure."""


class StageCancelled(FpstationError):
    """Raised inside a worker when the operator cancelled the stage."""


class StageState:
    """States of a stage of one finger (strings, for screens and JSON)."""

    UNAVAILABLE = "not-available"
    QUEUED = "queued"
    RUNNING = "running"
    STORING = "storing"
    DONE = "done"
    STORED = "stored"          # already in the database from an earlier run (crash resume)
    DECLINED = "declined"
    SKIPPED = "skipped"        # an earlier stage it needs did not give a result
    FAILED = "failed"
    CANCELLED = "cancelled"

    FINAL = frozenset({UNAVAILABLE, DONE, STORED, DECLINED, SKIPPED, FAILED, CANCELLED})
    GOOD = frozenset({DONE, STORED})


# --------------------------------------------------------------------------------------------
# What a stage sees
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CaptureRef:
    """One capture in use of the finger: session id, file (absolute), hash, frame index."""

    id: str
    step: str
    path: str
    sha256: str
    frame_index: int | None = None
    sampled: bool = False


@dataclass(frozen=True)
class FingerInputs:
    """The captures of one finger, as a worker process receives them (picklable).

    ``scans`` and ``photos`` map a step name to its capture in use (a skipped step is absent and
    its reason in ``skipped``); ``frames`` are the eight sampled contact frames in frame order.
    """

    session_folder: str
    session_id: str
    position: int
    scans: Mapping[str, CaptureRef]
    photos: Mapping[str, CaptureRef]
    frames: tuple[CaptureRef, ...]
    skipped: Mapping[str, str]

    @classmethod
    def from_session(cls, session: Session, position: int) -> "FingerInputs":
        """The in-use captures of finger ``position`` of a read session."""
        record = session.finger(position)
        scans, photos, skipped = {}, {}, {}
        for step in record.steps:
            if step.status.value == "skipped":
                skipped[step.name] = step.reason or "skipped"
            if step.modality == CaptureModality.CONTACT_FRAME:
                continue
            current = step.current
            if current and step.status.value == "done":
                c = current[0]
                ref = CaptureRef(c.id, c.step, str(session.path_of(c)), c.sha256)
                (scans if step.modality == CaptureModality.SCAN_3D else photos)[step.name] = ref
        frames = tuple(CaptureRef(c.id, c.step, str(session.path_of(c)), c.sha256,
                                  c.frame_index, True)
                       for c in session.sampled_frames(position) if not c.sampled_pages)
        return cls(str(session.folder), session.manifest.session_id, int(position), scans,
                   photos, frames, skipped)

    def digest(self) -> str:
        """A hash of the captures in use (ids and sha256): a stored result of the same finger
        with another digest was computed from other captures (before a retake)."""
        from core.capture import sha256_bytes
        refs = sorted([*self.scans.values(), *self.photos.values(), *self.frames],
                      key=lambda r: r.id)
        text = "\n".join(f"{r.id} {r.sha256}" for r in refs)
        return sha256_bytes(text.encode())[:16]

    @staticmethod
    def check(ref: CaptureRef) -> Path:
        """The capture's file, checked against the recorded sha256 first."""
        path = Path(ref.path)
        if sha256_file(path) != ref.sha256:
            raise FpstationError(f"{ref.path}: the file no longer matches its recorded sha256; "
                                 "verify the session (verify_session) before processing it")
        return path

    def load_scan(self, step: str):
        """The scan of ``step`` as a :class:`core.pointcloud.PointCloud` (mm)."""
        from core.io.pointcloud_io import parse_point_cloud
        ref = self.scans[step]
        return parse_point_cloud(self.check(ref).read_bytes(), "ply",
                                 name=f"{ref.id} ({ref.path})")

    def load_photo(self, step: str):
        """The photo of ``step`` as a grey :class:`core.image.FingerImage` (its ppi is nominal:
        a photo has no fixed scale)."""
        from core.image import ImageModality
        from core.io.image_io import read_image
        return read_image(self.check(self.photos[step]), default_ppi=500.0,
                          modality=ImageModality.CONTACTLESS)

    def load_frames(self) -> list:
        """The sampled contact frames as FingerImages (contact modality), in frame order."""
        from core.image import ImageModality
        from core.io.image_io import read_image
        return [read_image(self.check(ref), default_ppi=500.0, modality=ImageModality.CONTACT)
                for ref in self.frames]


@dataclass(frozen=True)
class StageImage:
    """A 2D image a stage made (an unwrapping, a registered photo), for the template stage.

    A stage's result that has ``images() -> tuple[StageImage, ...]`` gets templates extracted
    from those images. ``artifact`` names the stored image artifact it is, or ``capture`` the
    session capture id it is (a contact frame).
    """

    name: str
    image: Any
    artifact: str | None = None
    capture: str | None = None


@dataclass
class StoreContext:
    """What a stage's ``store`` function gets (in the main process, after ``compute``).

    Store through ``db.importer`` (``store_artifact``, ``record_result``) with ``finger_id``,
    ``session_id`` and ``run_id``; :meth:`capture_id` maps a session capture id to its database
    row, :meth:`artifact_id` finds an artifact an earlier stage stored for this finger.
    """

    database: Any
    stage: str
    session_uid: str
    session_id: int
    finger_id: int
    position: int
    run_id: int
    captures: Mapping[str, int]

    def capture_id(self, session_capture_id: str) -> int:
        try:
            return self.captures[session_capture_id]
        except KeyError:
            raise StationError(f"capture {session_capture_id!r} is not in the database for "
                               f"session {self.session_uid}") from None

    def artifact_id(self, name: str) -> int | None:
        """The newest artifact ``name`` stored for this finger by an ok run of this session."""
        from sqlalchemy import select

        from db.models import Artifact, PipelineRun
        with self.database.read_session() as s:
            return s.scalar(select(Artifact.id).join(PipelineRun,
                                                     PipelineRun.id == Artifact.pipeline_run_id)
                            .where(Artifact.finger_id == self.finger_id, Artifact.name == name,
                                   PipelineRun.session_id == self.session_id,
                                   PipelineRun.status == "ok")
                            .order_by(Artifact.id.desc()).limit(1))


@dataclass(frozen=True)
class StageInfo:
    """One stage as the runner knows it: ``available`` when its module exists."""

    key: str
    name: str
    title: str
    requires: tuple[str, ...]
    available: bool
    issue: int | None = None
    uses: tuple[str, ...] = ()

    @property
    def note(self) -> str:
        if self.available:
            return ""
        return "not available" + (f" (issue {self.issue})" if self.issue else "")


def _module(key: str):
    """The stage module of ``key``: ``station.stages.<key>``, or ``key`` itself when it is a
    dotted module path (tests, plug-ins); None when it does not exist."""
    name = key if "." in key else f"station.stages.{key}"
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name in (name, "station.stages"):
            return None
        raise


def stage_infos(order: Sequence[tuple[str, str, int | None]] = STAGE_ORDER) -> list[StageInfo]:
    """Every stage of ``order``, available or not."""
    out = []
    for key, title, issue in order:
        module = _module(key)
        if module is None:
            out.append(StageInfo(key, key.rsplit(".", 1)[-1].replace("_", "-"), title, (), False,
                                 issue))
        else:
            out.append(StageInfo(key, getattr(module, "NAME",
                                              key.rsplit(".", 1)[-1].replace("_", "-")),
                                 getattr(module, "TITLE", title),
                                 tuple(getattr(module, "REQUIRES", ())), True, issue,
                                 tuple(getattr(module, "USES", ()))))
    return out


def available_stages() -> list[str]:
    return [s.key for s in stage_infos() if s.available]


# --------------------------------------------------------------------------------------------
# Notifications and snapshots
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class StageEvent:
    """A stage of one finger changed: state, progress (0..1), a message; ``figures`` holds the
    stage's summary figures once stored."""

    session_id: str
    position: int
    stage: str
    state: str
    progress: float = 0.0
    message: str = ""
    seconds: float | None = None
    at: datetime = field(default_factory=utc_now)


@dataclass(frozen=True)
class FingerState:
    """Where one finger's processing stands: stage key -> (state, progress, message)."""

    session_id: str
    position: int
    stages: tuple[tuple[str, str, float, str], ...]

    @property
    def finished(self) -> bool:
        return all(state in StageState.FINAL for _k, state, _p, _m in self.stages)

    def state(self, key: str) -> str:
        return next(s for k, s, _p, _m in self.stages if k == key)


@dataclass(frozen=True)
class RunnerSnapshot:
    fingers: tuple[FingerState, ...]

    @property
    def idle(self) -> bool:
        return all(f.finished for f in self.fingers)


# --------------------------------------------------------------------------------------------
# Worker side (runs in the pool's processes)
# --------------------------------------------------------------------------------------------

_WORKER: dict = {}
_CANCEL_SLOTS = 1024


#: Pipeline workers run this much nicer than the station, so that the operator's screen and
#: the capture (same machine, 2 cores) come first; the workers get the rest.
WORKER_NICENESS = 5


def prepare_worker_process() -> None:
    """What every background worker process does first: keep freed memory for reuse
    (:mod:`core.memory`) and run :data:`WORKER_NICENESS` nicer than the station."""
    from core.memory import keep_freed_memory
    keep_freed_memory()
    try:
        os.nice(WORKER_NICENESS)
    except (AttributeError, OSError):          # no os.nice (Windows) or not permitted
        pass


def _init_worker(events, cancel) -> None:
    prepare_worker_process()
    _WORKER["events"] = events
    _WORKER["cancel"] = cancel
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _cancelled(slot: int, index: int) -> bool:
    flags = _WORKER["cancel"]
    return bool(flags[slot * 8 + index] or flags[slot * 8 + 7])


def run_finger(job_id: int, slot: int, inputs: FingerInputs,
               plan: tuple[tuple[str, bool], ...]) -> None:
    """Run the planned stages of one finger in order (worker process).

    ``plan`` lists (key, store) pairs: stages to compute, and whether their result must be sent
    back for storage (False: already stored, computed only because a later stage needs it).
    Messages go to the runner's event queue as ``(job_id, key, kind, payload)``.
    """
    events = _WORKER["events"]
    results: dict[str, Any] = {}
    failed: dict[str, str] = {}
    for index, (key, store) in enumerate(plan):
        module = _module(key)
        requires = tuple(getattr(module, "REQUIRES", ()))
        uses = tuple(u for u in getattr(module, "USES", ()) if u in results)
        missing = [r for r in requires if r not in results]
        if missing:
            why = "; ".join(f"{r}: {failed.get(r, 'not available')}" for r in missing)
            failed[key] = f"needs {', '.join(missing)}"
            events.put((job_id, key, "skipped", f"needs {why}"))
            continue
        if _cancelled(slot, index):
            failed[key] = "cancelled"
            events.put((job_id, key, "cancelled", "cancelled by the operator"))
            continue
        events.put((job_id, key, "running", None))
        start, cpu = time.perf_counter(), time.process_time()

        def progress(fraction: float, message: str = "", _key=key, _index=index) -> None:
            if _cancelled(slot, _index):
                raise StageCancelled("cancelled by the operator")
            events.put((job_id, _key, "progress", (float(fraction), str(message))))

        try:
            result = module.compute(inputs, {r: results[r] for r in requires + uses}, progress)
        except StageCancelled as exc:
            failed[key] = "cancelled"
            events.put((job_id, key, "cancelled", str(exc)))
            continue
        except StageDeclined as exc:
            failed[key] = f"declined: {exc}"
            events.put((job_id, key, "declined", (str(exc), time.perf_counter() - start)))
            continue
        except Exception as exc:  # a failing stage must not stop the others
            failed[key] = f"failed: {exc}"
            events.put((job_id, key, "failed", (f"{type(exc).__name__}: {exc}",
                                                traceback.format_exc(limit=8))))
            continue
        results[key] = result
        timing = (time.perf_counter() - start, time.process_time() - cpu)
        events.put((job_id, key, "computed", (result if store else None, timing)))
    events.put((job_id, None, "end", None))


# --------------------------------------------------------------------------------------------
# The runner (main process)
# --------------------------------------------------------------------------------------------

@dataclass
class _Job:
    job_id: int
    slot: int
    session_uid: str
    folder: Path
    position: int
    plan: tuple[tuple[str, bool], ...] = ()
    future: Future | None = None
    states: dict[str, list] = field(default_factory=dict)   # key -> [state, progress, msg]
    ctx: dict = field(default_factory=dict)
    cancelled: set = field(default_factory=set)
    done: threading.Event = field(default_factory=threading.Event)


class PipelineRunner:
    """Processes captured fingers in worker processes and stores each stage's result.

    Threading: :meth:`submit`, :meth:`cancel`, :meth:`snapshot` and :meth:`subscribe` return at
    once and may be called from any thread; :meth:`wait` and :meth:`close` block. Stages run in
    ``workers`` processes (``ProcessPoolExecutor``, spawn start method: nothing of the caller's
    threads is inherited); their results are stored by the runner's own storage thread, which
    is also the thread :class:`StageEvent` callbacks run on (hand them to the UI with
    ``call_from_thread`` / ``post_message``).

    Parameters
    ----------
    database : db.engine.Database
        Where results go (the session is stored there first, as it stands).
    workers : int, optional
        Worker processes (default: CPU count minus one, at least one).
    stages : sequence, optional
        (key, title, issue) entries (default :data:`STAGE_ORDER`).
    """

    def __init__(self, database, *, workers: int | None = None,
                 stages: Sequence[tuple[str, str, int | None]] = STAGE_ORDER,
                 mp_context: str = "spawn"):
        self.database = database
        self.infos = stage_infos(stages)
        self.keys = tuple(s.key for s in self.infos)
        self.workers = max(1, workers if workers is not None else (os.cpu_count() or 2) - 1)
        self._ctx = mp.get_context(mp_context)
        self._events = self._ctx.Queue()
        self._cancel = self._ctx.Array("b", _CANCEL_SLOTS * 8, lock=False)
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.RLock()
        self._jobs: dict[int, _Job] = {}
        self._order: list[int] = []
        self._next_id = 1
        self._subscribers: list[Callable[[StageEvent], None]] = []
        self._inbox: queue_mod.Queue = queue_mod.Queue()
        self._closed = False
        self._idle = threading.Condition(self._lock)
        self._storage = threading.Thread(target=self._storage_loop, name="pipeline-storage")
        self._reader = threading.Thread(target=self._reader_loop, name="pipeline-events",
                                        daemon=True)
        self._storage.start()
        self._reader.start()

    # -- public ---------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[StageEvent], None]) -> Callable[[], None]:
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def submit(self, folder: str | Path, position: int) -> int:
        """Queue finger ``position`` of the session in ``folder`` (its steps done or skipped).

        The session is (re)stored in the database as it stands, then the stages run; stages
        already stored for this session and finger by an earlier run are not stored again.
        Returns a job id. A finger submitted again (after a retake) is processed again; an
        earlier job of the same finger that has not finished is cancelled.
        """
        with self._lock:
            if self._closed:
                raise StationError("the pipeline runner is closed")
            job_id = self._next_id
            self._next_id += 1
            slot = job_id % _CANCEL_SLOTS
            for i in range(8):
                self._cancel[slot * 8 + i] = 0
            job = _Job(job_id, slot, "", Path(folder), int(position))
            job.states = {s.key: [StageState.QUEUED if s.available else StageState.UNAVAILABLE,
                                  0.0, "" if s.available else s.note] for s in self.infos}
            earlier = [j for j in self._order if self._jobs[j].folder == job.folder
                       and self._jobs[j].position == job.position
                       and not self._jobs[j].done.is_set()]
            self._jobs[job_id] = job
            self._order.append(job_id)
        for j in earlier:   # a retake made them stale: this job computes from the new captures
            self.cancel(j)
        self._inbox.put(("prepare", job_id, None))
        return job_id

    def cancel(self, job_id: int, stage: str | None = None) -> None:
        """Cancel one stage of a job (the stages that need it are then skipped), or the whole
        job. A stage that is running stops at its next progress report; one that is storing
        finishes storing."""
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                raise StationError(f"no pipeline job {job_id}")
            if stage is not None and stage not in job.states:
                raise StationError(f"no stage {stage!r}; the stages are {', '.join(self.keys)}")
            job.cancelled.add(stage or "*")
            self._apply_cancel(job)

    def _apply_cancel(self, job: "_Job") -> None:
        keys = [k for k, _ in job.plan]
        for what in job.cancelled:
            if what == "*":
                self._cancel[job.slot * 8 + 7] = 1
            elif what in keys:
                self._cancel[job.slot * 8 + keys.index(what)] = 1

    def jobs(self, folder: str | Path | None = None) -> list[int]:
        with self._lock:
            return [j for j in self._order
                    if folder is None or self._jobs[j].folder == Path(folder)]

    def snapshot(self) -> RunnerSnapshot:
        with self._lock:
            return RunnerSnapshot(tuple(
                FingerState(self._jobs[j].session_uid, self._jobs[j].position,
                            tuple((k, v[0], v[1], v[2]) for k, v in self._jobs[j].states.items()))
                for j in self._order))

    def job_state(self, job_id: int) -> FingerState:
        with self._lock:
            job = self._jobs[job_id]
            return FingerState(job.session_uid, job.position,
                               tuple((k, v[0], v[1], v[2]) for k, v in job.states.items()))

    def wait(self, job_id: int | None = None, timeout: float | None = None) -> bool:
        """Block until the job (or every job) has finished; False on timeout."""
        end = None if timeout is None else time.monotonic() + timeout
        ids = [job_id] if job_id is not None else self.jobs()
        for j in ids:
            left = None if end is None else max(0.0, end - time.monotonic())
            if not self._jobs[j].done.wait(left):
                return False
        return True

    def close(self, *, cancel: bool = False) -> None:
        """Stop: wait for the jobs (or cancel them), shut the workers, join the threads."""
        if cancel:
            for j in self.jobs():
                if not self._jobs[j].done.is_set():
                    self.cancel(j)
        self.wait()
        with self._lock:
            self._closed = True
        self._inbox.put(("stop", 0, None))
        self._storage.join()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._events.put(None)
        self._reader.join(timeout=5)
        self._events.close()
        self._events.join_thread()

    def __enter__(self) -> "PipelineRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close(cancel=exc[0] is not None)

    # -- internals: state and notifications ----------------------------------------------

    def _set(self, job: _Job, key: str, state: str, progress: float | None = None,
             message: str = "", seconds: float | None = None) -> None:
        with self._lock:
            entry = job.states[key]
            entry[0] = state
            if progress is not None:
                entry[1] = progress
            elif state in StageState.GOOD:
                entry[1] = 1.0
            entry[2] = message
            subscribers = list(self._subscribers)
            done = all(v[0] in StageState.FINAL for v in job.states.values())
        event = StageEvent(job.session_uid, job.position, key, state, entry[1], message, seconds)
        for cb in subscribers:
            try:
                cb(event)
            except Exception:
                log.exception("pipeline subscriber %r failed", cb)
        if done:
            job.done.set()

    def _reader_loop(self) -> None:
        """Move worker messages to the storage thread's inbox (one thread reads the mp queue)."""
        while True:
            try:
                msg = self._events.get()
            except (EOFError, OSError):
                return
            if msg is None:
                return
            self._inbox.put(("worker", msg[0], msg[1:]))

    def _pool_get(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=self._ctx,
                                             initializer=_init_worker,
                                             initargs=(self._events, self._cancel))
        return self._pool

    # -- internals: the storage thread --------------------------------------------------

    def _storage_loop(self) -> None:
        while True:
            kind, job_id, payload = self._inbox.get()
            if kind == "stop":
                return
            job = self._jobs.get(job_id)
            if job is None:
                continue
            try:
                if kind == "prepare":
                    self._prepare(job)
                elif kind == "worker":
                    self._on_worker(job, *payload)
                elif kind == "finished":
                    self._on_finished(job, payload)
            except Exception as exc:
                log.exception("pipeline job %d (finger %d)", job_id, job.position)
                for key, (state, _p, _m) in list(job.states.items()):
                    if state not in StageState.FINAL:
                        self._set(job, key, StageState.FAILED,
                                  message=f"{type(exc).__name__}: {exc}")

    def _prepare(self, job: _Job) -> None:
        """Store the session as it stands, find what is stored already, start the worker."""
        from db.sync import sync_session
        if "*" in job.cancelled:
            for key, v in job.states.items():
                if v[0] == StageState.QUEUED:
                    self._set(job, key, StageState.CANCELLED, message="cancelled by the operator")
            return
        synced = sync_session(self.database, job.folder)
        session = synced.session     # as stored: every capture it lists has its database row
        job.session_uid = session.manifest.session_id
        inputs = FingerInputs.from_session(session, job.position)
        finger_id, captures = _finger_rows(self.database, synced.session_db_id, job.position)
        digest = inputs.digest()
        stored = _stored_stages(self.database, synced.session_db_id, finger_id, digest)
        job.ctx = {"session_db_id": synced.session_db_id, "finger_id": finger_id,
                   "captures": captures, "inputs": digest}
        infos = {s.key: s for s in self.infos}
        needed: set[str] = set()
        plan: list[tuple[str, bool]] = []
        avail = [s.key for s in self.infos if s.available]
        # a stored stage is computed again only when a later stage that must be stored needs it
        for key in reversed(avail):
            must = infos[key].name not in stored
            if must or key in needed:
                plan.append((key, must))
                needed.update(infos[key].requires + infos[key].uses)
        plan.reverse()
        with self._lock:
            job.plan = tuple(plan)
            self._apply_cancel(job)
        for key in avail:
            if infos[key].name in stored:
                self._set(job, key, StageState.STORED, message="stored by an earlier run")
        if not plan:
            job.done.set()
            return
        job.future = self._pool_get().submit(run_finger, job.job_id, job.slot, inputs, job.plan)
        job.future.add_done_callback(
            lambda fut, j=job.job_id: self._inbox.put(("finished", j, fut)))

    def _on_worker(self, job: _Job, key: str | None, kind: str, payload) -> None:
        must_store = dict(job.plan).get(key, False)
        if kind == "end":
            for k, (state, _p, _m) in list(job.states.items()):
                if state not in StageState.FINAL:
                    self._set(job, k, StageState.SKIPPED, message="not run")
            job.done.set()
        elif kind == "running":
            if must_store:
                self._set(job, key, StageState.RUNNING, 0.0)
        elif kind == "progress":
            if must_store:
                fraction, message = payload
                self._set(job, key, StageState.RUNNING, fraction, message)
        elif kind == "computed":
            result, (seconds, cpu) = payload
            if not must_store:
                return
            self._set(job, key, StageState.STORING, 1.0)
            self._store(job, key, result, seconds, cpu)
            self._set(job, key, StageState.DONE, 1.0, seconds=seconds)
        elif kind == "declined":
            reason, seconds = payload
            if must_store:
                self._store_declined(job, key, reason, seconds)
            self._set(job, key, StageState.DECLINED, message=reason, seconds=seconds)
        elif kind == "skipped":
            self._set(job, key, StageState.SKIPPED, message=payload)
        elif kind == "cancelled":
            self._set(job, key, StageState.CANCELLED, message=payload)
        elif kind == "failed":
            message, trace = payload
            log.warning("stage %s of finger %d failed: %s\n%s", key, job.position, message, trace)
            if must_store:
                self._store_failed(job, key, message)
            self._set(job, key, StageState.FAILED, message=message)

    def _on_finished(self, job: _Job, fut: Future) -> None:
        exc = fut.exception()
        if exc is not None:
            if isinstance(exc, BrokenExecutor):
                self._pool = None     # a worker died: the next job gets a new pool
            message = f"the worker process ended: {type(exc).__name__}: {exc}"
            for key, (state, _p, _m) in list(job.states.items()):
                if state not in StageState.FINAL:
                    self._set(job, key, StageState.FAILED, message=message)
        # the worker's last messages may still be on their way (another pipe than the
        # future's): stages of the plan finish when they arrive (see the "end" message)

    # -- storing -------------------------------------------------------------------------

    def _context(self, job: _Job, key: str, run_id: int) -> StoreContext:
        info = next(s for s in self.infos if s.key == key)
        return StoreContext(self.database, info.name, job.session_uid, job.ctx["session_db_id"],
                            job.ctx["finger_id"], job.position, run_id, job.ctx["captures"])

    def _start_run(self, job: _Job, key: str) -> int:
        from core.version import __version__
        from db.importer import start_run
        info = next(s for s in self.infos if s.key == key)
        module = _module(key)
        return start_run(self.database, info.name, __version__, session_uid=job.session_uid,
                         finger_id=job.ctx["finger_id"],
                         parameters={**dict(getattr(module, "PARAMETERS", {})),
                                     "inputs": job.ctx["inputs"]})

    def _store(self, job: _Job, key: str, result, seconds: float, cpu: float) -> None:
        from db.importer import finish_run
        run_id = self._start_run(job, key)
        try:
            _module(key).store(self._context(job, key, run_id), result)
        except Exception as exc:
            finish_run(self.database, run_id, status="failed",
                       error_message=f"storing failed: {exc}", duration_s=seconds)
            raise
        finish_run(self.database, run_id, duration_s=seconds)

    def _store_declined(self, job: _Job, key: str, reason: str, seconds: float) -> None:
        from db.importer import finish_run, record_result
        run_id = self._start_run(job, key)
        info = next(s for s in self.infos if s.key == key)
        record_result(self.database, job.ctx["finger_id"], info.name,
                      session_id=job.ctx["session_db_id"], pipeline_run_id=run_id,
                      reason=reason)
        finish_run(self.database, run_id, duration_s=seconds)

    def _store_failed(self, job: _Job, key: str, message: str) -> None:
        from db.importer import finish_run
        run_id = self._start_run(job, key)
        finish_run(self.database, run_id, status="failed", error_message=message)


def _finger_rows(database, session_db_id: int, position: int) -> tuple[int, dict[str, int]]:
    """(finger id, {session capture id: database capture id}) of a stored session's finger."""
    from sqlalchemy import select

    from db.models import CaptureRecord, Finger
    with database.read_session() as s:
        rows = s.execute(select(CaptureRecord.source_id, CaptureRecord.id,
                                CaptureRecord.finger_id)
                         .join(Finger, Finger.id == CaptureRecord.finger_id)
                         .where(CaptureRecord.session_id == session_db_id,
                                Finger.position == position)).all()
        if rows:
            return rows[0][2], {sid: cid for sid, cid, _f in rows}
        from db.models import EnrollmentSession
        subject = s.scalar(select(EnrollmentSession.subject_id)
                           .where(EnrollmentSession.id == session_db_id))
        finger_id = s.scalar(select(Finger.id).where(Finger.subject_id == subject,
                                                     Finger.position == position))
    if finger_id is None:
        raise StationError(f"finger {position} of the session is not in the database")
    return finger_id, {}


def _stored_stages(database, session_db_id: int, finger_id: int, digest: str) -> set[str]:
    """Stage names with an ok run for this session and finger computed from the same captures
    (``parameters["inputs"] == digest``); runs left 'running' by a crash are closed as failed
    ("interrupted") so that they are not taken for results."""
    from sqlalchemy import select, update

    from db.models import PipelineRun
    with database.session() as s:
        s.execute(update(PipelineRun)
                  .where(PipelineRun.session_id == session_db_id,
                         PipelineRun.finger_id == finger_id, PipelineRun.status == "running")
                  .values(status="failed", error_message="interrupted (the station stopped)"))
        runs = s.execute(select(PipelineRun.stage, PipelineRun.parameters)
                         .where(PipelineRun.session_id == session_db_id,
                                PipelineRun.finger_id == finger_id,
                                PipelineRun.status == "ok")).all()
        return {stage for stage, params in runs if (params or {}).get("inputs") == digest}


def unprocessed_fingers(database, folder: str | Path, *, session: Session | None = None,
                        stages: Sequence[tuple[str, str, int | None]] = STAGE_ORDER
                        ) -> tuple[int, ...]:
    """Positions of the complete fingers of a recorded session (of a finished one: every finger
    with captures) whose processing has not ended:
    some available stage has no finished run (ok, declined or failed) computed from the
    finger's current captures, and was not skipped for a requirement that declined, failed or
    is not available. A station killed while processing leaves such fingers; the start screen
    offers their sessions for resume (:func:`station.capture.unfinished_sessions`).

    A stage the operator cancelled has no run, so its finger stays listed until it runs.
    Reads only (a run left 'running' by a crash counts as not ended).
    """
    from sqlalchemy import select

    from db.models import EnrollmentSession, Finger, PipelineRun, Result
    session = session or read_session(folder, verify=False)
    finished = session.manifest.finished is not None   # then every finger with captures
    complete = [int(f.position) for f in session.fingers
                if all(s.status.value != "pending" for s in f.steps)
                or (finished and any(s.captures for s in f.steps))]
    if not complete:
        return ()
    infos = stage_infos(stages)
    names = {s.key: s.name for s in infos}
    with database.read_session() as s:
        sid = s.scalar(select(EnrollmentSession.id)
                       .where(EnrollmentSession.uid == session.manifest.session_id))
        if sid is None:
            return tuple(complete)
        runs = s.execute(select(Finger.position, PipelineRun.id, PipelineRun.stage,
                                PipelineRun.status, PipelineRun.parameters)
                         .join(Finger, Finger.id == PipelineRun.finger_id)
                         .where(PipelineRun.session_id == sid)).all()
        reasons: dict[int, list[bool]] = {}
        for run_id, reason in s.execute(select(Result.pipeline_run_id, Result.reason)
                                        .where(Result.session_id == sid)):
            reasons.setdefault(run_id, []).append(reason is not None)
    out = []
    for pos in complete:
        digest = FingerInputs.from_session(session, pos).digest()
        ended: set[str] = set()           # stage names with a finished run
        produced: set[str] = set()        # ... of which gave a result (not declined, not failed)
        for p, run_id, stage, status, params in runs:
            if p != pos or status == "running" or (params or {}).get("inputs") != digest:
                continue
            ended.add(stage)
            if status == "ok" and not all(reasons.get(run_id, [False])):
                produced.add(stage)
        for info in infos:
            if not info.available or info.name in ended:
                continue
            needs = [names.get(r, r) for r in info.requires]
            if any(n not in produced and (n in ended or not _info_available(infos, n))
                   for n in needs):
                ended.add(info.name)      # skipped: a requirement gave nothing
                continue
            out.append(pos)
            break
    return tuple(out)


def _info_available(infos: Sequence[StageInfo], name: str) -> bool:
    return any(s.name == name and s.available for s in infos)
