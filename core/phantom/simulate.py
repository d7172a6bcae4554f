"""One call that simulates a whole phantom finger: shape, pattern, surface, scans, photos, contact.

Deterministic by seed; each part draws from its own child generator (SeedSequence.spawn).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from core.errors import InputError
from core.finger import FingerKind
from core.phantom.conditions import ContactConditions, conditions_from_name
from core.phantom.contact import ContactSequence, simulate_rolling
from core.phantom.pattern import RidgePattern, generate_ridge_pattern
from core.phantom.photo import PHOTO_VIEWS, PhotoConditions, SimulatedPhoto, simulate_photo
from core.phantom.scan import DEFAULT_SCAN_CONDITIONS, SCAN_SIDES, ScanConditions, SimulatedScan, simulate_scan
from core.phantom.shape import FingerShape, sample_shape
from core.phantom.surface import FingerSurface, SurfaceMinutiae, print_domain

__all__ = ["SimulationProfile", "FULL", "SMALL", "PhantomFinger", "simulate_finger", "PART_NAMES",
           "phantom_surface", "part_generators"]

#: Order of the child generators spawned from the seed (adding parts appends, never reorders).
PART_NAMES = ("shape", "pattern", "relief", "scan-left", "scan-right", "photo-frontal", "photo-left",
              "photo-right", "contact", "contact-conditions")


@dataclass(frozen=True)
class SimulationProfile:
    """Resolution knobs of the simulation; every profile runs the same code paths.

    Attributes
    ----------
    name : profile name.
    scan_spacing_mm : grid pitch of the scans, mm.
    photo_size : (W, H) of the photos, pixels.
    contact_frames : frames of the rolling sequence.
    contact_size_px : (H, W) of the platen image at 500 ppi.
    contact_coarse_mm : pitch of the splatted surface samples of the contact simulation, mm.
    """

    name: str
    scan_spacing_mm: float
    photo_size: tuple[int, int]
    contact_frames: int
    contact_size_px: tuple[int, int] = (640, 640)
    contact_coarse_mm: float = 0.15


#: Minutia density passed to the pattern generator by default: calibrated (with
#: ``fpstation eval phantom --n 5``) so that a normal-pressure contact frame holds 30-80 true
#: minutiae for every finger kind, thumbs included (the pattern's own 1.0 gives up to ~82 there).
DEFAULT_MINUTIA_DENSITY = 0.85

FULL = SimulationProfile("full", scan_spacing_mm=0.033, photo_size=(1200, 1600), contact_frames=80)
SMALL = SimulationProfile("small", scan_spacing_mm=0.1, photo_size=(480, 640), contact_frames=10,
                          contact_coarse_mm=0.15)


@dataclass(frozen=True, eq=False)
class PhantomFinger:
    """A simulated finger with all its captures and their truth.

    Attributes
    ----------
    seed : the seed.
    kind : FingerKind.
    profile : the SimulationProfile used.
    shape : FingerShape.
    pattern : RidgePattern (skin coordinates u, w).
    surface : FingerSurface (the truth every stage is measured against).
    relief_mm : crest-to-valley relief height, mm.
    minutiae : SurfaceMinutiae, the true 3D minutiae (positions, directions, types, u, w).
    scans : tuple of 2 SimulatedScan, ``"scan-left"`` then ``"scan-right"``.
    photos : tuple of 3 SimulatedPhoto, ``"photo-frontal"``, ``"photo-left"``, ``"photo-right"``.
    contact : ContactSequence (rolling sequence; 8 sampled frames; pressure; ppi = 500).
    timings_s : wall-clock seconds per part (``"pattern"``, ``"scan-left"``, ..., ``"total"``),
        by ``time.perf_counter``.
    cpu_s : CPU seconds of the process per part (``time.process_time``; on a shared machine
        this, not the wall clock, says what one free core would take, if libraries ran one thread).
    """

    seed: int
    kind: FingerKind
    profile: SimulationProfile
    shape: FingerShape
    pattern: RidgePattern
    surface: FingerSurface
    relief_mm: float
    minutiae: SurfaceMinutiae
    scans: tuple
    photos: tuple
    contact: ContactSequence
    timings_s: dict = field(default_factory=dict)
    cpu_s: dict = field(default_factory=dict)

    def scan(self, name: str) -> SimulatedScan:
        """The scan called ``name``."""
        for s in self.scans:
            if s.name == name:
                return s
        raise InputError(f"no scan named {name!r}; have {[s.name for s in self.scans]}")

    def truth_dict(self) -> dict:
        """The truth as JSON-ready data (NaN -> None): shape, relief, pattern class, true 3D
        minutiae, scan poses, photo cameras and minutiae pixels, contact poses and minutiae per
        frame. Per-point scan truth and per-pixel maps stay in memory (they are large)."""
        m = self.minutiae
        c = self.contact
        return {
            "seed": self.seed, "kind": self.kind.value, "profile": self.profile.name,
            "shape": self.shape.to_dict(), "relief_mm": self.relief_mm,
            "pattern_class": getattr(self.pattern.pattern_class, "value", str(self.pattern.pattern_class)),
            "singular_points": [[k, float(u), float(w)] for k, u, w in self.pattern.singular_points],
            "minutiae": {"positions_mm": _json(m.positions), "directions": _json(m.directions),
                         "types": _json(m.types), "u_mm": _json(m.u), "w_mm": _json(m.w),
                         "direction_2d": _json(m.direction_2d)},
            "scans": [{"name": sc.name, "pose": sc.pose.to_dict(), "spacing_mm": sc.spacing_mm,
                       "noise_mm": sc.noise_mm, "points": len(sc.cloud)} for sc in self.scans],
            "photos": [{"name": ph.name, "K": _json(ph.K), "pose": ph.pose.to_dict(), "P": _json(ph.P),
                        "size": [int(ph.rgb.shape[1]), int(ph.rgb.shape[0])],
                        "minutiae_px": _json(ph.minutiae_px), "minutiae_visible": _json(ph.minutiae_visible),
                        "minutiae_direction": _json(ph.minutiae_direction),
                        **({"dist_coeffs": _json(ph.dist_coeffs), "conditions": ph.conditions.to_dict()}
                           if ph.conditions is not None else {})} for ph in self.photos],
            "contact": {"ppi": c.ppi, "pressure": c.pressure, "frames": int(len(c.frames)),
                        "size": [int(c.frames.shape[2]), int(c.frames.shape[1])],
                        "sampled": _json(c.sampled), "roll_deg": _json(c.roll_deg),
                        "pitch_deg": _json(c.pitch_deg), "yaw_deg": _json(c.yaw_deg),
                        "depth_mm": _json(c.depth_mm), "area_mm2": _json(c.area_mm2),
                        "poses": [p.to_dict() for p in c.poses],
                        "first_contact_uw_mm": _json(c.first_contact_uw),
                        "first_contact_px": _json(c.first_contact_px),
                        "minutiae_px": _json(c.minutiae_px), "minutiae_direction": _json(c.minutiae_direction),
                        "minutiae_inside": _json(c.minutiae_inside)},
            "timings_s": dict(self.timings_s),
        }

    def photo(self, name: str) -> SimulatedPhoto:
        """The photo called ``name``."""
        for p in self.photos:
            if p.name == name:
                return p
        raise InputError(f"no photo named {name!r}; have {[p.name for p in self.photos]}")


def part_generators(seed: int) -> dict[str, np.random.Generator]:
    """The independent generator of each part (:data:`PART_NAMES`) for a seed."""
    return dict(zip(PART_NAMES, (np.random.default_rng(s) for s in
                                 np.random.SeedSequence(int(seed)).spawn(len(PART_NAMES)))))


def phantom_surface(seed: int, kind: FingerKind | str = "index", *, weak_relief: bool = False,
                    minutia_density: float = DEFAULT_MINUTIA_DENSITY, shape_model: str = "ellipse",
                    near_circular: bool = False) -> tuple[FingerSurface, dict]:
    """The true surface of ``simulate_finger(seed, kind, ...)`` without simulating any sensor.

    ``shape_model`` is ``"ellipse"`` (elliptic sections, :class:`FingerSurface`) or
    ``"realistic"`` (flatter pad, nail bulge and plate, asymmetry, bent axis, blunt tip:
    :mod:`core.phantom.realistic`); ``near_circular`` draws thickness ratios of 0.96-1.0.

    Returns
    -------
    (FingerSurface, generators) where ``generators`` are the unused per-part generators of the
    remaining parts (``generators["scan-left"]`` etc.), so that e.g.
    ``simulate_scan(surface, generators["scan-left"], name="scan-left", spacing_mm=...)`` gives
    exactly the scan of ``simulate_finger`` at that spacing.
    """
    from core.phantom import realistic

    if shape_model not in realistic.SHAPE_MODELS:
        raise InputError(f"unknown shape model {shape_model!r}; use one of {list(realistic.SHAPE_MODELS)}")
    rngs = part_generators(seed)
    if shape_model == "realistic":
        shape = realistic.sample_realistic_shape(FingerKind(kind), rngs["shape"], near_circular=near_circular)
        u_range, w_range = realistic.realistic_print_domain(shape)
        surface_type = realistic.RealisticFingerSurface
    else:
        shape = sample_shape(FingerKind(kind), rngs["shape"], near_circular=near_circular)
        u_range, w_range = print_domain(shape)
        surface_type = FingerSurface
    pattern = generate_ridge_pattern(rngs["pattern"], u_range_mm=u_range, w_range_mm=w_range,
                                     minutia_density=minutia_density)
    lo, hi = (0.012, 0.018) if weak_relief else (0.03, 0.08)
    relief = float(rngs["relief"].uniform(lo, hi))
    return surface_type(shape, pattern, relief), rngs


def simulate_finger(seed: int, kind: FingerKind | str = "index", profile: SimulationProfile = FULL, *,
                    pressure: float = 1.0, weak_relief: bool = False,
                    minutia_density: float = DEFAULT_MINUTIA_DENSITY,
                    scan_conditions: dict[str, ScanConditions] | None = None,
                    shape_model: str = "ellipse", near_circular: bool = False,
                    contact_conditions: ContactConditions | str | None = None,
                    contact_model: str = "arclength",
                    photo_conditions: PhotoConditions | None = None) -> PhantomFinger:
    """Simulate a phantom finger and all its captures, deterministic by seed.

    Parameters
    ----------
    seed : non-negative int; the same seed (and arguments) gives identical arrays and bytes.
    kind : finger kind.
    profile : :data:`FULL` (scans 0.033 mm, photos 1200 x 1600, 80 frames) or :data:`SMALL`
        (0.1 mm, 480 x 640, 10 frames) or a custom SimulationProfile.
    pressure : relative contact pressure (1.0 normal).
    weak_relief : relief 0.012-0.018 mm instead of 0.03-0.08 mm (shallow ridges).
    minutia_density : passed to the pattern generator (default :data:`DEFAULT_MINUTIA_DENSITY`;
        1.0 is the pattern's natural density).
    scan_conditions : per scan name, the :class:`core.phantom.scan.ScanConditions` of that scan
        (missing names: the normal conditions); e.g. ``core.phantom.scan.HARD_SCAN_CONDITIONS``.
    shape_model : ``"ellipse"`` (default) or ``"realistic"`` (see :func:`phantom_surface`).
    near_circular : near-circular cross-sections (thickness ratio 0.96-1.0).
    contact_conditions : skin and sensor conditions of the contact frames: a ContactConditions,
        a preset name (core.phantom.conditions.PRESETS) or ``"realistic"`` (a mix drawn from the
        seed's "contact-conditions" generator); None: the default frames.
    contact_model : "arclength" (default) or "elastic" (core.phantom.elastic).
    photo_conditions : harder photos (:class:`core.phantom.photo.PhotoConditions`, e.g.
        ``HARD_PHOTOS``); None keeps the default photos.

    Returns
    -------
    PhantomFinger

    Raises
    ------
    InputError
        On a negative or non-integer seed, an unknown kind, bad pressure/density, or a
        ``scan_conditions`` name that is not a scan.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    try:
        kind = FingerKind(kind)
    except ValueError as exc:
        raise InputError(f"unknown finger kind {kind!r}; use one of {[k.value for k in FingerKind]}") from exc
    if not (np.isfinite(pressure) and pressure > 0):
        raise InputError(f"pressure must be a positive number, got {pressure!r}")
    scan_conditions = dict(scan_conditions or {})
    unknown = sorted(set(scan_conditions) - set(SCAN_SIDES))
    if unknown:
        raise InputError(f"scan_conditions names unknown scans {unknown}; the scans are {sorted(SCAN_SIDES)}")
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    clock = _Clock(timings, cpu)
    clock.start("pattern")
    surface, rngs = phantom_surface(seed, kind, weak_relief=weak_relief, minutia_density=minutia_density,
                                    shape_model=shape_model, near_circular=near_circular)
    shape, pattern, relief = surface.shape, surface.pattern, surface.relief_mm
    minutiae = surface.minutiae_3d()

    scans = []
    for name in SCAN_SIDES:
        clock.start(name)
        scans.append(simulate_scan(surface, rngs[name], name=name, spacing_mm=profile.scan_spacing_mm,
                                   conditions=scan_conditions.get(name, DEFAULT_SCAN_CONDITIONS)))
    photos = []
    for name in PHOTO_VIEWS:
        clock.start(name)
        photos.append(simulate_photo(surface, rngs[name], name=name, size=profile.photo_size,
                                     conditions=photo_conditions))
    clock.start("contact")
    cond = contact_conditions
    if isinstance(cond, str):
        cond = conditions_from_name(cond, rngs["contact-conditions"])
    contact = simulate_rolling(surface, rngs["contact"], n_frames=profile.contact_frames, pressure=pressure,
                               size_px=profile.contact_size_px, coarse_spacing_mm=profile.contact_coarse_mm,
                               conditions=cond, contact_model=contact_model)
    clock.stop()
    return PhantomFinger(int(seed), kind, profile, shape, pattern, surface, relief, minutiae,
                         tuple(scans), tuple(photos), contact, timings, cpu)


def _json(arr) -> list:
    """Nested lists of an array with NaN as None (JSON has no NaN)."""
    a = np.asarray(arr)
    if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
        return a.tolist()
    a = a.astype(np.float64)
    return np.where(np.isnan(a), None, a).tolist()


class _Clock:
    """Wall and CPU time per named part, and their totals."""

    def __init__(self, wall: dict, cpu: dict) -> None:
        self.wall, self.cpu = wall, cpu
        self.name: str | None = None
        self.t0 = self.c0 = 0.0
        self.start_wall, self.start_cpu = time.perf_counter(), time.process_time()

    def start(self, name: str) -> None:
        self.stop(total=False)
        self.name, self.t0, self.c0 = name, time.perf_counter(), time.process_time()

    def stop(self, total: bool = True) -> None:
        if self.name is not None:
            self.wall[self.name] = time.perf_counter() - self.t0
            self.cpu[self.name] = time.process_time() - self.c0
            self.name = None
        if total:
            self.wall["total"] = time.perf_counter() - self.start_wall
            self.cpu["total"] = time.process_time() - self.start_cpu
