"""``fpstation eval phantom``: realism figures of generated phantoms, measured on their outputs.

Spacing and relief are measured on the scan points, the ridge period on the contact frames'
spectra, and contact figures on the rendered frames; nothing is read back from the generator's
settings except the true minutiae (which are the truth being counted).
"""
from __future__ import annotations

import time

import numpy as np

from station.evaluation import phantom_cases
from core.image import MM_PER_INCH
from core.measure.ridges import block_ridge_periods
from core.measure.surface import median_spacing_mm, relief_peak_to_valley_mm

NAME = "phantom"
HELP = "generate phantom fingers and measure scan sampling, ridge period, relief and contact figures"


def add_arguments(parser) -> None:
    parser.add_argument("--profile", default="full", choices=["full", "small"],
                        help="simulation profile (default full)")
    parser.add_argument("--pressure", type=float, default=1.0,
                        help="contact pressure relative to normal (default 1.0)")


def measure_finger(finger) -> dict:
    """Figures of one simulated finger (see the module docstring)."""
    scans = finger.scans
    contact = finger.contact
    px_area_mm2 = (MM_PER_INCH / contact.ppi) ** 2
    periods = np.concatenate([
        block_ridge_periods(contact.frames[i], contact.masks[i], ppi=contact.ppi)
        for i in contact.sampled])
    return {
        "scan_points": [len(s.cloud) for s in scans],
        "scan_spacing_mm": [median_spacing_mm(s.cloud.points) for s in scans],
        "relief_mm": [relief_peak_to_valley_mm(s.cloud.points) for s in scans],
        "ridge_period_mm": float(np.median(periods)) if len(periods) else float("nan"),
        "contact_minutiae": [int(np.count_nonzero(contact.minutiae_inside[i])) for i in contact.sampled],
        "contact_area_mm2": [float(np.count_nonzero(contact.masks[i]) * px_area_mm2)
                             for i in contact.sampled],
        "contact_frames": len(contact.frames),
        "surface_minutiae": int(len(finger.minutiae.types)),
    }


def run(args, progress) -> dict:
    from core.phantom.simulate import FULL, SMALL, simulate_finger

    profile = FULL if args.profile == "full" else SMALL
    per_finger, seeds, kinds, seconds = [], [], [], []
    for seed, kind in phantom_cases(args, progress):
        start = time.perf_counter()
        finger = simulate_finger(seed, kind, profile, pressure=args.pressure)
        seconds.append(time.perf_counter() - start)
        per_finger.append(measure_finger(finger))
        seeds.append(seed)
        kinds.append(kind.value)

    def flat(key):
        return [v for f in per_finger for v in f[key]]

    periods = [f["ridge_period_mm"] for f in per_finger]
    return {
        "seeds": seeds,
        "kinds": kinds,
        "scan_points": flat("scan_points"),
        "scan_spacing_mm": float(np.median(flat("scan_spacing_mm"))),
        "ridge_period_mm": float(np.median(periods)),
        "ridge_period_mm_per_finger": periods,
        "relief_mm": float(np.median(flat("relief_mm"))),
        "relief_mm_per_scan": flat("relief_mm"),
        "contact_minutiae": flat("contact_minutiae"),
        "contact_area_mm2": flat("contact_area_mm2"),
        "contact_frames": [f["contact_frames"] for f in per_finger],
        "surface_minutiae": [f["surface_minutiae"] for f in per_finger],
        "seconds_simulate_per_finger": seconds,
    }
