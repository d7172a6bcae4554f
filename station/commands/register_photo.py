"""``fpstation register-photo CLOUD PHOTO --out DIR``: a phone photo registered to a 3D finger.

Estimates the photo's camera P = K [R | t] from 2D-3D minutia pairs (and the ridges), then
unwraps the photo onto the 3D finger into a contact-compatible 500 ppi image. Writes into DIR:
``camera.json`` (K, R, t, P, distortion, checks, errors, stage times), ``preprocessed.png`` (the
photo as a 500 ppi print), ``registered.jpg`` (the 3D finger's outline and minutiae reprojected on
the photo), ``pairs.jpg`` (the matched minutiae), ``bridged.png`` and ``bridged.npz`` (the bridged
image and its mask and pixel-to-3D map, in the cloud's frame). A photo that cannot be registered
still gets ``camera.json`` (``registered: false`` and the reason) and the pictures it has; the
exit status is 0 either way (3 with ``--strict``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from station.errors import UsageError

#: Diagonal of a 36 x 24 mm frame: a 35 mm-equivalent focal length f35 gives f_px = f35 * diag_px / 43.27.
FULL_FRAME_DIAGONAL_MM = 43.27


def register(sub) -> None:
    p = sub.add_parser("register-photo", help="register a phone photo to a 3D finger and bridge it",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cloud", type=Path, metavar="CLOUD", help="the 3D finger (PLY, STL, OBJ, XYZ, MAT), mm")
    p.add_argument("photo", type=Path, metavar="PHOTO", help="the phone photo (JPEG, PNG, ...)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--model", choices=("constrained", "constrained-radial", "dlt"), default="constrained",
                   help="camera model: a phone camera (default), with radial distortion, or the free DLT")
    p.add_argument("--focal-px", type=float, default=None,
                   help="known focal length in pixels: the calibrated variant (PnP)")
    p.add_argument("--exif", action="store_true",
                   help="take the focal length from the photo's EXIF FocalLengthIn35mmFilm (calibrated variant)")
    p.add_argument("--minutiae-only", action="store_true",
                   help="the paper's method only: no dense ridge refinement")
    p.add_argument("--strict", action="store_true", help="exit with status 3 when the photo is not registered")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def exif_focal_px(path: Path, size: tuple[int, int]) -> float | None:
    """Focal length in pixels from EXIF FocalLengthIn35mmFilm (tag 41989), or None."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            exif = im.getexif()
            f35 = exif.get_ifd(0x8769).get(41989) or exif.get(41989)
    except (OSError, ValueError):
        return None
    if not f35:
        return None
    return float(f35) * float(np.hypot(*size)) / FULL_FRAME_DIAGONAL_MM


def run(args: argparse.Namespace) -> int:
    from core.atomic import atomic_write_bytes
    from core.io.image_io import read_image_array, write_image
    from core.io.pointcloud_io import read_point_cloud
    from core.npzfile import npz_bytes
    from core.register.contactless import RegistrationParams, register_photo
    from core.register.drawing import draw_pairs, draw_reprojection
    from core.register.finger3d import prepare_reference

    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out} is a file; give a folder")
    if args.focal_px is not None and not (np.isfinite(args.focal_px) and args.focal_px > 0):
        raise UsageError(f"--focal-px must be a positive number of pixels, got {args.focal_px}")
    t0 = time.perf_counter()
    pixels, _ = read_image_array(args.photo)
    rgb = pixels if pixels.ndim == 3 else np.repeat(pixels[..., None], 3, axis=2)
    cloud = read_point_cloud(args.cloud)
    t_read = time.perf_counter() - t0
    focal = args.focal_px
    if focal is None and args.exif:
        focal = exif_focal_px(args.photo, (rgb.shape[1], rgb.shape[0]))
        if focal is None:
            raise UsageError(f"{args.photo} has no EXIF FocalLengthIn35mmFilm; give --focal-px or drop --exif")
    model = "pnp" if focal is not None else args.model
    params = RegistrationParams(model=model, focal_px=focal, flow_fallback=not args.minutiae_only,
                                dense_rounds=0 if args.minutiae_only else RegistrationParams.dense_rounds)
    t0 = time.perf_counter()
    reference = prepare_reference(cloud)
    t_ref = time.perf_counter() - t0
    reg = register_photo(rgb, reference, params=params)
    args.out.mkdir(parents=True, exist_ok=True)
    written = []

    def out(name):
        path = args.out / name
        written.append(str(path))
        return path

    summary = reg.summary()
    summary.update({"cloud": str(args.cloud), "photo": str(args.photo), "photo_size": [rgb.shape[1], rgb.shape[0]],
                    "reference_minutiae": int(len(reference.minutiae)),
                    "timings_s": {"read": t_read, "reference": t_ref, **reg.timings}})
    if reg.preprocessed.image is not None:
        write_image(out("preprocessed.png"), reg.preprocessed.image.pixels, ppi=reg.preprocessed.image.ppi)
    if reg.camera is not None:
        write_image(out("registered.jpg"), draw_reprojection(rgb, reg, reference), quality=90)
        write_image(out("pairs.jpg"), draw_pairs(rgb, reg), quality=90)
    if reg.bridged is not None:
        image = reg.bridged.image
        write_image(out("bridged.png"), image.pixels, ppi=image.ppi)
        atomic_write_bytes(out("bridged.npz"), npz_bytes({
            "mask": image.foreground, "position_map": image.position_map,
            "photo_col": reg.bridged.photo_col, "photo_row": reg.bridged.photo_row,
            "ppi": np.array([image.ppi]), "modality": np.array([image.modality.value]),
            "sidecar_version": np.array([1], np.int64)}))
    summary["written"] = written + [str(args.out / "camera.json")]
    atomic_write_bytes(args.out / "camera.json", (json.dumps(summary, indent=1, default=float) + "\n").encode())
    if args.json:
        json.dump(summary, sys.stdout, default=float)
        sys.stdout.write("\n")
    else:
        if reg.registered:
            c = reg.camera
            print(f"{args.photo}: registered to {args.cloud} ({reg.inliers} minutia pairs, reprojection "
                  f"{reg.reprojection_error_px:.1f} px = {reg.reprojection_error_periods:.2f} ridge periods, "
                  f"focal {np.sqrt(c.focal_px[0] * c.focal_px[1]):.0f} px, {reg.model})")
        else:
            print(f"{args.photo}: not registered: {reg.reason}")
        print("  times: " + ", ".join(f"{k} {v:.2f} s" for k, v in summary["timings_s"].items()))
        for path in summary["written"]:
            print(f"  wrote {path}")
    return 3 if (args.strict and not reg.registered) else 0
