#!/usr/bin/env python3
"""Make the ellipse pictures of docs/pipeline/pose.md: fitted ellipses and the axis on phantom fingers.

Usage: ``.venv/bin/python tools/pose_pictures.py --out docs/pipeline/img [--ply DIR]``, and
``... --out docs/pipeline/img --boxes EVAL.json ...`` to draw the box plots of ``fpstation eval
pose --json`` outputs.
(phantoms: seed 3 thumb and seed 1 index, realistic shape, both scans fused by their true poses
and placed at a pose of roll 15, pitch -10, yaw 20 degrees). ``--ply DIR`` also writes the clouds,
so that ``fpstation pose DIR/thumb.ply --report ...`` draws the same.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.io.image_io import write_image  # noqa: E402
from core.io.pointcloud_io import write_ply  # noqa: E402
from core.pointcloud import PointCloud  # noqa: E402
from core.pose import Pose  # noqa: E402
from core.posenorm import normalise_pose  # noqa: E402
from core.posenorm.figures import axis_figure, ellipse_figure  # noqa: E402
from station.evaluation.pose import phantom_clouds  # noqa: E402

FINGERS = (("thumb", 3), ("index", 1))


def box_plots_from_json(paths: list[Path], out: Path) -> None:
    """Redraw the error box plots of ``fpstation eval pose --json`` outputs (their per_finger)."""
    from types import SimpleNamespace

    from core.posenorm.figures import error_box_plots

    for path in paths:
        data = json.loads(path.read_text())
        figs = [SimpleNamespace(kind=label.split(":")[1], truth_err=(v["roll_err_deg"], v["pitch_err_deg"],
                                                                      v["yaw_err_deg"]))
                for label, v in data["per_finger"].items()]
        extra = ", near-circular" if data.get("near_circular") else ""
        title = (f"pose errors (deg), {data['input']}, {data['shape']} sections{extra}, "
                 f"{data['fingers']} fingers")
        name = f"pose-errors-{data['input']}-{data['shape']}{'-nc' if extra else ''}.png"
        write_image(out / name, error_box_plots(figs, title=title))
        print(f"wrote {out / name}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--ply", type=Path, default=None)
    ap.add_argument("--shape", choices=("ellipse", "realistic"), default="realistic")
    ap.add_argument("--boxes", type=Path, nargs="*", default=None, metavar="EVAL.json",
                    help="only redraw the box plots of these `fpstation eval pose --json` outputs")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.boxes:
        box_plots_from_json(args.boxes, args.out)
        return 0
    placed = Pose.from_euler_deg(15, -10, 20, translation=(2, -3, -100))
    for kind, seed in FINGERS:
        clouds = phantom_clouds(seed, kind, shape_model=args.shape)
        cloud = placed.apply(np.vstack(list(clouds.values())))
        if args.ply:
            args.ply.mkdir(parents=True, exist_ok=True)
            write_ply(args.ply / f"{kind}.ply", PointCloud(cloud))
        result = normalise_pose(cloud)
        ell = ellipse_figure(cloud, result, panel_px=240, columns=2)
        ax = axis_figure(result, panel_px=240)
        ax = cv2.resize(ax, (int(round(ax.shape[1] * ell.shape[0] / ax.shape[0])), ell.shape[0]),
                        interpolation=cv2.INTER_AREA)
        both = np.hstack([ell, ax])
        write_image(args.out / f"pose-ellipses-{kind}.png", both)
        print(f"{kind}: roll {result.angles_deg[0]:.2f} pitch {result.angles_deg[1]:.2f} "
              f"yaw {result.angles_deg[2]:.2f} (placed at 15, -10, 20); wrote pose-ellipses-{kind}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
