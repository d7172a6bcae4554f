"""Write a simulated phantom finger as a recorded session folder with its ground truth.

The session is exactly what the device recorder writes (docs/formats/session.md) plus truth/.
"""
from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from core.capture import DeviceIdentity
from core.finger import FingerKind, FingerPosition
from core.io.image_io import encode_image
from core.io.pointcloud_io import ply_bytes
from core.npzfile import npz_bytes
from core.session import SessionWriter
from core.version import __version__

#: Synthetic clock origin: phantom sessions carry no wall-clock time, so they are byte-identical.
PHANTOM_EPOCH = datetime(2026, 1, 1, 9, 0, 0, tzinfo=timezone.utc)
#: Seconds after the session start at which each protocol step is "captured".
STEP_OFFSETS_S = {"scan-left": 10.0, "scan-right": 25.0, "photo-frontal": 40.0,
                  "photo-left": 45.0, "photo-right": 50.0, "contact-roll": 60.0}
ROLL_DURATION_S = 30.0

SCANNER = DeviceIdentity("scanner-3d", "phantom structured-light scanner", "PHANTOM-SL-1", "sim")
PHONE = DeviceIdentity("phone-camera", "phantom smartphone camera", "PHANTOM-CAM-1", "sim")
SENSOR = DeviceIdentity("contact-sensor", "phantom FTIR sensor", "PHANTOM-FTIR-1", "sim")

# Paths inside truth/ (SessionWriter.add_truth_file prefixes "truth/").
TRUTH_JSON = "truth.json"
TRUTH_PATTERN = "pattern.npz"
TRUTH_CONTACT_MAPS = "contact-maps.npz"
TRUTH_SCANS = "scan-points.npz"


#: Truth arrays are stored quantised (int16/uint8) to keep sessions small; docs/phantom.md.
UW_STEP_MM = 0.002          # u, w maps and per-point u, w: int16 units of 2 micrometres
RELIEF_STEP_MM = 0.0001     # per-point relief: int16 units of 0.1 micrometre
MISSING_INT16 = -32768      # "no value" (outside the contact region)


def quantise(values: np.ndarray, step: float) -> np.ndarray:
    """Float array to int16 multiples of ``step``; NaN becomes :data:`MISSING_INT16`."""
    v = np.asarray(values, dtype=np.float64)
    q = np.rint(np.where(np.isfinite(v), v, 0.0) / step)
    if np.any(np.abs(q[np.isfinite(v)]) > 32767):
        raise ValueError(f"values exceed the int16 range at step {step}")
    return np.where(np.isfinite(v), q, MISSING_INT16).astype(np.int16)


def dequantise(values: np.ndarray, step: float) -> np.ndarray:
    """Inverse of :func:`quantise`: float64 with NaN where the value was missing."""
    v = np.asarray(values)
    return np.where(v == MISSING_INT16, np.nan, v.astype(np.float64) * step)


def load_contact_map(npz, frame_index: int) -> np.ndarray:
    """The (H, W, 2) per-pixel skin coordinates (u, w) in mm of a sampled contact frame.

    ``npz`` is the loaded ``truth/contact-maps.npz``; pixels outside the contact region are NaN.
    """
    key = f"frame{frame_index:03d}"
    h, w = (int(v) for v in npz[f"{key}_shape"])
    r0, c0 = (int(v) for v in npz[f"{key}_origin"])
    out = np.full((h, w, 2), np.nan)
    u, w_ = npz[f"{key}_u"], npz[f"{key}_w"]
    out[r0:r0 + u.shape[0], c0:c0 + u.shape[1], 0] = dequantise(u, UW_STEP_MM)
    out[r0:r0 + u.shape[0], c0:c0 + u.shape[1], 1] = dequantise(w_, UW_STEP_MM)
    return out


def _r(values, digits: int = 6):
    """Round floats (scalars or arrays) for compact, stable JSON."""
    return np.round(np.asarray(values, dtype=np.float64), digits).tolist()


#: Decimals of every float the phantom writes to JSON. Another CPU model (other SIMD paths in
#: numpy's transcendental functions) may change a float's last digit; nine decimals (1e-9 mm,
#: 1e-9 degree) lie far above that and far below anything the truth is used for.
JSON_DECIMALS = 9


def round_floats(obj, decimals: int = JSON_DECIMALS):
    """``obj`` (JSON-ready dicts, lists, numbers) with every float rounded to ``decimals``."""
    if isinstance(obj, float):
        return round(obj, decimals)
    if isinstance(obj, dict):
        return {k: round_floats(v, decimals) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [round_floats(v, decimals) for v in obj]
    return obj


def _devices(url_prefix: str) -> dict:
    return {d.kind: DeviceIdentity(d.kind, d.model, d.serial, d.firmware, f"{url_prefix}{d.kind}")
            for d in (SCANNER, PHONE, SENSOR)}


def truth_document(finger, profile_name: str) -> dict:
    """The JSON ground truth of a phantom: shape, pattern, minutiae, poses, cameras, frames."""
    m = finger.minutiae
    contact = finger.contact
    shape = finger.shape
    return {
        "generator": {"name": "fpstation phantom", "version": __version__, "seed": finger.seed,
                      "profile": profile_name},
        "finger": {"kind": FingerKind(finger.kind).value,
                   "shape": {"width_mm": shape.width_mm, "thickness_ratio": shape.thickness_ratio,
                             "length_mm": shape.length_mm, "taper": shape.taper,
                             "cap_mm": shape.cap_mm},
                   "relief_mm": float(finger.relief_mm)},
        "pattern": {"class": finger.pattern.pattern_class.value,
                    "pixel_mm": finger.pattern.pixel_mm,
                    "origin_mm": list(finger.pattern.origin_mm),
                    "singular_points": [{"kind": k, "u_mm": float(u), "w_mm": float(w)}
                                        for k, u, w in finger.pattern.singular_points],
                    "file": f"truth/{TRUTH_PATTERN}"},
        "minutiae": {"frame": "finger (docs/pose.md)",
                     "position_mm": _r(m.positions), "direction": _r(m.directions),
                     "type": np.asarray(m.types).astype(int).tolist(),
                     "u_mm": _r(m.u), "w_mm": _r(m.w)},
        "scans": [{"step": s.name, "pose_finger_to_scanner": s.pose.to_dict(),
                   "points": len(s.cloud), "spacing_mm": float(s.spacing_mm),
                   "noise_mm": float(s.noise_mm)} for s in finger.scans],
        "photos": [{"step": p.name, "K": _r(p.K), "pose_finger_to_camera": p.pose.to_dict(),
                    "P": _r(p.P, 9), "image_size": [int(p.rgb.shape[1]), int(p.rgb.shape[0])],
                    "minutiae_px": _r(p.minutiae_px, 3),
                    "minutiae_visible": np.asarray(p.minutiae_visible).astype(bool).tolist(),
                    **({"dist_coeffs": _r(p.dist_coeffs, 9), "conditions": p.conditions.to_dict()}
                       if p.conditions is not None else {})}
                   for p in finger.photos],
        "contact": {"ppi": float(contact.ppi), "pressure": float(contact.pressure),
                    "sampled": [int(i) for i in contact.sampled],
                    "maps_file": f"truth/{TRUTH_CONTACT_MAPS}",
                    "frames": [{"index": i, "pose_finger_to_platen": pose.to_dict(),
                                "contact_area_mm2": float(contact.area_mm2[i]),
                                "minutiae_px": _r(contact.minutiae_px[i], 3),
                                "minutiae_inside": np.asarray(contact.minutiae_inside[i]).astype(bool).tolist()}
                               for i, pose in enumerate(contact.poses)]},
    }


def record_phantom(finger, folder: str | Path, *, profile_name: str = "full",
                   hand: str = "right") -> Path:
    """Write ``finger`` (a :class:`core.phantom.simulate.PhantomFinger`) as a session folder.

    Layout and manifest follow docs/formats/session.md; ground truth goes to ``truth/``
    (docs/phantom.md lists its files). The output depends only on the finger, so the same seed
    gives byte-identical files.

    Returns
    -------
    Path of the session folder.
    """
    folder = Path(folder)
    position = FingerPosition.for_kind(finger.kind, hand)
    started = PHANTOM_EPOCH + timedelta(days=int(finger.seed) % 3650)
    devices = _devices("phantom://")
    contact = finger.contact
    n_frames = len(contact.frames)
    sampled = {int(i) for i in contact.sampled}
    # the synthetic clock stands one second after the last capture (the end of the roll)
    finished = started + timedelta(seconds=STEP_OFFSETS_S["contact-roll"] + ROLL_DURATION_S + 1.0)
    with SessionWriter(folder, session_id=f"phantom-{finger.seed}-{FingerKind(finger.kind).value}",
                       station_id="phantom-generator", software_version=__version__,
                       operator="phantom generator", subject_pseudonym=f"PH{finger.seed:06d}",
                       started=started, clock=lambda: finished, fingers=[position]) as writer:
        for scan in finger.scans:
            writer.add_capture(position, scan.name, ply_bytes(scan.cloud), device=devices["scanner-3d"],
                               timestamp=started + timedelta(seconds=STEP_OFFSETS_S[scan.name]),
                               quality=round_floats({"points": float(len(scan.cloud)),
                                                     "spacing_mm": float(scan.spacing_mm)}))
        for photo in finger.photos:
            writer.add_capture(position, photo.name, photo.jpeg, device=devices["phone-camera"],
                               timestamp=started + timedelta(seconds=STEP_OFFSETS_S[photo.name]),
                               quality={"width_px": float(photo.rgb.shape[1]),
                                        "height_px": float(photo.rgb.shape[0])})
        t0 = started + timedelta(seconds=STEP_OFFSETS_S["contact-roll"])
        # PNG encoding releases the GIL: encode the frames on every core, write them in order
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
            pngs = list(pool.map(lambda f: encode_image(f, "png", ppi=contact.ppi), contact.frames))
        with writer.batch():
            for i, png in enumerate(pngs):
                writer.add_capture(
                    position, "contact-roll", png,
                    device=devices["contact-sensor"], frame_index=i, sampled=i in sampled,
                    timestamp=t0 + timedelta(seconds=ROLL_DURATION_S * i / max(n_frames - 1, 1)),
                    quality=round_floats({"contact_area_mm2": float(contact.area_mm2[i])}))
        writer.add_truth_file(TRUTH_JSON, (json.dumps(round_floats(truth_document(finger, profile_name)),
                                                      sort_keys=True, indent=1) + "\n").encode())
        pattern = finger.pattern
        writer.add_truth_file(TRUTH_PATTERN, npz_bytes({
            "ridges_u8": np.rint(np.clip(pattern.ridges, 0, 1) * 255).astype(np.uint8),
            "orientation_rad": pattern.orientation.astype(np.float16),
            "period_mm": pattern.period_mm.astype(np.float16)}))
        maps = {}
        for i in sorted(sampled):
            uw = contact.uw_maps[i]
            rows, cols = np.nonzero(np.isfinite(uw[..., 0]))
            r0, c0 = (int(rows.min()), int(cols.min())) if len(rows) else (0, 0)
            r1, c1 = (int(rows.max()) + 1, int(cols.max()) + 1) if len(rows) else (0, 0)
            maps[f"frame{i:03d}_origin"] = np.array([r0, c0], np.int32)
            maps[f"frame{i:03d}_shape"] = np.array(uw.shape[:2], np.int32)
            maps[f"frame{i:03d}_u"] = quantise(uw[r0:r1, c0:c1, 0], UW_STEP_MM)
            maps[f"frame{i:03d}_w"] = quantise(uw[r0:r1, c0:c1, 1], UW_STEP_MM)
        writer.add_truth_file(TRUTH_CONTACT_MAPS, npz_bytes(maps))
        scans = {}
        for scan in finger.scans:
            key = scan.name.replace("-", "_")
            scans[f"{key}_u"] = quantise(scan.truth.u, UW_STEP_MM)
            scans[f"{key}_w"] = quantise(scan.truth.w, UW_STEP_MM)
            scans[f"{key}_relief"] = quantise(scan.truth.relief_mm, RELIEF_STEP_MM)
        writer.add_truth_file(TRUTH_SCANS, npz_bytes(scans))
    return folder
