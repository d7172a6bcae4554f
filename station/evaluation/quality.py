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

#: modality -> list of (case name, simulate_finger option, value); an option the generator does
#: not have yet is reported as not available.
DEGRADATIONS = {
    "contact-frame": [("low-pressure", "pressure", LOW_PRESSURE)],
    "scan-3d": [("weak-relief", "weak_relief", True), ("holed-scan", "scan_holes", True)],
    "photo": [("blurred-photo", "photo_blur", True)],
}


def add_arguments(parser) -> None:
    parser.add_argument("--profile", default="small", choices=["full", "small"],
                        help="phantom profile (default small)")


def _generator_options() -> set[str]:
    from core.phantom.simulate import simulate_finger
    return set(inspect.signature(simulate_finger).parameters)


def figures_of(finger) -> dict[str, list]:
    """Quality figures of every capture of a simulated finger, by modality (a roll is one)."""
    from core import quality
    from core.session import sample_indices

    frames = finger.contact.frames
    out = {"scan-3d": [quality.scan_quality(s.cloud) for s in finger.scans],
           "photo": [quality.photo_quality(cv2.cvtColor(
               cv2.imdecode(np.frombuffer(p.jpeg, np.uint8), cv2.IMREAD_COLOR),
               cv2.COLOR_BGR2RGB)) for p in finger.photos],
           "contact-frame": [quality.roll_quality(list(frames), sample_indices(len(frames)),
                                                  nfiq=False)]}
    return out


def run(args, progress) -> dict:
    from core import quality
    from core.phantom.simulate import FULL, SMALL, simulate_finger

    profile = FULL if args.profile == "full" else SMALL
    options = _generator_options()
    normal = {m: [] for m in DEGRADATIONS}
    degraded = {m: {name: [] for name, _opt, _v in cases} for m, cases in DEGRADATIONS.items()}
    missing = {m: [f"{name} (option {opt!r} not in the generator yet)"
                   for name, opt, _v in cases if opt not in options]
               for m, cases in DEGRADATIONS.items()}
    seeds, kinds = [], []
    start = time.perf_counter()
    for seed, kind in phantom_cases(args, progress):
        seeds.append(seed)
        kinds.append(kind.value)
        figs = figures_of(simulate_finger(seed, kind, profile))
        for m in DEGRADATIONS:
            normal[m] += [quality.judge(m, f, kind=kind).passed for f in figs[m]]
        for m, cases in DEGRADATIONS.items():
            for name, opt, value in cases:
                if opt not in options:
                    continue
                bad = figures_of(simulate_finger(seed, kind, profile, **{opt: value}))
                degraded[m][name] += [not quality.judge(m, f, kind=kind).passed
                                      for f in bad[m]]
    by_modality = {}
    for m in DEGRADATIONS:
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
            "low_pressure": LOW_PRESSURE, "by_modality": by_modality,
            "seconds": time.perf_counter() - start}
