"""``fpstation eval fusion``: fusion of phantom side-scan pairs measured against the phantom's truth.

Genuine pairs (the left and right scans of one phantom) give the registration error, the fusion
error, double layers, the area gained and the times; impostor pairs (two phantoms) must be declined.

core.fusion (and with it Open3D) is imported where it is used: ``fpstation eval`` imports every
evaluation module to list them, so an import here would load Open3D for every command.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy.spatial.transform import Rotation

from core.finger import FingerKind
from core.image import MM_PER_INCH
from station.evaluation import phantom_cases

NAME = "fusion"
HELP = ("fuse the left and right scans of phantoms (and impostor pairs of two phantoms); registration "
        "and fusion errors, double layers, area gain, times")

#: A pair is a success when the registered right scan lies within this RMS of its true place, mm.
SUCCESS_RMS_MM = 0.1
#: A fused point farther than this from the true surface counts as a double layer, mm.
DOUBLE_LAYER_MM = 0.05
#: Fused points checked against the true surface per pair (a random subsample).
SURFACE_SAMPLE = 40000
#: Order in which impostor partners are taken: phantom k's left scan with phantom (k + offset)'s
#: right scan; 5 first (the same finger kind: the hardest impostors), then the others.
_IMPOSTOR_OFFSETS = (5, 1, 2, 3, 4, 6, 7, 8, 9)


def add_arguments(parser) -> None:
    """Options of the stage besides the common --seed, --n, --kind, --json."""
    parser.add_argument("--hard", action="store_true",
                        help="hard scan conditions (docs/phantom.md): 20-30 %% overlap, large holes, a "
                             "non-rigid change of the right scan; weak relief or a much noisier right "
                             "scan, alternating by pair")
    parser.add_argument("--hard-mode", choices=("mixed", "combined"), default="mixed",
                        help="with --hard: 'mixed' (default, as above) or 'combined' (weak relief and "
                             "the noisy scan in every pair)")
    parser.add_argument("--deformation", type=float, default=None,
                        help="peak non-rigid displacement of the right scan, mm (default 0, or 0.03 "
                             "with --hard)")
    parser.add_argument("--impostors", type=int, default=10,
                        help="impostor pairs (left scan of one phantom, right scan of another; default 10)")
    parser.add_argument("--profile", choices=("full", "small"), default="full",
                        help="scan spacing of the phantom profile (full 0.033 mm, small 0.1 mm)")
    parser.add_argument("--no-area", action="store_true", help="skip the rolled images (area_gain)")


def pair_conditions(index: int, hard: bool, mode: str, deformation: float | None):
    """(weak_relief, {scan name: ScanConditions}) of the ``index``-th pair of a run."""
    from core.phantom.scan import DEFAULT_SCAN_CONDITIONS, HARD_SCAN_CONDITIONS

    if not hard:
        conds = {"scan-left": DEFAULT_SCAN_CONDITIONS, "scan-right": DEFAULT_SCAN_CONDITIONS}
        weak = False
    else:
        conds = dict(HARD_SCAN_CONDITIONS)
        weak = mode == "combined" or index % 2 == 0
        if mode == "mixed" and weak:          # weak-relief pairs keep the normal noise
            conds["scan-right"] = dataclasses.replace(conds["scan-right"],
                                                      noise_mm=DEFAULT_SCAN_CONDITIONS.noise_mm)
    if deformation is not None:
        conds["scan-right"] = dataclasses.replace(conds["scan-right"], deformation_mm=float(deformation))
    return weak, conds


def phantom_pair(seed: int, kind, spacing_mm: float, weak_relief: bool, conditions: dict):
    """The phantom's surface and its two scans (the streams of ``simulate_finger``)."""
    from core.phantom import simulate as sim
    from core.phantom.scan import simulate_scan

    surface, rngs = sim.phantom_surface(int(seed), FingerKind(kind), weak_relief=weak_relief)
    scans = [simulate_scan(surface, rngs[name], name=name, spacing_mm=spacing_mm, conditions=conditions[name])
             for name in ("scan-left", "scan-right")]
    return surface, scans


def _reference_seconds(cloud) -> tuple[float, float]:
    """Wall and CPU seconds of one generic view (local depth, visualisation, unwrapping) of a scan:
    the speed reference measured in the same run."""
    from core.views import generic_view

    t0, c0 = time.perf_counter(), time.process_time()
    generic_view(cloud)
    return time.perf_counter() - t0, time.process_time() - c0


def rms_to_truth(transform, left, right) -> float:
    """RMS distance (mm) between the right scan's points placed by ``transform`` (right -> left
    scan frame) and by the truth (the two scans' true poses)."""
    from core.fusion import transforms

    truth = left.pose @ right.pose.inverse()
    p = right.cloud.points
    diff = transforms.apply(transform, p) - transforms.apply(truth, p)
    return float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))))


def measure_pair(surface, left, right, params: FusionParams, *, area: bool = True) -> dict:
    """Fuse one genuine pair and measure it against the truth (see the module docstring)."""
    from core.fusion import fuse, transforms

    ref_wall, ref_cpu = _reference_seconds(left.cloud)
    t0, c0 = time.perf_counter(), time.process_time()
    res = fuse(left.cloud, right.cloud, params)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    truth = left.pose @ right.pose.inverse()
    fig = {"fused": res.ok, "reason": res.reason, "method": res.method, "inliers": res.inliers,
           "correspondences": res.correspondences, "seconds": wall, "cpu_seconds": cpu,
           "reference_seconds": ref_wall, "reference_cpu_seconds": ref_cpu,
           "stage_seconds": dict(res.stage_seconds), "points": [len(left.cloud), len(right.cloud)],
           "noise_mm": [left.noise_mm, right.noise_mm],
           "attempts": [c.to_dict() for c in res.diagnostics.attempts]}
    if res.transform is not None:
        fig["rms_to_truth_mm"] = rms_to_truth(res.transform, left, right)
        rel = Rotation.from_matrix(res.transform.rotation @ truth.rotation.T)
        fig["rotation_err_deg"] = float(np.degrees(rel.magnitude()))
    if not res.ok:
        return fig
    fig["depth_discrepancy_mm"] = res.fusion_error_mm
    fig["residual_rms_mm"] = res.residual_rms_mm
    fig["ridge_correlation"] = res.checks.ridge_correlation
    fig["minutia_inliers"] = res.checks.inliers
    fig["fit_inliers"], fig["fit_pairs"] = res.checks.fit_inliers, res.checks.fit_pairs
    fig["mosaicked"] = res.mosaicked
    fused = res.fused
    pick = np.random.default_rng(0).permutation(len(fused))[:SURFACE_SAMPLE]
    loc = surface.locate(transforms.apply(left.pose.inverse(), fused.points[pick]))
    on = loc.on_surface
    fig["double_layer_points"] = int(np.count_nonzero(np.abs(loc.distance_mm[on]) > DOUBLE_LAYER_MM))
    fig["surface_points"] = int(on.sum())
    fig["source_counts"] = np.bincount(fused.attributes["source"], minlength=3).tolist()
    if area:
        fig.update(_areas(res, left, right))
    return fig


def _areas(res, left, right) -> dict:
    """Rolled-image areas of the fused cloud and of each scan about the same axis (mm^2)."""
    from core.fusion import transforms
    from core.fusion.rolled import rolled_unwrap

    d = res.diagnostics
    fused = res.fused
    rolled = rolled_unwrap(fused.points, fused.normals, fused.attributes["depth"].astype(float), d.mosaic_pose)
    dl, dr = d.left.rendering.depth, d.right.rendering.depth
    a_l = rolled_unwrap(left.cloud.points, dl.normals, dl.depth, d.mosaic_pose, frame=rolled.frame).area_mm2
    a_r = rolled_unwrap(transforms.apply(res.transform, right.cloud.points),
                        transforms.rotate(res.transform, dr.normals), dr.depth, d.mosaic_pose,
                        frame=rolled.frame).area_mm2
    px = (MM_PER_INCH / d.left.rendering.unwrapped.image.ppi) ** 2
    g_l = float(d.left.rendering.unwrapped.image.foreground.sum()) * px
    g_r = float(d.right.rendering.unwrapped.image.foreground.sum()) * px
    return {"area_fused_mm2": rolled.area_mm2, "area_scans_mm2": [a_l, a_r],
            "area_scans_generic_mm2": [g_l, g_r], "area_gain": rolled.area_mm2 / max(a_l, a_r),
            "area_gain_vs_generic": rolled.area_mm2 / max(g_l, g_r)}


def _median(values) -> float:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.median(vals)) if vals else float("nan")


def run(args, progress) -> dict:
    """Fuse every genuine pair, then the impostor pairs; medians and counts (see docs/pipeline/fusion.md)."""
    from core.fusion import FusionParams
    from core.phantom.simulate import FULL, SMALL

    spacing = (FULL if args.profile == "full" else SMALL).scan_spacing_mm
    params = FusionParams()
    pairs, labels, clouds = [], [], []
    for k, (seed, kind) in enumerate(phantom_cases(args, progress)):
        weak, conds = pair_conditions(k, args.hard, args.hard_mode, args.deformation)
        surface, (left, right) = phantom_pair(seed, kind, spacing, weak, conds)
        fig = measure_pair(surface, left, right, params, area=not args.no_area)
        fig["weak_relief"] = weak
        fig["deformation_mm"] = conds["scan-right"].deformation_mm
        fig["success"] = bool(fig["fused"] and fig.get("rms_to_truth_mm", np.inf) <= SUCCESS_RMS_MM)
        progress(f"  {'fused' if fig['fused'] else 'NOT fused'} by {fig['method']}: rms to truth "
                 f"{fig.get('rms_to_truth_mm', float('nan')):.4f} mm, depth discrepancy "
                 f"{fig.get('depth_discrepancy_mm', float('nan')):.4f} mm, {fig['seconds']:.2f} s"
                 + (f" ({fig['reason']})" if fig["reason"] else ""))
        pairs.append(fig)
        labels.append(f"{seed}:{kind.value}")
        clouds.append((left.cloud, right.cloud))
    impostors = _impostors(clouds, labels, params, args.impostors, progress)
    return _summary(pairs, labels, impostors, args)


def _impostors(clouds, labels, params, count: int, progress) -> list[dict]:
    """Fuse the left scan of phantom k with the right scan of phantom k + offset."""
    from core.fusion import fuse

    n = len(clouds)
    chosen = []
    for off in _IMPOSTOR_OFFSETS:
        if off % n == 0:
            continue
        chosen += [(k, (k + off) % n) for k in range(n)]
    seen, out = set(), []
    for a, b in chosen:
        if len(out) >= count:
            break
        if (a, b) in seen:
            continue
        seen.add((a, b))
        res = fuse(clouds[a][0], clouds[b][1], params)
        attempts = [c.to_dict() for c in res.diagnostics.attempts]
        out.append({"left": labels[a], "right": labels[b], "fused": res.ok, "reason": res.reason,
                    "correspondences": res.correspondences,
                    "max_ridge_correlation": max((c["ridge_correlation"] for c in attempts
                                                  if np.isfinite(c["ridge_correlation"])), default=float("nan")),
                    "max_minutia_inliers": max((c["inliers"] for c in attempts), default=0),
                    "max_block_inliers": max((c["fit_inliers"] for c in attempts if c["method"] != "minutiae"),
                                             default=0),
                    "max_block_fraction": max((c["fit_inliers"] / c["fit_pairs"] for c in attempts
                                               if c["method"] != "minutiae" and c["fit_pairs"]), default=0.0),
                    "attempts": attempts})
        progress(f"impostor {labels[a]} x {labels[b]}: {'FUSED' if res.ok else 'declined'}; "
                 f"best ridge correlation {out[-1]['max_ridge_correlation']:.3f}")
    return out


def _summary(pairs: list[dict], labels: list[str], impostors: list[dict], args) -> dict:
    ok = [p for p in pairs if p["success"]]
    fused = [p for p in pairs if p["fused"]]
    far = sum(p.get("double_layer_points", 0) for p in fused)
    checked = sum(p.get("surface_points", 0) for p in fused)
    stage_names = list(pairs[0]["stage_seconds"]) if pairs else []
    seconds = [p["seconds"] for p in pairs]
    ratio = [p["seconds"] / p["reference_seconds"] for p in pairs if p["reference_seconds"] > 0]
    genuine_corr = [p["ridge_correlation"] for p in fused]
    out = {
        "pairs": len(pairs),
        "hard": bool(args.hard), "hard_mode": args.hard_mode if args.hard else None,
        "success_rate": len(ok) / len(pairs) if pairs else float("nan"),
        "depth_discrepancy_mm_median": _median(p.get("depth_discrepancy_mm") for p in ok),
        "rms_to_truth_mm_median": _median(p.get("rms_to_truth_mm") for p in ok),
        "rotation_err_deg_median": _median(p.get("rotation_err_deg") for p in ok),
        "fallback_used": sum(1 for p in fused if p["method"] != "minutiae"),
        "double_layer_fraction": far / checked if checked else float("nan"),
        "area_gain": _median(p.get("area_gain") for p in ok),
        "area_gain_vs_generic": _median(p.get("area_gain_vs_generic") for p in ok),
        "seconds_median": _median(seconds),
        "stage_seconds": {s: _median(p["stage_seconds"][s] for p in pairs) for s in stage_names},
        "cpu_seconds_median": _median(p["cpu_seconds"] for p in pairs),
        "reference_seconds_median": _median(p["reference_seconds"] for p in pairs),
        "seconds_over_reference_median": _median(ratio),
        "points_median": _median(np.mean(p["points"]) for p in pairs),
        "impostor_pairs": len(impostors),
        "impostor_pairs_fused": sum(1 for i in impostors if i["fused"]),
        "margins": {
            "genuine_ridge_correlation_min": min(genuine_corr) if genuine_corr else float("nan"),
            "impostor_ridge_correlation_max": max((i["max_ridge_correlation"] for i in impostors
                                                   if np.isfinite(i["max_ridge_correlation"])), default=float("nan")),
            "genuine_minutia_inliers_min": min((p["minutia_inliers"] for p in fused if p["method"] == "minutiae"),
                                               default=0),
            "impostor_minutia_inliers_max": max((i["max_minutia_inliers"] for i in impostors), default=0),
            "genuine_block_inliers_min": min((p["fit_inliers"] for p in fused if p["method"] != "minutiae"),
                                             default=None),
            "genuine_block_fraction_min": min((p["fit_inliers"] / max(p["fit_pairs"], 1) for p in fused
                                               if p["method"] != "minutiae"), default=None),
            "impostor_block_inliers_max": max((i["max_block_inliers"] for i in impostors), default=0),
            "impostor_block_fraction_max": max((i["max_block_fraction"] for i in impostors), default=0.0),
        },
        "methods": {m: sum(1 for p in fused if p["method"] == m) for m in sorted({p["method"] for p in fused})},
        "failures": [{"pair": lab, "reason": p["reason"] or f"rms to truth {p.get('rms_to_truth_mm'):.3f} mm"}
                     for lab, p in zip(labels, pairs) if not p["success"]],
        "impostors_fused": [f"{i['left']} x {i['right']}" for i in impostors if i["fused"]],
        "per_pair": {lab: {k: p.get(k) for k in ("method", "fused", "success", "rms_to_truth_mm",
                                                  "depth_discrepancy_mm", "rotation_err_deg", "area_gain",
                                                  "ridge_correlation", "inliers", "seconds", "cpu_seconds",
                                                  "weak_relief", "noise_mm")}
                     for lab, p in zip(labels, pairs)},
    }
    return out
