"""``fpstation register-contact CLOUD.ply IMPRESSION.png --out DIR``: pose-aware unwrapping.

Registers a contact impression against a 3D finger (paper: "Registration Between Contact-Based
2D and 3D Fingerprints") and writes the pose-aware image, the pose, the scores before and
after, the deformation pictures and the stage times into DIR.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from core.atomic import atomic_write_bytes
from core.npzfile import npz_bytes
from station.errors import UsageError

#: Files written into --out (see docs/pipeline/registration.md, "Command line").
FILES = {
    "pose_aware": "pose-aware.png",
    "pose_aware_maps": "pose-aware.npz",
    "generic": "generic.png",
    "deformation": "deformation.png",
    "result": "registration.json",
}


def register(sub) -> None:
    """Add the ``register-contact`` sub-command to the ``fpstation`` parser."""
    p = sub.add_parser("register-contact",
                       help="register a contact impression against a 3D finger (pose-aware unwrapping)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cloud", metavar="CLOUD", help="3D finger (PLY, STL, OBJ, XYZ, MAT), millimetres")
    p.add_argument("impression", metavar="IMPRESSION", help="contact impression (PNG, TIFF, BMP)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--ppi", type=float, default=None,
                   help="resolution of the impression when its file stores none (default 500)")
    p.add_argument("--frame", choices=("cloud", "principal"), default="cloud",
                   help="generic view frame of the cloud (default: its own)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=run)


def result_dict(reg, gallery) -> dict:
    """The JSON-ready summary of a ContactRegistration."""
    def num(x):
        return None if x is None or not np.isfinite(x) else float(x)

    return {
        "registered": bool(reg.registered),
        "reason": reg.reason,
        "pose": None if reg.pose is None or not reg.registered else reg.pose.to_dict(),
        "pose_frame": "cloud -> platen (docs/pose.md; platen origin at the impression's centre, "
                      "z translation unknown under the orthographic model, 0)",
        "inliers": int(reg.inliers), "matched": int(reg.matched),
        "residual_px": num(reg.residual_px),
        "pose_inliers": int(reg.pose_inliers), "pose_residual_px": num(reg.pose_residual_px),
        "generic_inliers": int(reg.generic_inliers),
        "score_generic": num(reg.score_generic), "score_pose_aware": num(reg.score_pose_aware),
        "deformation_mm_generic": num(reg.deformation_generic.mean_mm),
        "deformation_mm_pose_aware": num(reg.deformation_pose_aware.mean_mm),
        "impression_minutiae": int(reg.impression_minutiae),
        "impression_quality": num(reg.impression_quality),
        "gallery_minutiae": len(gallery.extraction.minutiae),
        "chance": None if reg.chance is None else {
            "overlap_px": int(reg.chance.overlap_px), "cells": int(reg.chance.cells),
            "impression_minutiae": int(reg.chance.impression_minutiae),
            "image_minutiae": int(reg.chance.image_minutiae),
            "expected_inliers": num(reg.chance.expected), "alignments": num(reg.chance.tests),
            "log10_nfa": num(reg.chance.log10_nfa)},
        "rounds": [{"pairs": r.pairs, "pose_inliers": r.pose_inliers, "inliers": r.inliers,
                    "matched": r.matched, "rms_px": num(r.rms_px),
                    "pose_residual_px": num(r.pose_residual_px),
                    "boundary_rms_mm": num(r.boundary_rms_mm),
                    "log10_nfa": None if r.chance is None else num(r.chance.log10_nfa),
                    "converged": bool(r.converged)} for r in reg.rounds],
        "stage_seconds": {k: float(v) for k, v in reg.stage_seconds.items()},
        "stage_cpu_seconds": {k: float(v) for k, v in reg.stage_cpu_seconds.items()},
    }


def deformation_picture(reg, impression) -> np.ndarray:
    """Generic (left) and pose-aware (right) deformation fields on the impression, side by side."""
    import cv2

    from core.register.deformation import draw_field

    left = draw_field(impression.pixels, reg.deformation_generic)
    right = draw_field(impression.pixels, reg.deformation_pose_aware)
    for img, text in ((left, "generic"), (right, "pose-aware")):
        cv2.putText(img, text, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2, cv2.LINE_AA)
    gap = np.full((left.shape[0], 8, 3), 255, np.uint8)
    return np.concatenate([left, gap, right], axis=1)


def run(args: argparse.Namespace) -> int:
    """Read both inputs, register, write the files; exit status 0 (also when not registered:
    that is a result, given with its reason)."""
    import cv2

    from core.image import ImageModality
    from core.io.image_io import read_image, write_image
    from core.io.pointcloud_io import read_point_cloud
    from core.register.contact import as_contact_print, register_contact
    from core.register.gallery import prepare_gallery

    for name in ("cloud", "impression"):
        if not Path(getattr(args, name)).is_file():
            raise UsageError(f"{name} {getattr(args, name)}: no such file")
    if args.ppi is not None and not (np.isfinite(args.ppi) and args.ppi > 0):
        raise UsageError(f"--ppi must be a positive number, got {args.ppi}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    impression = read_image(args.impression, ppi=args.ppi, default_ppi=500.0,
                            modality=ImageModality.CONTACT)
    cloud = read_point_cloud(args.cloud)
    gallery = prepare_gallery(cloud, frame=args.frame, ppi=impression.ppi)
    reg = register_contact(gallery, impression)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    write_image(out / FILES["generic"], as_contact_print(gallery.generic.unwrapped.image),
                ppi=impression.ppi)
    written.append(out / FILES["generic"])
    if reg.registered:
        write_image(out / FILES["pose_aware"], reg.contact_image(), ppi=impression.ppi)
        atomic_write_bytes(out / FILES["pose_aware_maps"], npz_bytes({
            "mask": reg.image.mask, "position_map": reg.image.position_map.astype(np.float32),
            "ppi": np.array([impression.ppi], np.float64)}))
        written += [out / FILES["pose_aware"], out / FILES["pose_aware_maps"]]
    cv2.imwrite(str(out / FILES["deformation"]), deformation_picture(reg, impression))
    written.append(out / FILES["deformation"])
    summary = result_dict(reg, gallery)
    summary["written"] = [str(p) for p in written + [out / FILES["result"]]]
    atomic_write_bytes(out / FILES["result"], (json.dumps(summary, indent=1) + "\n").encode())
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
        return 0
    if reg.registered:
        r, p, y = reg.pose.euler_deg
        print(f"registered: {reg.inliers} of {reg.matched} matched minutiae aligned "
              f"({reg.residual_px:.1f} px RMS); pose roll {r:.1f}, pitch {p:.1f}, yaw {y:.1f} deg, "
              f"scale {reg.pose.scale:.3f}")
        print(f"score generic {reg.score_generic:.3f} -> pose-aware {reg.score_pose_aware:.3f}; "
              f"deformation {reg.deformation_generic.mean_mm:.3f} -> "
              f"{reg.deformation_pose_aware.mean_mm:.3f} mm")
    else:
        print(f"{reg.reason} (generic score {reg.score_generic:.3f})")
    print("stage seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in reg.stage_seconds.items()))
    for path in summary["written"]:
        print(f"  wrote {path}")
    return 0
