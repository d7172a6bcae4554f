"""``fpstation eval contact``: contact registration (pose-aware unwrapping) measured on phantoms.

Each phantom's 3D gallery (two scans placed by their true poses, fused, or one scan) against the
eight frames chosen from its rolling sequence; impostors are the frames of the other phantoms.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.finger import FingerKind
from core.image import FingerImage, ImageModality
from core.minutiae import build_template, get_extractor
from core.minutiae.metrics import eer
from core.pointcloud import PointCloud
from core.pose import Pose
from core.register.contact import (STAGES, ContactParams, ContactRegistration, as_contact_print,
                                   extract_impression, register_contact)
from core.register.gallery import GalleryFinger, prepare_gallery
from core.register.pose_gallery import best_pose_score, build_pose_gallery, contact_poses
from core.register.rolling import choose_frames
from core.register.scaled_ortho import rotation_error_deg
from core.visualize import LocalDepth, local_depth
from station.evaluation import phantom_cases

NAME = "contact"
HELP = ("register phantom contact frames against their 3D finger (pose-aware unwrapping): "
        "scores, EERs, pose error, deformation, stage times, impostors")
CLOUDS = ("truth-fused", "fused", "single")


def add_arguments(parser) -> None:
    """Options of the stage besides the common --seed, --n, --kind, --json."""
    parser.add_argument("--cloud", choices=CLOUDS, default="truth-fused",
                        help="gallery: the two scans placed by their true poses (truth-fused), "
                             "fused by the fusion stage (fused), or the left scan alone (single)")
    parser.add_argument("--realistic", action="store_true",
                        help="contact frames with the realistic mix of skin and sensor conditions")
    parser.add_argument("--contact-model", choices=("arclength", "elastic"), default="arclength",
                        help="contact simulator: arc-length flattening (default) or the elastic model")
    parser.add_argument("--frames", type=int, default=None,
                        help="frames of each rolling sequence (default: the full profile's, 80)")
    parser.add_argument("--spacing", type=float, default=None,
                        help="scanner grid pitch, mm (default: the full profile's, 0.033)")
    parser.add_argument("--pose-gallery", type=int, default=9,
                        help="poses of the pose-conditioned gallery (default 9, rolls -60..60)")
    parser.add_argument("--no-boundary-term", action="store_true",
                        help="estimate the pose with the paper's objective alone (no contact-"
                             "boundary term), for comparison")
    parser.add_argument("--impostors", type=int, default=None,
                        help="other fingers each impression is offered to as an impostor "
                             "(default: all; K takes the K fingers after its own, cyclically)")
    parser.add_argument("--save-images", type=Path, default=None,
                        help="write impressions, generic and pose-aware images (PNG) and "
                             "index.json there (for benchmarks/contact_peer.py)")


# ---------------------------------------------------------------------------- phantoms

@dataclass(frozen=True, eq=False)
class ChosenFrames:
    """What the evaluation keeps of a rolling sequence: the chosen frames and the truth of
    every frame (the whole sequence is 80 frames of 640 x 640 and masks: 70 MB a finger).

    Attributes
    ----------
    frames, masks, uw_maps : dict frame index -> (H, W) image, contact mask, (H, W, 2) skin map.
    poses : tuple of every frame's Pose (finger -> platen); roll_deg : (F,) degrees.
    ppi : resolution.
    """

    frames: dict
    masks: dict
    uw_maps: dict
    poses: tuple
    roll_deg: np.ndarray
    ppi: float


@dataclass(frozen=True, eq=False)
class Case:
    """One phantom finger of the evaluation.

    Attributes
    ----------
    seed, kind : the phantom.
    gallery : GalleryFinger of its 3D cloud.
    to_cloud : Pose finger frame -> cloud frame (identity for truth-fused).
    sequence : ChosenFrames of its rolling sequence.
    frames : (8,) chosen frame indices.
    """

    seed: int
    kind: FingerKind
    gallery: GalleryFinger
    to_cloud: Pose
    sequence: ChosenFrames
    frames: np.ndarray


@dataclass(frozen=True)
class Outcome:
    """The figures the evaluation keeps of one registration (the registration itself, with its
    images, is dropped: 3000 impostor registrations would not fit in memory)."""

    registered: bool
    reason: str | None
    score_generic: float
    score_pose_aware: float
    inliers: int
    pose_inliers: int
    residual_px: float
    rounds: int
    deformation_generic: float
    deformation_pose_aware: float
    stage_seconds: dict
    stage_cpu_seconds: dict
    matched: int = 0
    log10_nfa: float = float("nan")
    chance_expected: float = float("nan")

    @classmethod
    def of(cls, reg: ContactRegistration) -> "Outcome":
        ch = reg.chance
        return cls(reg.registered, reg.reason, reg.score_generic, reg.score_pose_aware,
                   reg.inliers, reg.pose_inliers, reg.residual_px, len(reg.rounds),
                   reg.deformation_generic.mean_mm, reg.deformation_pose_aware.mean_mm,
                   dict(reg.stage_seconds), dict(reg.stage_cpu_seconds), reg.matched,
                   float("nan") if ch is None else ch.log10_nfa,
                   float("nan") if ch is None else ch.expected)


def gallery_cloud(scans, mode: str) -> tuple[PointCloud, LocalDepth, Pose, tuple[float, float]]:
    """The gallery cloud of a phantom: ``truth-fused`` puts both scans in the finger frame by
    their true poses (local depth computed per scan in its own frame, then carried);
    ``single`` is the left scan in its scanner frame; ``fused`` is the fusion stage's cloud
    (:func:`core.fusion.fuse`, in the left scan's frame), or the left scan where the scans were
    not fused (as the pipeline stage does).

    Returns
    -------
    (PointCloud, LocalDepth, Pose finger -> cloud frame, (wall, CPU) seconds of the depth)
    """
    t0, c0 = time.perf_counter(), time.process_time()
    if mode in ("single", "fused"):
        cloud = scans[0].cloud
        if mode == "fused":
            from core.fusion import fuse

            fused = fuse(scans[0].cloud, scans[1].cloud).fused
            cloud = fused if fused is not None else cloud
            t0, c0 = time.perf_counter(), time.process_time()       # the depth's time only
        ld = local_depth(cloud)
        return cloud, ld, scans[0].pose, (time.perf_counter() - t0, time.process_time() - c0)
    if mode != "truth-fused":
        raise ValueError(mode)
    pts, parts = [], []
    for scan in scans:
        inv = scan.pose.inverse()
        pts.append(inv.apply(scan.cloud.points))
        parts.append(local_depth(scan.cloud).transformed(inv))
    depth = LocalDepth(np.concatenate([d.depth for d in parts]), np.concatenate([d.normals for d in parts]),
                       None, np.concatenate([d.counts for d in parts]),
                       np.concatenate([d.valid for d in parts]), parts[0].radius_mm, parts[0].method)
    return (PointCloud(np.concatenate(pts)), depth, Pose(),
            (time.perf_counter() - t0, time.process_time() - c0))


def build_case(seed: int, kind: FingerKind, args) -> Case:
    """Simulate one phantom (scans and rolling sequence only) and prepare its gallery."""
    from core.phantom import simulate as sim
    from core.phantom.conditions import realistic_conditions
    from core.phantom.contact import simulate_rolling
    from core.phantom.scan import simulate_scan

    surface, rngs = sim.phantom_surface(int(seed), kind)
    spacing = sim.FULL.scan_spacing_mm if args.spacing is None else float(args.spacing)
    scans = [simulate_scan(surface, rngs[name], name=name, spacing_mm=spacing)
             for name in ("scan-left", "scan-right")]
    cond = realistic_conditions(rngs["contact-conditions"]) if args.realistic else None
    n_frames = sim.FULL.contact_frames if args.frames is None else int(args.frames)
    seq = simulate_rolling(surface, rngs["contact"], n_frames=n_frames, conditions=cond,
                           contact_model=args.contact_model, keep_all_uw=True)
    cloud, depth, to_cloud, spent = gallery_cloud(scans, args.cloud)
    gallery = prepare_gallery(cloud, depth=depth, depth_seconds=spent)
    chosen = choose_frames(seq.frames, 8, seq.ppi).indices
    keep = [int(i) for i in chosen]
    frames = ChosenFrames({i: seq.frames[i] for i in keep}, {i: seq.masks[i] for i in keep},
                          {i: seq.uw_maps[i] for i in keep if i in seq.uw_maps}, seq.poses,
                          seq.roll_deg, seq.ppi)
    return Case(int(seed), kind, gallery, to_cloud, frames, chosen)


# ---------------------------------------------------------------------------- figures

def _median(values) -> float:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return float(np.median(v)) if len(v) else float("nan")


def _pct(values, q) -> float:
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    return float(np.percentile(v, q)) if len(v) else float("nan")


def impostor_fingers(ci: int, n: int, k: int | None) -> list[int]:
    """The fingers an impression of finger ``ci`` is offered to as an impostor: all others, or
    the ``k`` that follow it cyclically (every finger is then offered to as often)."""
    if k is None or k >= n - 1:
        return [cj for cj in range(n) if cj != ci]
    return [(ci + 1 + j) % n for j in range(max(0, int(k)))]


def pose_aware_score(reg) -> float:
    """The score a deployment would use: the pose-aware one when registered, else the
    generic one (the station falls back to the generic image)."""
    return reg.score_pose_aware if reg.registered else reg.score_generic


def run(args, progress) -> dict:
    t_start = time.perf_counter()
    ex = get_extractor("fpstation", keep_maps=True)
    params = ContactParams(boundary_term=not getattr(args, "no_boundary_term", False))
    cases: list[Case] = []
    queries = []                   # (case index, frame, FingerImage, extraction, template)
    for seed, kind in phantom_cases(args, progress):
        case = build_case(seed, kind, args)
        cases.append(case)
        for i in case.frames:
            img = FingerImage(case.sequence.frames[int(i)], ppi=case.sequence.ppi,
                              modality=ImageModality.CONTACT)
            # as the registration extracts it (minutiae and mask only)
            res = extract_impression(ex, img)
            tpl = build_template(res.minutiae, img.ppi) if res.minutiae else None
            queries.append((len(cases) - 1, int(i), img, res, tpl))
    progress(f"{len(cases)} fingers, {len(queries)} impressions; registering genuine pairs")

    genuine, failures, save = [], [], []
    for ci, frame, img, res, tpl in queries:
        case = cases[ci]
        # the genuine registration extracts the impression itself, so that its time counts
        reg = register_contact(case.gallery, img, params=params, extractor=ex)
        true_rot = case.sequence.poses[frame].rotation @ case.to_cloud.rotation.T
        err = rotation_error_deg(reg.pose.rotation, true_rot) if reg.registered else float("nan")
        genuine.append((ci, frame, Outcome.of(reg), err))
        if not reg.registered:
            failures.append({"seed": case.seed, "kind": case.kind.value, "frame": frame,
                             "roll_deg": float(case.sequence.roll_deg[frame]), "reason": reg.reason})
        if args.save_images is not None:
            save.append(_save(args.save_images, case, frame, img, reg))
    impostor = []
    n_imp = getattr(args, "impostors", None)
    for k, (ci, frame, img, res, tpl) in enumerate(queries):
        if k % 20 == 0:
            progress(f"impostors: impression {k + 1} of {len(queries)}")
        for cj in impostor_fingers(ci, len(cases), n_imp):
            impostor.append((ci, cj, Outcome.of(register_contact(
                cases[cj].gallery, img, params=params, extractor=ex, impression_extraction=res,
                impression_template=tpl))))
    progress(f"pose-conditioned gallery ({args.pose_gallery} poses per finger)")
    poses = contact_poses(n_roll=args.pose_gallery)
    views = [build_pose_gallery(c.gallery, [Pose(p.rotation @ c.to_cloud.rotation.T) for p in poses])
             for c in cases]
    pg_gen, pg_imp = [], []
    for ci, frame, img, res, tpl in queries:
        others = impostor_fingers(ci, len(cases), n_imp)
        if tpl is None:
            pg_gen.append(0.0)
            pg_imp.extend([0.0] * len(others))
            continue
        pg_gen.append(best_pose_score(views[ci], tpl)[0])
        pg_imp.extend(best_pose_score(views[cj], tpl)[0] for cj in others)

    if args.save_images is not None:
        (args.save_images / "index.json").write_text(json.dumps({"pairs": save}, indent=1))
    return _figures(args, cases, genuine, impostor, failures, pg_gen, pg_imp, t_start)


def _save(folder: Path, case: Case, frame: int, img: FingerImage, reg: ContactRegistration) -> dict:
    """Write one genuine pair's images (impression, generic, pose-aware; contact polarity)."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"seed{case.seed:03d}"
    gen = folder / f"{stem}-generic.png"
    if not gen.exists():
        cv2.imwrite(str(gen), as_contact_print(case.gallery.generic.unwrapped.image))
    imp = folder / f"{stem}-frame{frame:03d}-impression.png"
    cv2.imwrite(str(imp), img.pixels)
    pa = None
    if reg.registered:
        pa = folder / f"{stem}-frame{frame:03d}-pose-aware.png"
        cv2.imwrite(str(pa), reg.contact_image())
    return {"seed": case.seed, "frame": frame, "impression": imp.name, "generic": gen.name,
            "pose_aware": None if pa is None else pa.name, "registered": reg.registered,
            "score_generic": reg.score_generic, "score_pose_aware": reg.score_pose_aware}


def _figures(args, cases, genuine, impostor, failures, pg_gen, pg_imp, t_start) -> dict:
    regs = [g[2] for g in genuine]
    gen_g = np.array([r.score_generic for r in regs])
    gen_p = np.array([pose_aware_score(r) for r in regs])
    imp_g = np.array([r.score_generic for _, _, r in impostor])
    imp_p = np.array([pose_aware_score(r) for _, _, r in impostor])
    ok = [r for r in regs if r.registered]
    if not regs:
        return {"pairs": 0, "reason": "no impressions"}
    gain = gen_p - gen_g
    stages = {s: _median([r.stage_seconds[s] for r in regs if r.registered]) for s in STAGES}
    stages["general_unwrapping"] = _median([c.gallery.seconds["general_unwrapping"] for c in cases])
    total = [sum(r.stage_seconds[s] for s in STAGES) for r in ok]
    per_impression = [sum(r.stage_seconds[s] for s in STAGES[1:]) for r in ok]
    n_frames = max(1, len(regs) // max(1, len(cases)))
    amortised = [p + stages["general_unwrapping"] / n_frames for p in per_impression]
    gen_cpu = _median([c.gallery.cpu_seconds["general_unwrapping"] for c in cases])
    amortised_cpu = [sum(r.stage_cpu_seconds[s] for s in STAGES[1:]) + gen_cpu / n_frames
                     for r in ok]
    imp_reg = [r for _, _, r in impostor if r.registered]
    imp_detail = [{"seed": cases[ci].seed, "gallery_seed": cases[cj].seed, "inliers": r.inliers,
                   "matched": r.matched, "rms_px": r.residual_px, "log10_nfa": r.log10_nfa,
                   "chance_expected": r.chance_expected}
                  for ci, cj, r in impostor if r.registered]
    gen_nfa = [r.log10_nfa for r in ok]
    imp_nfa = [r.log10_nfa for _, _, r in impostor]
    return {
        "cloud": args.cloud, "contact_model": args.contact_model, "realistic": bool(args.realistic),
        "boundary_term": not getattr(args, "no_boundary_term", False),
        "fingers": len(cases), "pairs": len(regs), "registered": len(ok),
        "improved_fraction": float(np.mean(gen_p > gen_g)) if len(regs) else float("nan"),
        "improved_fraction_registered": float(np.mean([r.score_pose_aware > r.score_generic for r in ok]))
        if ok else float("nan"),
        "score_gain_median": float(np.median(gain)) if len(gain) else float("nan"),
        "score_generic_median": _median(gen_g), "score_pose_aware_median": _median(gen_p),
        "eer_generic": eer(gen_g, imp_g) if len(imp_g) else float("nan"),
        "eer_pose_aware": eer(gen_p, imp_p) if len(imp_p) else float("nan"),
        "eer_pose_gallery": eer(np.array(pg_gen), np.array(pg_imp)) if pg_imp else float("nan"),
        "pose_gallery_poses": int(args.pose_gallery),
        "pose_err_deg_median": _median([g[3] for g in genuine]),
        "pose_err_deg_p90": _pct([g[3] for g in genuine], 90),
        "deformation_mm_generic_median": _median([r.deformation_generic for r in ok]),
        "deformation_mm_pose_aware_median": _median([r.deformation_pose_aware for r in ok]),
        "failures": len(failures), "failure_reasons": failures,
        "stage_seconds": stages,
        "seconds_total_median": _median(total),
        "seconds_per_impression_median": _median(per_impression),
        "seconds_amortised_median": _median(amortised),
        "stage_cpu_seconds": {s: _median([r.stage_cpu_seconds[s] for r in ok]) for s in STAGES},
        "cpu_seconds_total_median": _median([sum(r.stage_cpu_seconds[s] for s in STAGES) for r in ok]),
        "cpu_seconds_amortised_median": _median(amortised_cpu),
        "impostor_queries": len(impostor), "impostor_registered": len(imp_reg),
        "impostor_registered_details": imp_detail,
        "impostors_per_impression": len(impostor) // max(1, len(regs)),
        "acceptance": {
            "genuine_inliers_min": int(min((r.inliers for r in ok), default=0)),
            "genuine_inliers_p5": _pct([r.inliers for r in ok], 5),
            "impostor_inliers_max": int(max((r.inliers for _, _, r in impostor), default=0)),
            "impostor_pose_inliers_max": int(max((r.pose_inliers for _, _, r in impostor), default=0)),
            "genuine_pose_inliers_min": int(min((r.pose_inliers for r in ok), default=0)),
            "genuine_rms_px_max": float(max((r.residual_px for r in ok), default=float("nan"))),
            "genuine_log10_nfa_max": float(max((v for v in gen_nfa if np.isfinite(v)),
                                               default=float("nan"))),
            "genuine_log10_nfa_p95": _pct(gen_nfa, 95),
            "impostor_log10_nfa_min": float(min((v for v in imp_nfa if np.isfinite(v)),
                                                default=float("nan"))),
            "impostor_log10_nfa_p5": _pct(imp_nfa, 5),
            "impostor_reasons": _reason_counts([r for _, _, r in impostor]),
        },
        "rounds_median": _median([r.rounds for r in ok]),
        "evaluation_seconds": time.perf_counter() - t_start,
    }


def _reason_counts(regs) -> dict:
    """How many registrations were declined at each step (first words of the reason)."""
    out: dict[str, int] = {}
    for r in regs:
        if r.registered:
            key = "registered"
        elif "agree on a pose" in r.reason:
            key = "pose"
        elif "final alignment" in r.reason:
            key = "final alignment"
        elif "minutiae (at least" in r.reason:
            key = "impression"
        else:
            key = "other"
        out[key] = out.get(key, 0) + 1
    return out
