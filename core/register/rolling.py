"""The frames of a rolling sequence that a registration uses, and the sequence's registrations.

Contact area per frame from ridge texture; frames chosen uniformly over the part with contact.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.image import FingerImage, ImageModality
from core.register.contact import DEFAULT_PARAMS, ContactParams, register_contact, ridge_area_mm2
from core.register.gallery import GalleryFinger

#: A frame has contact when its area is at least this (mm^2) ...
MIN_AREA_MM2 = 30.0
#: ... and at least this fraction of the sequence's largest.
MIN_AREA_FRACTION = 0.3


@dataclass(frozen=True)
class FrameChoice:
    """The frames chosen from a sequence.

    Attributes
    ----------
    indices : (K,) int64 chosen frames, increasing.
    area_mm2 : (F,) contact area of every frame, mm^2.
    contact : (F,) bool, frames with enough contact.
    """

    indices: np.ndarray
    area_mm2: np.ndarray
    contact: np.ndarray


def contact_area_mm2(frame: np.ndarray, ppi: float = 500.0) -> float:
    """Contact area of one frame, mm^2 (its ridge area, :func:`core.register.contact.ridge_area_mm2`)."""
    return ridge_area_mm2(frame, ppi)


def choose_frames(frames, n: int = 8, ppi: float = 500.0, *, min_area_mm2: float = MIN_AREA_MM2,
                  min_fraction: float = MIN_AREA_FRACTION) -> FrameChoice:
    """``n`` frames uniformly over the part of a sequence with contact.

    Frames whose contact area is below ``max(min_area_mm2, min_fraction * largest)`` have no or
    tiny contact; the chosen frames are ``rint(linspace(first, last, n))`` between the first and
    last frame with contact, each moved to the nearest frame with contact, duplicates dropped.

    Parameters
    ----------
    frames : (F, H, W) uint8 array or sequence of (H, W) frames.

    Returns
    -------
    FrameChoice (no indices when no frame has contact).
    """
    if n < 1:
        raise InputError(f"choose at least one frame, got n={n}")
    areas = np.array([contact_area_mm2(f, ppi) for f in frames], float)   # one call per frame
    if len(areas) == 0:
        raise InputError("the sequence has no frames")
    limit = max(min_area_mm2, min_fraction * float(areas.max()))
    contact = areas >= limit
    if not contact.any():
        return FrameChoice(np.zeros(0, np.int64), areas, contact)
    have = np.flatnonzero(contact)
    want = np.rint(np.linspace(have[0], have[-1], n)).astype(np.int64)
    nearest = have[np.argmin(np.abs(have[None, :] - want[:, None]), axis=1)]
    return FrameChoice(np.unique(nearest), areas, contact)


@dataclass(frozen=True, eq=False)
class SequenceRegistration:
    """A finger's result over a rolling sequence: the chosen frames and their registrations.

    Attributes
    ----------
    choice : FrameChoice.
    registrations : tuple of ContactRegistration, one per chosen frame.
    """

    choice: FrameChoice
    registrations: tuple

    @property
    def scores(self) -> list[tuple[float, float]]:
        """(generic, pose-aware) score per chosen frame (pose-aware NaN where not registered)."""
        return [(r.score_generic, r.score_pose_aware) for r in self.registrations]


def register_sequence(gallery: GalleryFinger, frames, ppi: float = 500.0, n: int = 8, *,
                      params: ContactParams = DEFAULT_PARAMS) -> SequenceRegistration:
    """Choose ``n`` frames of a rolling sequence (:func:`choose_frames`) and register each one
    against the gallery finger (:func:`core.register.contact.register_contact`)."""
    choice = choose_frames(frames, n, ppi)
    regs = tuple(register_contact(gallery, FingerImage(np.asarray(frames[int(i)], np.uint8), ppi=ppi,
                                                       modality=ImageModality.CONTACT), params=params)
                 for i in choice.indices)
    return SequenceRegistration(choice, regs)
