"""``fpstation fuse LEFT RIGHT --out FUSED.ply``: fuse the left and right side scans of one finger.

Registers the right scan onto the left one (minutiae, or the geometry-only fallback), refines by
ICP, mosaics along a seam and writes the fused cloud in the left scan's frame; ``--report DIR``
adds the pictures (seam penalties, side map, unwrapped scans and fused finger, error histogram).
Exit status: 0 fused, 3 not fused (the reason is printed), 1 error.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from station.errors import UsageError
from station.outputs import FORCE_HELP, check_output_file, prepare_output_folder

#: Exit status when the scans are valid but are not fused (different fingers, no overlap, ...).
EXIT_NOT_FUSED = 3


def register(sub) -> None:
    """Add the ``fuse`` sub-command to the ``fpstation`` parser."""
    p = sub.add_parser("fuse", help="fuse the left and right side scans of a finger into one cloud",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("left", metavar="LEFT", help="left side scan (PLY, STL, OBJ, XYZ, MAT), millimetres")
    p.add_argument("right", metavar="RIGHT", help="right side scan, millimetres")
    p.add_argument("--out", required=True, metavar="FUSED", help="fused cloud to write (.ply)")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="also write the report pictures and report.json into this folder (a new or "
                        "empty folder, or an earlier report with --force)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP + "; a --report folder is replaced "
                   "only when it holds an earlier fusion report")
    p.add_argument("--no-fallback", action="store_true",
                   help="use the minutia registration only (no geometry-only fallback)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run)


def is_fusion_report(folder: Path) -> bool:
    """True when ``folder`` holds only what ``--report`` writes (report.json and PNG pictures)."""
    files = list(Path(folder).iterdir())
    return (Path(folder) / "report.json").is_file() and all(
        f.is_file() and (f.name == "report.json" or f.suffix == ".png") for f in files)


def run(args: argparse.Namespace) -> int:
    """Read both scans, fuse them, write the cloud (and the report); exit status."""
    from core.fusion import FusionParams, fuse
    from core.io.pointcloud_io import read_point_cloud, write_ply

    out = Path(args.out)
    if out.suffix.lower() != ".ply":
        raise UsageError(f"--out {out}: the fused cloud is written as PLY; use a .ply file name")
    if not out.parent.exists():
        raise UsageError(f"--out {out}: folder {out.parent} does not exist")
    check_output_file(out, args.force)
    if args.report:
        prepare_output_folder(Path(args.report), args.force, ours=is_fusion_report,
                              what="a fusion report", option="--report")
    t0 = time.perf_counter()
    left = read_point_cloud(args.left)
    right = read_point_cloud(args.right)
    params = FusionParams(fallback=()) if args.no_fallback else FusionParams()
    t1 = time.perf_counter()
    result = fuse(left, right, params)
    t2 = time.perf_counter()
    summary = {"left": str(args.left), "right": str(args.right),
               "left_points": len(left), "right_points": len(right), **result.summary(),
               "seconds_read": t1 - t0, "seconds_fuse": t2 - t1, "out": None, "report": []}
    if result.ok:
        write_ply(out, result.fused)
        summary["out"] = str(out)
    if args.report:
        from station.fusion_report import write_report

        summary["report"] = [str(p) for p in write_report(result, Path(args.report), summary)]
    if args.json:
        json.dump(summary, sys.stdout, default=float)
        sys.stdout.write("\n")
    elif result.ok:
        print(f"fused {len(left)} + {len(right)} points -> {len(result.fused)} points by {result.method} "
              f"({result.inliers} inliers), fusion error {result.fusion_error_mm:.4f} mm, "
              f"residual {result.residual_rms_mm:.4f} mm, in {t2 - t1:.2f} s")
        if result.note:
            print(f"note: {result.note}")
        print(f"  wrote {out}")
    else:
        print(f"{args.left} + {args.right}: {result.reason}")
    if args.report and not args.json:
        print(f"  report: {args.report} ({len(summary['report'])} files)")
    return 0 if result.ok else EXIT_NOT_FUSED
