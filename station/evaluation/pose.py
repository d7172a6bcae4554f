"""``fpstation eval pose``: pose normalisation measured on phantoms against their true finger frame.

Errors per angle against the truth and by the paper's re-normalisation protocol, axis error, confidences, time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from core.errors import FpstationError
from core.finger import FingerKind
from core.pose import Pose

NAME = "pose"
HELP = ("pose normalisation on phantoms: roll/pitch/yaw errors against the true finger frame and "
        "by re-normalisation, axis error, confidences, time")
#: Finger kinds used in turn when ``--kind`` is not given: thumbs, index and little fingers (the
#: widest, a middle and the narrowest sections).
POSE_KINDS = (FingerKind.INDEX, FingerKind.LITTLE, FingerKind.THUMB)
INPUTS = ("truth-fused", "fused", "single")
ANGLES = ("roll", "pitch", "yaw")


def add_arguments(parser) -> None:
    """Options of the stage besides the common --seed, --n, --kind, --json."""
    parser.add_argument("--input", choices=INPUTS, default="truth-fused",
                        help="truth-fused: both scans placed by their true poses (default); fused: "
                             "the fusion stage's cloud; single: one side scan")
    parser.add_argument("--shape", choices=("ellipse", "realistic"), default="ellipse",
                        help="phantom shape: elliptic sections (default) or realistic ones")
    parser.add_argument("--near-circular", action="store_true",
                        help="phantoms with near-circular sections (thickness ratio 0.96-1.0)")
    parser.add_argument("--spacing", type=float, default=None,
                        help="scanner grid pitch, mm (default: the FULL phantom profile's, 0.033)")
    parser.add_argument("--method", choices=("ams", "direct"), default="ams",
                        help="ellipse fit (default ams)")
    parser.add_argument("--roll-from", choices=("auto", "ellipse"), default="auto",
                        help="roll from the greatest breadth where both flanks are seen (auto, "
                             "default) or from the ellipses only (the paper's rule)")
    parser.add_argument("--max-rotation", type=float, default=30.0,
                        help="injected rotations are uniform within +-this many degrees per angle (30)")
    parser.add_argument("--figures", metavar="DIR", default=None,
                        help="write box plots of the errors per finger kind into DIR")


@dataclass(frozen=True)
class FingerFigures:
    """What one phantom gave (angles in degrees, times in seconds)."""

    label: str
    kind: str
    points: int
    truth_err: tuple        # |roll|, |pitch|, |yaw| errors against the true frame
    axis_err: float
    protocol_err: tuple     # the same after normalise -> rotate -> normalise
    confidence: tuple       # roll, pitch, yaw
    std_deg: tuple          # the estimated standard deviations behind them
    roll_method: str
    anisotropy: float
    seconds: float
    cpu_seconds: float
    reference_seconds: float


# ------------------------------------------------------------------------------ phantom clouds

def phantom_scans(seed: int, kind, *, shape_model: str = "ellipse", near_circular: bool = False,
                  spacing_mm: float | None = None) -> dict:
    """The two side scans of a phantom as ``{name: SimulatedScan}`` (scanner frame, true pose).

    The scans are those of ``simulate_finger(seed, kind, shape_model=..., near_circular=...)`` at
    the spacing (the same per-part random streams).
    """
    from core.phantom import simulate as sim
    from core.phantom.scan import SCAN_SIDES, simulate_scan

    spacing = sim.FULL.scan_spacing_mm if spacing_mm is None else float(spacing_mm)
    surface, rngs = sim.phantom_surface(int(seed), FingerKind(kind), shape_model=shape_model,
                                        near_circular=near_circular)
    return {name: simulate_scan(surface, rngs[name], name=name, spacing_mm=spacing)
            for name in SCAN_SIDES}


def in_finger_frame(scans: dict) -> dict[str, np.ndarray]:
    """Each scan mapped into the true finger frame by its true pose: ``{name: (N, 3) mm}``."""
    return {name: scan.pose.inverse().apply(scan.cloud.points) for name, scan in scans.items()}


def phantom_clouds(seed: int, kind, **options) -> dict[str, np.ndarray]:
    """The two side scans of a phantom in the true finger frame (options as :func:`phantom_scans`)."""
    return in_finger_frame(phantom_scans(seed, kind, **options))


def fusion_function():
    """``core.fusion.fuse`` when the fusion stage (issue 12) is in this checkout, else None."""
    try:
        from core.fusion import fuse
    except ImportError:
        return None
    return fuse


def fused_cloud(scans: dict, fuse) -> np.ndarray:
    """The fusion stage's cloud of the two scans, in the true finger frame (mm; see
    :func:`station.evaluation._fused.fused_in_finger_frame`). Raises PipelineError when not fused.
    """
    from core.errors import PipelineError
    from station.evaluation._fused import fused_in_finger_frame

    result, points = fused_in_finger_frame(scans["scan-left"], scans["scan-right"], fuse)
    if points is None:
        raise PipelineError(result.reason or "not fused")
    return points


def random_pose(rng: np.random.Generator, max_deg: float) -> Pose:
    """Uniform angles within +-max_deg (degrees) and a translation within +-20 mm."""
    roll, pitch, yaw = rng.uniform(-max_deg, max_deg, 3)
    return Pose.from_euler_deg(roll, pitch, yaw, translation=rng.uniform(-20.0, 20.0, 3))


def angle_errors(true_rotation: np.ndarray, estimated_rotation: np.ndarray) -> tuple[float, float, float]:
    """|roll|, |pitch|, |yaw| (degrees) of the residual rotation ``R_true^T R_est``.

    The residual is the estimated finger frame seen from the true one, so its roll is a turn
    about the finger's own axis, its pitch and yaw tilts of the axis toward z and -x
    (docs/pose.md), whatever the pose; for small errors it equals |estimated - injected| per angle.
    """
    return tuple(abs(a) for a in Pose(true_rotation.T @ estimated_rotation).euler_deg)


def axis_error(true_rotation: np.ndarray, estimated_rotation: np.ndarray) -> float:
    """Angle between the estimated and the true long axis (+y), degrees."""
    c = float(np.clip(true_rotation[:, 1] @ estimated_rotation[:, 1], -1.0, 1.0))
    return float(np.degrees(np.arccos(c)))


def _reference_seconds(points: np.ndarray) -> float:
    """CPU seconds of the speed reference: a SciPy KD-tree of the same cloud (same run, same load)."""
    c0 = time.process_time()
    cKDTree(points)
    return time.process_time() - c0


def measure_cloud(label: str, kind: str, cloud_finger: np.ndarray, rng: np.random.Generator, *,
                  method: str = "ams", max_deg: float = 30.0, roll_from: str = "auto") -> FingerFigures:
    """Place a finger-frame cloud at a random pose, normalise, then run the protocol on the result."""
    from core.posenorm import normalise_pose

    truth = random_pose(rng, max_deg)
    cloud = truth.apply(cloud_finger)
    t0, c0 = time.perf_counter(), time.process_time()
    est = normalise_pose(cloud, method=method, roll_from=roll_from)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    ref = _reference_seconds(cloud)
    injected = random_pose(rng, max_deg)
    again = normalise_pose(injected.apply(est.normalise(cloud)), method=method, roll_from=roll_from)
    return FingerFigures(
        label, kind, len(cloud),
        angle_errors(truth.rotation, est.pose.rotation), axis_error(truth.rotation, est.pose.rotation),
        angle_errors(injected.rotation, again.pose.rotation), est.confidences,
        (est.roll_std_deg, est.pitch_std_deg, est.yaw_std_deg), est.roll_method, est.anisotropy,
        seconds, cpu, ref)


# ---------------------------------------------------------------------------------- summary

def summarise(figs: list[FingerFigures]) -> dict:
    """The figures the issue names, over a list of fingers."""
    if not figs:
        return {"fingers": 0}
    err = np.array([f.truth_err for f in figs])
    prot = np.array([f.protocol_err for f in figs])
    conf = np.array([f.confidence for f in figs])
    out = {"fingers": len(figs)}
    for k, name in enumerate(ANGLES):
        out[f"{name}_err_deg_median"] = float(np.median(err[:, k]))
    for k, name in enumerate(ANGLES):
        out[f"{name}_err_deg_p95"] = float(np.percentile(err[:, k], 95))
    out["axis_err_deg_median"] = float(np.median([f.axis_err for f in figs]))
    out["axis_err_deg_p95"] = float(np.percentile([f.axis_err for f in figs], 95))
    for k, name in enumerate(ANGLES):
        out[f"{name}_confidence_median"] = float(np.median(conf[:, k]))
    out["seconds_median"] = float(np.median([f.seconds for f in figs]))
    out["cpu_seconds_median"] = float(np.median([f.cpu_seconds for f in figs]))
    out["reference_seconds_median"] = float(np.median([f.reference_seconds for f in figs]))
    out["speed_ratio"] = out["cpu_seconds_median"] / max(out["reference_seconds_median"], 1e-9)
    out["points_median"] = float(np.median([f.points for f in figs]))
    out["anisotropy_median"] = float(np.median([f.anisotropy for f in figs]))
    out["roll_from_breadth"] = int(sum(f.roll_method == "breadth" for f in figs))
    out["protocol"] = {}
    for k, name in enumerate(ANGLES):
        out["protocol"][f"{name}_err_deg_median"] = float(np.median(prot[:, k]))
        out["protocol"][f"{name}_err_deg_p95"] = float(np.percentile(prot[:, k], 95))
    return out


def run(args, progress) -> dict:
    """Measure ``--n`` phantoms (kinds cycle index, little, thumb unless ``--kind``)."""
    base = {"input": args.input, "shape": args.shape, "near_circular": bool(args.near_circular),
            "method": args.method, "roll_from": getattr(args, "roll_from", "auto"),
            "max_rotation_deg": args.max_rotation}
    fuse = fusion_function() if args.input == "fused" else None
    if args.input == "fused" and fuse is None:
        return {**base, "fingers": 0, "available": False,
                "reason": "not available: the fusion stage (issue 12) is not in this checkout yet; "
                          "use --input truth-fused"}
    figs: list[FingerFigures] = []
    failures: list[str] = []
    for k in range(args.n):
        seed = args.seed + k
        kind = FingerKind(args.kind) if args.kind else POSE_KINDS[k % len(POSE_KINDS)]
        progress(f"phantom {k + 1}/{args.n}: seed {seed}, {kind.value}")
        scans = phantom_scans(seed, kind, shape_model=args.shape, near_circular=args.near_circular,
                              spacing_mm=args.spacing)
        clouds = in_finger_frame(scans)
        rng = np.random.default_rng([int(seed), 13])
        name = ("scan-left", "scan-right")[k % 2] if args.input == "single" else args.input
        label = f"{seed}:{kind.value}:{name}"
        try:
            if args.input == "single":
                cloud = clouds[name]
            elif args.input == "fused":
                cloud = fused_cloud(scans, fuse)
            else:
                cloud = np.vstack(list(clouds.values()))
            fig = measure_cloud(label, kind.value, cloud, rng, method=args.method, max_deg=args.max_rotation,
                                roll_from=base["roll_from"])
        except FpstationError as exc:
            failures.append(f"{label}: {exc}")
            progress(f"  failed: {exc}")
            continue
        figs.append(fig)
        progress(f"  {fig.points} points: errors roll {fig.truth_err[0]:.2f} pitch {fig.truth_err[1]:.2f} "
                 f"yaw {fig.truth_err[2]:.2f} axis {fig.axis_err:.2f} deg; confidence roll "
                 f"{fig.confidence[0]:.2f}; {fig.seconds:.2f} s")
    out = {**base, **summarise(figs), "failures": failures}
    out["by_kind"] = {kind: summarise([f for f in figs if f.kind == kind])
                      for kind in sorted({f.kind for f in figs})}
    out["per_finger"] = {f.label: {"roll_err_deg": f.truth_err[0], "pitch_err_deg": f.truth_err[1],
                                   "yaw_err_deg": f.truth_err[2], "axis_err_deg": f.axis_err,
                                   "roll_confidence": f.confidence[0], "roll_std_deg": f.std_deg[0],
                                   "roll_method": f.roll_method, "anisotropy": f.anisotropy}
                         for f in figs}
    if args.figures:
        from core.posenorm.figures import error_box_plots
        from core.io.image_io import write_image

        path = Path(args.figures) / f"pose-errors-{args.input}-{args.shape}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        title = f"pose errors, {args.input}, {args.shape} sections, {len(figs)} fingers"
        write_image(path, error_box_plots(figs, title=title))
        out["figure"] = str(path)
    return out
