"""``fpstation pose CLOUD.ply``: the canonical finger pose of a 3D finger cloud, with a confidence per angle.

``--out`` writes the cloud in the canonical pose; ``--report DIR`` writes the ellipse and axis pictures and
pose.json; an existing output is refused unless ``--force``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from core.errors import CoreError
from station.errors import UsageError
from station.outputs import FORCE_HELP, check_output_file

#: Files written by ``--report DIR``.
REPORT_FILES = {"ellipses": "ellipses.png", "axis": "axis.png", "json": "pose.json"}


def register(sub) -> None:
    """Add the ``pose`` sub-command to the ``fpstation`` parser."""
    p = sub.add_parser("pose", help="canonical finger pose of a 3D cloud (pose normalisation)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cloud", metavar="CLOUD", help="point cloud (PLY, STL, OBJ, XYZ, MAT), millimetres: "
                                                  "a fused finger or one side scan")
    p.add_argument("--out", metavar="NORMALISED.ply", help="write the cloud in the canonical pose (PLY)")
    p.add_argument("--report", metavar="DIR", help="write ellipses.png, axis.png and pose.json into DIR")
    p.add_argument("--method", choices=("ams", "direct"), default="ams",
                   help="ellipse fit: ams (default, better on partial arcs) or direct (the paper's)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Read the cloud, normalise its pose, write what was asked; exit status."""
    from core.io.image_io import write_image
    from core.io.pointcloud_io import read_point_cloud, write_ply
    from core.posenorm import normalise_pose

    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() != ".ply":
        raise UsageError(f"--out {out}: the normalised cloud is written as PLY; use a .ply name")
    if out is not None and not out.parent.exists():
        raise UsageError(f"--out {out}: folder {out.parent} does not exist")
    if out is not None:
        check_output_file(out, args.force)
    report = Path(args.report) if args.report else None
    if report is not None and report.exists() and not report.is_dir():
        raise UsageError(f"--report {report} is a file; give a folder name")
    if report is not None:
        for name in REPORT_FILES.values():
            check_output_file(report / name, args.force, option="--report")
    t0 = time.perf_counter()
    cloud = read_point_cloud(args.cloud)
    t1 = time.perf_counter()
    try:
        result = normalise_pose(cloud, method=args.method)
    except CoreError as exc:  # name the cloud: the stage's message is about its points
        exc.args = (f"{args.cloud}: {exc}",)
        raise
    t2 = time.perf_counter()
    written = []
    if out is not None:
        write_ply(out, cloud.transformed(result.pose.inverse()))
        written.append(str(out))
    summary = {"cloud": str(args.cloud), "points": len(cloud), **result.to_dict(),
               "seconds_read": t1 - t0, "seconds_normalise": t2 - t1}
    if report is not None:
        from core.posenorm.figures import axis_figure, ellipse_figure

        report.mkdir(parents=True, exist_ok=True)
        write_image(report / REPORT_FILES["ellipses"], ellipse_figure(cloud.points, result))
        write_image(report / REPORT_FILES["axis"], axis_figure(result))
        written += [str(report / REPORT_FILES["ellipses"]), str(report / REPORT_FILES["axis"]),
                    str(report / REPORT_FILES["json"])]
    summary["written"] = written
    if report is not None:
        from core.atomic import atomic_write_bytes

        atomic_write_bytes(report / REPORT_FILES["json"], (json.dumps(summary, indent=1) + "\n").encode())
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        roll, pitch, yaw = result.angles_deg
        print(f"{args.cloud}: {len(cloud)} points; finger pose roll {roll:.2f}, pitch {pitch:.2f}, "
              f"yaw {yaw:.2f} deg (confidence {result.roll_confidence:.2f}, {result.pitch_confidence:.2f}, "
              f"{result.yaw_confidence:.2f}); roll from the {result.roll_method}; {t2 - t1:.2f} s")
        for warning in result.warnings:
            print(f"  warning: {warning}")
        for path in written:
            print(f"  wrote {path}")
    return 0
