"""``fpstation unwrap SCAN --out IMAGE.png``: visualise and unwrap a 3D scan into a 2D fingerprint.

Writes the unwrapped image with its resolution, and a sidecar ``IMAGE.npz`` with the mask and the
pixel-to-3D map; ``--view`` also writes the orthographic visualisation (``IMAGE.view.png`` + npz).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from core.atomic import atomic_write_bytes
from core.npzfile import npz_bytes
from core.errors import CoreError
from station.errors import UsageError
from station.outputs import FORCE_HELP, check_output_file

#: Sidecar format: arrays ``mask`` (H, W) bool, ``position_map`` (H, W, 3) float32 mm (NaN
#: outside the mask; in the scan's frame), ``normal_map`` (H, W, 3) float32, ``ppi`` (1,)
#: float64, ``modality`` (1,) str, ``sidecar_version`` (1,) int64; unwrapped images add
#: ``source_col``/``source_row`` (float32 pixels of the visualisation) and ``centre`` (2,) int64.
SIDECAR_VERSION = 1


def register(sub) -> None:
    """Add the ``unwrap`` sub-command to the ``fpstation`` parser."""
    p = sub.add_parser("unwrap", help="visualise and unwrap a 3D scan into a 2D fingerprint image",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scan", metavar="SCAN", help="point cloud (PLY, STL, OBJ, XYZ, MAT), millimetres")
    p.add_argument("--out", required=True, metavar="IMAGE", help="output image (.png, .tif, .bmp)")
    p.add_argument("--ppi", type=float, default=500.0, help="resolution in pixels per inch (default 500)")
    p.add_argument("--radius", type=float, default=0.15,
                   help="local-depth neighbourhood radius in mm (default 0.15)")
    p.add_argument("--view", action="store_true",
                   help="also write the orthographic visualisation as IMAGE.view.png (+ .npz)")
    p.add_argument("--frame", choices=("cloud", "principal"), default="cloud",
                   help="generic view frame: the cloud's own (default) or its principal axes")
    p.add_argument("--equalize", choices=("hist", "clahe", "none"), default="hist",
                   help="contrast enhancement (default: histogram equalisation)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=run)


def sidecar_path(image_path: Path) -> Path:
    """``IMAGE.png`` -> ``IMAGE.npz``."""
    return image_path.with_suffix(".npz")


def view_path(image_path: Path) -> Path:
    """``IMAGE.png`` -> ``IMAGE.view.png``."""
    return image_path.with_name(image_path.stem + ".view" + image_path.suffix)


def _write(path: Path, image, rendering, extra: dict) -> None:
    """Write ``image`` with its resolution and its sidecar (maps back in the cloud's frame)."""
    from core.io.image_io import write_image

    write_image(path, image.pixels, ppi=image.ppi)
    arrays = {
        "mask": image.foreground,
        "position_map": rendering.positions_in_cloud_frame(image.position_map).astype(np.float32),
        "normal_map": (image.normal_map @ rendering.pose.rotation).astype(np.float32),
        "ppi": np.array([image.ppi], np.float64),
        "modality": np.array([image.modality.value]),
        "sidecar_version": np.array([SIDECAR_VERSION], np.int64),
        **extra,
    }
    atomic_write_bytes(sidecar_path(path), npz_bytes(arrays))


def run(args: argparse.Namespace) -> int:
    """Read the scan, render its generic view, write the image(s) and sidecar(s); exit status."""
    from core.io.pointcloud_io import read_point_cloud
    from core.views import generic_view

    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".tif", ".tiff", ".bmp"):
        raise UsageError(f"--out {out}: use a .png, .tif or .bmp file name")
    if not out.parent.exists():
        raise UsageError(f"--out {out}: folder {out.parent} does not exist")
    for path in [out, sidecar_path(out)] + ([view_path(out), sidecar_path(view_path(out))]
                                            if args.view else []):
        check_output_file(path, args.force)
    if not (args.ppi > 0 and np.isfinite(args.ppi)):
        raise UsageError(f"--ppi must be a positive number, got {args.ppi}")
    if not (args.radius > 0 and np.isfinite(args.radius)):
        raise UsageError(f"--radius must be a positive number of millimetres, got {args.radius}")
    t0 = time.perf_counter()
    cloud = read_point_cloud(args.scan)
    t1 = time.perf_counter()
    try:
        rendering = generic_view(cloud, frame=args.frame, radius_mm=args.radius, ppi=args.ppi,
                                 equalize=args.equalize)
    except CoreError as exc:  # name the scan: the pipeline's message is about its points
        exc.args = (f"{args.scan}: {exc}",)
        raise
    t2 = time.perf_counter()
    uw = rendering.unwrapped
    _write(out, uw.image, rendering, {"source_col": uw.source_col, "source_row": uw.source_row,
                                      "centre": uw.centre.astype(np.int64)})
    written = [str(out), str(sidecar_path(out))]
    if args.view:
        vp = view_path(out)
        _write(vp, rendering.view.image, rendering, {})
        written += [str(vp), str(sidecar_path(vp))]
    summary = {
        "points": len(cloud),
        "visible_points": int(rendering.view.visible.sum()),
        "view_shape": list(rendering.view.image.shape),
        "unwrapped_shape": list(uw.image.shape),
        "ppi": uw.image.ppi,
        "seconds_read": t1 - t0,
        "seconds_render": t2 - t1,
        "written": written,
    }
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{args.scan}: {summary['points']} points -> unwrapped {uw.image.shape[1]} x "
              f"{uw.image.shape[0]} px at {uw.image.ppi:g} ppi in {t2 - t1:.2f} s")
        for path in written:
            print(f"  wrote {path}")
    return 0
