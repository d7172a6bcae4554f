"""The capture protocol as a pure state machine: fingers in ISO order, six steps each, retakes,
skips with a reason, going back, and resume from a recorded session's manifest.

No device, file, thread or screen here. The capture controller (``station.capture``) records each
capture with ``core.session.SessionWriter`` (through the recording tap) and only then tells the
protocol, so a step the protocol has left is a step on disk (docs/station.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

from core.capture import CaptureModality
from core.finger import FingerPosition
from core.session_manifest import (SAMPLED_FRAME_COUNT, STEP_NAMES,
                                   SessionCapture, SessionManifest, StepStatus, current_captures,
                                   protocol_step)
from station.errors import StationError

__all__ = ["ISO_ORDER", "STEP_NAMES", "CaptureRequest", "Instruction", "Protocol",
           "ProtocolError", "ProtocolSnapshot", "StepKey", "StepView", "instruction_for"]

#: Every finger in ISO/IEC 19794 finger-position order (1 right thumb ... 10 left little).
ISO_ORDER: tuple[FingerPosition, ...] = tuple(FingerPosition(p) for p in range(1, 11))


class ProtocolError(StationError):
    """A protocol operation that does not fit the state (the message says what is expected)."""


@dataclass(frozen=True)
class StepKey:
    """One step of one finger: ISO finger position (1..10) and step name."""

    position: int
    step: str

    def __str__(self) -> str:
        return f"{FingerPosition(self.position).label} {self.step}"


@dataclass(frozen=True)
class Instruction:
    """What the operator does and what the subject is told, for one step."""

    operator: str
    subject: str


_VIEWS = {
    "scan-left": ("from the left side view", "turn it a little to the right"),
    "scan-right": ("from the right side view", "turn it a little to the left"),
    "photo-frontal": ("frontal, pad facing the phone", "hold the pad flat toward the phone"),
    "photo-left": ("tilted left", "tilt the finger a little to the left"),
    "photo-right": ("tilted right", "tilt the finger a little to the right"),
}


def instruction_for(position: int, step: str, *, retake: bool = False) -> Instruction:
    """The instruction texts of a step (operator and subject), in plain English."""
    finger = FingerPosition(position).label.replace("-", " ")
    again = " again" if retake else ""
    proto = protocol_step(step)
    if proto.modality == CaptureModality.SCAN_3D:
        view, pose = _VIEWS[step]
        return Instruction(
            f"3D scan of the {finger} {view}{again}: check the finger lies in the light field, "
            "then press the pedal.",
            f"Rest your {finger} finger in the scanner cradle, {pose}, and keep still.")
    if proto.modality == CaptureModality.PHOTO:
        view, pose = _VIEWS[step]
        return Instruction(
            f"Phone photo of the {finger}, {view}{again}: the subject's phone uploads it "
            "(the page's URL is shown); the station waits for the upload.",
            f"Hold your {finger} finger about 10 cm from the phone, {pose}, and take the photo.")
    return Instruction(
        f"Rolling sequence of the {finger} on the contact sensor{again}: guide the finger from "
        "nail edge to nail edge (about 30 s), press the pedal to start.",
        f"Place your {finger} finger on the glass on its side and roll it slowly to the other "
        "side, pressing gently.")


@dataclass(frozen=True)
class CaptureRequest:
    """What to capture now: the step, whether it replaces a capture, and the instruction.

    ``retake_of`` is the id of the capture in use that the new capture replaces (for a rolling
    sequence: any frame of the roll in use; the recording tap replaces the roll frame by frame);
    None for a first capture. ``attempt`` counts the step's captures (rolls) including this one.
    """

    position: int
    step: str
    modality: CaptureModality
    retake_of: str | None
    attempt: int
    instruction: Instruction

    @property
    def key(self) -> StepKey:
        return StepKey(self.position, self.step)

    @property
    def is_retake(self) -> bool:
        return self.retake_of is not None


@dataclass(frozen=True)
class StepView:
    """Where one step stands (for screens and summaries).

    ``captures`` are the ids in use (a roll: its frames in use, by frame index order);
    ``attempts`` counts captures made (a roll: rolls made); ``reason`` is the skip reason.
    """

    position: int
    step: str
    modality: CaptureModality
    status: StepStatus
    captures: tuple[str, ...] = ()
    attempts: int = 0
    reason: str | None = None

    @property
    def key(self) -> StepKey:
        return StepKey(self.position, self.step)

    @property
    def finished(self) -> bool:
        """Done or skipped: nothing more is expected of this step."""
        return self.status != StepStatus.PENDING


@dataclass(frozen=True)
class ProtocolSnapshot:
    """The whole protocol at one moment (immutable; safe to hand to another thread)."""

    subject: str
    fingers: tuple[int, ...]
    steps: tuple[StepView, ...]
    cursor: StepKey | None
    request: CaptureRequest | None
    last: StepKey | None

    @property
    def complete(self) -> bool:
        return all(s.finished for s in self.steps)

    @property
    def done(self) -> int:
        return sum(s.status == StepStatus.DONE for s in self.steps)

    @property
    def skipped(self) -> int:
        return sum(s.status == StepStatus.SKIPPED for s in self.steps)

    @property
    def total(self) -> int:
        return len(self.steps)

    def step(self, position: int, step: str) -> StepView:
        for s in self.steps:
            if s.position == int(position) and s.step == step:
                return s
        raise ProtocolError(f"finger {position} step {step!r} is not in this protocol")

    def finger_steps(self, position: int) -> tuple[StepView, ...]:
        return tuple(s for s in self.steps if s.position == int(position))

    def finger_complete(self, position: int) -> bool:
        return all(s.finished for s in self.finger_steps(position))


class _Step:
    """Mutable state of one step inside :class:`Protocol`."""

    __slots__ = ("status", "captures", "attempts", "reason")

    def __init__(self) -> None:
        self.status = StepStatus.PENDING
        self.captures: list[SessionCapture] = []   # every capture, retakes included
        self.attempts = 0
        self.reason: str | None = None

    def in_use(self) -> list[SessionCapture]:
        return current_captures(self.captures)


class Protocol:
    """The per-subject capture protocol (DESIGN.md "The capture protocol").

    For each chosen finger, in ISO finger-position order: ``scan-left``, ``scan-right``,
    ``photo-frontal``, ``photo-left``, ``photo-right``, ``contact-roll`` (a rolling sequence
    with eight sampled frames). A *cursor* names the step to capture next; :meth:`request` says
    what to capture there (a retake when the step already has a capture in use).

    Facts (call them after the session writer recorded what they describe):
    :meth:`acknowledge` (captures written), :meth:`skip` (step marked skipped with its reason).
    Navigation (changes nothing recorded): :meth:`back`, :meth:`forward`, :meth:`go_to`,
    :meth:`retake` (the cursor to the last acknowledged step, or a given one).

    Not thread-safe: one thread (the capture controller's) owns it; others read
    :meth:`snapshot`, which is immutable.

    Parameters
    ----------
    subject : str
        The subject's pseudonym (shown, never a name).
    fingers : iterable of int, optional
        ISO positions to capture (default all ten); taken in ISO order whatever the order given.
    """

    def __init__(self, subject: str, fingers: Iterable[int] | None = None):
        if not isinstance(subject, str) or not subject.strip():
            raise ProtocolError("the subject needs a pseudonym (a non-empty string)")
        self.subject = subject
        chosen = list(ISO_ORDER) if fingers is None else list(fingers)
        positions = []
        for p in chosen:
            if isinstance(p, bool) or not isinstance(p, int) or not 1 <= int(p) <= 10:
                raise ProtocolError(f"finger position {p!r} is not an ISO position 1..10")
            positions.append(int(p))
        if not positions:
            raise ProtocolError("choose at least one finger")
        if len(set(positions)) != len(positions):
            raise ProtocolError(f"finger positions {positions} repeat a finger")
        self.fingers: tuple[int, ...] = tuple(sorted(positions))
        self._order = tuple(StepKey(p, s) for p in self.fingers for s in STEP_NAMES)
        self._index = {k: i for i, k in enumerate(self._order)}
        self._steps = {k: _Step() for k in self._order}
        self._cursor: StepKey | None = self._order[0]
        self._last: StepKey | None = None

    # -- resume ----------------------------------------------------------------------------

    @classmethod
    def from_manifest(cls, manifest: SessionManifest,
                      fingers: Iterable[int] | None = None) -> "Protocol":
        """The protocol of a recorded (possibly interrupted) session, to resume it.

        The fingers are those the manifest declares (or ``fingers``, which must include them);
        every step takes its recorded status, captures and skip reason; the cursor goes to the
        first step not done or skipped (a roll cut short by a crash is pending with its frames,
        so the next roll replaces them); the last acknowledged step is the one of the latest
        capture.
        """
        recorded = [int(f.position) for f in manifest.fingers]
        chosen = sorted(set(recorded) | set(int(p) for p in (fingers or ())))
        protocol = cls(manifest.subject_pseudonym, chosen or None)
        latest = None
        for finger in manifest.fingers:
            for record in finger.steps:
                key = StepKey(int(finger.position), record.name)
                state = protocol._steps[key]
                state.status = record.status
                state.captures = list(record.captures)
                state.reason = record.reason
                state.attempts = _attempts(record.name, record.captures)
                for cap in record.captures:
                    if latest is None or cap.timestamp >= latest[0]:
                        latest = (cap.timestamp, key)
        protocol._last = latest[1] if latest else None
        protocol._cursor = protocol._first_open()
        return protocol

    # -- queries ---------------------------------------------------------------------------

    @property
    def cursor(self) -> StepKey | None:
        """The step to capture next (None when every step is done or skipped)."""
        return self._cursor

    @property
    def last_acknowledged(self) -> StepKey | None:
        return self._last

    @property
    def complete(self) -> bool:
        return all(s.status != StepStatus.PENDING for s in self._steps.values())

    @property
    def steps(self) -> tuple[StepKey, ...]:
        return self._order

    def status(self, position: int, step: str) -> StepStatus:
        return self._state(StepKey(int(position), step)).status

    def captures_in_use(self, position: int, step: str) -> list[SessionCapture]:
        return self._state(StepKey(int(position), step)).in_use()

    def finger_complete(self, position: int) -> bool:
        return all(self._steps[StepKey(int(position), s)].status != StepStatus.PENDING
                   for s in STEP_NAMES)

    def request(self) -> CaptureRequest | None:
        """What to capture at the cursor, or None when the protocol is complete."""
        key = self._cursor
        if key is None:
            return None
        state = self._steps[key]
        in_use = state.in_use()
        proto = protocol_step(key.step)
        retake_of = None
        if in_use:
            retake_of = in_use[0].id if not proto.multi else \
                min(in_use, key=lambda c: (c.frame_index is None, c.frame_index or 0)).id
        return CaptureRequest(key.position, key.step, proto.modality, retake_of,
                              state.attempts + 1,
                              instruction_for(key.position, key.step,
                                              retake=retake_of is not None))

    def snapshot(self) -> ProtocolSnapshot:
        views = []
        for key in self._order:
            st = self._steps[key]
            in_use = st.in_use()
            if protocol_step(key.step).multi:
                in_use = sorted(in_use, key=lambda c: (c.frame_index is None, c.frame_index or 0))
            views.append(StepView(key.position, key.step, protocol_step(key.step).modality,
                                  st.status, tuple(c.id for c in in_use), st.attempts, st.reason))
        return ProtocolSnapshot(self.subject, self.fingers, tuple(views), self._cursor,
                                self.request(), self._last)

    # -- facts -----------------------------------------------------------------------------

    def acknowledge(self, captures: SessionCapture | Sequence[SessionCapture]) -> StepKey | None:
        """Take the captures the session writer acknowledged for the cursor's step.

        A scan or photo is one capture; a rolling sequence is all its frames (those with
        ``sampled`` set must make eight in use for the step to be done; a roll with fewer
        leaves the step pending and the next request replaces it). A capture at a step that
        has one in use must be its retake (``retake_of``). The cursor then moves to the next
        step not done or skipped (wrapping to earlier ones); that step is returned (None: the
        protocol is complete).

        Raises
        ------
        ProtocolError
            No cursor, captures of another finger or step, or a retake chain that does not fit
            (the captures are then not taken: the caller recorded something the protocol did
            not ask for).
        """
        caps = [captures] if isinstance(captures, SessionCapture) else list(captures)
        key = self._cursor
        if key is None:
            raise ProtocolError("the protocol is complete; nothing to acknowledge")
        if not caps:
            raise ProtocolError(f"{key}: no capture to acknowledge")
        for c in caps:
            if not isinstance(c, SessionCapture):
                raise ProtocolError(f"{key}: acknowledge takes the SessionCapture the writer "
                                    f"returned, not {type(c).__name__}")
            if int(c.position) != key.position or c.step != key.step:
                raise ProtocolError(f"capture {c.id!r} is for finger {int(c.position)} "
                                    f"{c.step!r}, but the protocol is at {key}")
        state = self._steps[key]
        known = {c.id for c in state.captures}
        dup = [c.id for c in caps if c.id in known]
        if dup:
            raise ProtocolError(f"{key}: capture {dup[0]!r} was already acknowledged")
        in_use = {c.id for c in state.in_use()}
        proto = protocol_step(key.step)
        if not proto.multi:
            if len(caps) != 1:
                raise ProtocolError(f"{key}: one capture per acknowledgement, got {len(caps)}")
            expected = next(iter(in_use), None)
            if caps[0].retake_of != expected:
                raise ProtocolError(
                    f"{key}: capture {caps[0].id!r} has retake_of {caps[0].retake_of!r}; the step "
                    f"expects {'a retake of ' + repr(expected) if expected else 'a first capture'}")
        else:
            for c in caps:
                if c.retake_of is not None and c.retake_of not in in_use:
                    raise ProtocolError(f"{key}: frame {c.id!r} replaces {c.retake_of!r}, which is "
                                        "not a frame in use")
        state.captures.extend(caps)
        state.attempts += 1
        state.reason = None
        if proto.multi:
            sampled = sum(c.sampled_count for c in state.in_use())
            state.status = StepStatus.DONE if sampled == SAMPLED_FRAME_COUNT \
                else StepStatus.PENDING
        else:
            state.status = StepStatus.DONE
        self._last = key
        if state.status == StepStatus.DONE:
            self._cursor = self._next_open(key)
        return self._cursor

    def skip(self, reason: str) -> StepKey | None:
        """Skip the cursor's step with a reason (after the writer marked it skipped).

        A done step cannot be skipped (retake it instead). Returns the new cursor.
        """
        key = self._cursor
        if key is None:
            raise ProtocolError("the protocol is complete; nothing to skip")
        if not isinstance(reason, str) or not reason.strip():
            raise ProtocolError(f"{key}: say why the step is skipped (a non-empty reason)")
        state = self._steps[key]
        if state.status == StepStatus.DONE:
            raise ProtocolError(f"{key} is done; retake it instead of skipping it")
        state.status = StepStatus.SKIPPED
        state.reason = reason.strip()
        self._cursor = self._next_open(key)
        return self._cursor

    # -- navigation ------------------------------------------------------------------------

    def back(self) -> StepKey:
        """Move the cursor to the previous step (any status; capturing there retakes it)."""
        if self._cursor is None:
            self._cursor = self._order[-1]
        else:
            i = self._index[self._cursor]
            if i == 0:
                raise ProtocolError("already at the first step")
            self._cursor = self._order[i - 1]
        return self._cursor

    def forward(self) -> StepKey | None:
        """Move the cursor to the next step in order, whatever its status (None past the end)."""
        if self._cursor is None:
            raise ProtocolError("already past the last step")
        i = self._index[self._cursor]
        self._cursor = self._order[i + 1] if i + 1 < len(self._order) else None
        if self._cursor is None and not self.complete:
            self._cursor = self._first_open()
        return self._cursor

    def go_to(self, position: int, step: str) -> StepKey:
        """Move the cursor to any step of the protocol."""
        key = StepKey(int(position), step)
        self._state(key)
        self._cursor = key
        return key

    def retake(self, position: int | None = None, step: str | None = None) -> CaptureRequest:
        """Move the cursor to a step with a capture in use (default: the last acknowledged one)
        and return the retake request."""
        if position is None:
            if self._last is None:
                raise ProtocolError("nothing was captured yet; there is nothing to retake")
            key = self._last
        else:
            key = StepKey(int(position), step or "")
            self._state(key)
        if not self._steps[key].in_use():
            raise ProtocolError(f"{key} has no capture to retake")
        self._cursor = key
        request = self.request()
        assert request is not None and request.retake_of is not None
        return request

    # -- internals -------------------------------------------------------------------------

    def _state(self, key: StepKey) -> _Step:
        try:
            return self._steps[key]
        except KeyError:
            raise ProtocolError(f"finger {key.position} step {key.step!r} is not in this "
                                f"protocol (fingers {list(self.fingers)}, steps "
                                f"{', '.join(STEP_NAMES)})") from None

    def _first_open(self) -> StepKey | None:
        return next((k for k in self._order if self._steps[k].status == StepStatus.PENDING),
                    None)

    def _next_open(self, after: StepKey) -> StepKey | None:
        i = self._index[after]
        for k in self._order[i + 1:] + self._order[:i + 1]:
            if self._steps[k].status == StepStatus.PENDING:
                return k
        return None


def _attempts(step: str, captures: Sequence[SessionCapture]) -> int:
    """Captures made for a step; for a roll, rolls made: 1 + the longest retake chain among
    its frames in use (each roll retake replaces every frame once)."""
    if not captures:
        return 0
    if not protocol_step(step).multi:
        return len(captures)
    by_id = {c.id: c for c in captures}
    deepest = 0
    for c in current_captures(captures):
        depth, link = 0, c.retake_of
        while link is not None and link in by_id:
            depth, link = depth + 1, by_id[link].retake_of
        deepest = max(deepest, depth)
    return 1 + deepest
