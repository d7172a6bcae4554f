"""``fpstation eval quality``: are degraded phantom captures marked for retake, and do normal
ones pass? Per modality, with the generator's own degradation options.

Degradations (``core.phantom.simulate`` options): contact sequence at low pressure
(``pressure``), scan of a weak-relief finger (``weak_relief``); a blurred photo and a holed scan
join when the generator offers them (their option names are probed, see ``DEGRADATIONS``).
"""
from __future__ import annotations

import inspect
import time

import cv2
import numpy as np

from station.evaluation import phantom_cases

NAME = "quality"
HELP = ("capture quality verdicts on phantoms: degraded captures (low pressure, weak relief, "
        "blurred photo, holed scan) flagged for retake, normal ones passing")

#: Low contact pressure of the degraded rolls (relative; 1.0 is normal).
LOW_PRESSURE = 0.35


def _low_pressure(params) -> dict | None:
    return {"pressure": LOW_PRESSURE}


def _weak_relief(params) -> dict | None:
    return {"weak_relief": True}


def _holed_scan(params) -> dict | None:
    """Many large holes in both scans (issue 12's scan conditions, once the generator has them)."""
    if "scan_conditions" not in params:
        return None
    from core.phantom.scan import ScanConditions
    holed = ScanConditions(holes=(8, 12), hole_radius_mm=(1.5, 2.5))
    return {"scan_conditions": {"scan-left": holed, "scan-right": holed}}


def _blurred_photo(params) -> dict | None:
    """A defocused phone (issue 15's photo conditions, once the generator has them)."""
    if "photo_conditions" not in params:
        return None
    from core.phantom.photo import PhotoConditions
    return {"photo_conditions": PhotoConditions(defocus_px=(6.0, 8.0))}


#: modality -> (case name, generator options for it or None when the generator has no such
#: option yet, what the option is).
DEGRADATIONS = {
    "contact-frame": [("low-pressure", _low_pressure, f"pressure={LOW_PRESSURE}")],
    "scan-3d": [("weak-relief", _weak_relief, "weak_relief=True"),
                ("holed-scan", _holed_scan, "scan_conditions: 8-12 holes of 1.5-2.5 mm")],
    "photo": [("blurred-photo", _blurred_photo, "photo_conditions: defocus 6-8 px")],
}


def add_arguments(parser) -> None:
    parser.add_argument("--profile", default="small", choices=["full", "small"],
                        help="phantom profile (default small)")
    parser.add_argument("--modality", action="append", choices=list(DEGRADATIONS),
                        help="evaluate only this modality (repeatable; default all)")


def _generator_options() -> set[str]:
    from core.phantom.simulate import simulate_finger
    return set(inspect.signature(simulate_finger).parameters)


def figures_of(finger, modalities=tuple(DEGRADATIONS)) -> dict[str, list]:
    """Quality figures of every capture of a simulated finger, by modality (a roll is one)."""
    from core import quality
    from core.session import sample_indices

    out = {}
    if "scan-3d" in modalities:
        out["scan-3d"] = [quality.scan_quality(s.cloud) for s in finger.scans]
    if "photo" in modalities:
        out["photo"] = [quality.photo_quality(cv2.cvtColor(
            cv2.imdecode(np.frombuffer(p.jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
            for p in finger.photos]
    if "contact-frame" in modalities:
        frames = finger.contact.frames
        out["contact-frame"] = [quality.roll_quality(list(frames), sample_indices(len(frames)),
                                                     nfiq=False)]
    return out


def run(args, progress) -> dict:
    from core import quality
    from core.phantom.simulate import FULL, SMALL, simulate_finger

    profile = FULL if args.profile == "full" else SMALL
    params = _generator_options()
    chosen = [m for m in DEGRADATIONS if m in (getattr(args, "modality", None) or DEGRADATIONS)]
    options = {m: [(name, make(params), what) for name, make, what in DEGRADATIONS[m]]
               for m in chosen}
    normal = {m: [] for m in chosen}
    degraded = {m: {name: [] for name, _o, _w in cases if _o is not None}
                for m, cases in options.items()}
    missing = {m: [f"{name} ({what}: not in the generator yet)"
                   for name, opts, what in cases if opts is None]
               for m, cases in options.items()}
    seeds, kinds = [], []
    start = time.perf_counter()
    for seed, kind in phantom_cases(args, progress):
        seeds.append(seed)
        kinds.append(kind.value)
        # a roll is judged with its finger's scans, as at the booth
        wanted = tuple(chosen) + (("scan-3d",) if "contact-frame" in chosen else ())
        figs = figures_of(simulate_finger(seed, kind, profile), wanted)
        context = {}
        if "contact-frame" in chosen:
            pad = float(np.mean([s["pad_area_mm2"] for s in figs["scan-3d"]]))
            context = {"contact-frame": {"scan_pad_area_mm2": pad}}
        for m in chosen:
            normal[m] += [quality.judge(m, f, kind=kind, **context.get(m, {})).passed
                          for f in figs[m]]
        for m, cases in options.items():
            for name, opts, _what in cases:
                if opts is None:
                    continue
                bad = figures_of(simulate_finger(seed, kind, profile, **opts), (m,))
                degraded[m][name] += [not quality.judge(m, f, kind=kind,
                                                        **context.get(m, {})).passed
                                      for f in bad[m]]
    by_modality = {}
    for m in chosen:
        flags = [v for name in degraded[m] for v in degraded[m][name]]
        by_modality[m] = {
            "cases": len(normal[m]) + len(flags),
            "normal_cases": len(normal[m]),
            "degraded_cases": len(flags),
            "normal_passed_fraction": float(np.mean(normal[m])) if normal[m] else None,
            "degraded_flagged_fraction": float(np.mean(flags)) if flags else None,
            "degraded_flagged_by_case": {name: float(np.mean(v)) if v else None
                                         for name, v in degraded[m].items()},
            "not_available": missing[m],
        }
    return {"seeds": seeds, "kinds": kinds, "profile": profile.name,
            "degradations": {m: {name: what for name, _o, what in cases}
                             for m, cases in options.items()},
            "by_modality": by_modality,
            "seconds": time.perf_counter() - start}
