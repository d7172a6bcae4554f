"""``fpstation eval contactless``: phone photos registered to the 3D finger, measured on phantoms.

Per phantom finger: its 3D cloud (the two scans fused by their true poses, or by the fusion
stage), its three photos (default or ``--hard`` conditions) and its FTIR rolling sequence. Each
photo's camera is estimated and compared with the truth; its bridged image and its preprocessed
raw photo are matched against the contact frames; photos of the next finger are offered as
impostors.
"""
from __future__ import annotations

import time

import numpy as np

from core.finger import FingerKind
from station.evaluation import phantom_cases

NAME = "contactless"
HELP = ("register phantom phone photos to the 3D finger: camera accuracy against truth, bridged "
        "vs raw photos against contact frames, impostor photos, times")
CLOUDS = ("truth-fused", "fused")
#: Contact frames simulated per finger (the rolling sequence's sampled frames are 8).
CONTACT_FRAMES = 8


def add_arguments(parser) -> None:
    parser.add_argument("--hard", action="store_true",
                        help="photos as hard as real ones (core.phantom.photo.HARD_PHOTOS: wide "
                             "distorted lens, JPEG 60, about half of six troubles each)")
    parser.add_argument("--hard-all", action="store_true",
                        help="all six troubles in every photo (HARD_ALL_PHOTOS, the worst case)")
    parser.add_argument("--wide-lens", action="store_true",
                        help="default photos through a camera that is not a pinhole "
                             "(WIDE_LENS_PHOTOS: the hard photos' wide lens with barrel distortion only)")
    parser.add_argument("--cloud", choices=CLOUDS, default="truth-fused",
                        help="3D finger: the scans fused by their true poses (default) or by the "
                             "fusion stage")
    parser.add_argument("--profile", choices=("full", "small"), default="full",
                        help="phantom resolution (default full: 0.033 mm scans, 1200x1600 photos)")
    parser.add_argument("--model", default="constrained",
                        choices=("dlt", "constrained", "constrained-radial"),
                        help="camera model (default constrained: a phone camera, 7 parameters)")
    parser.add_argument("--no-dense", action="store_true",
                        help="minutiae only (the paper's method): no dense ridge refinement")
    parser.add_argument("--calibrated", action="store_true",
                        help="also register each photo with its true focal length (the calibrated "
                             "PnP variant) and report it beside")
    parser.add_argument("--no-impostors", action="store_true", help="skip the impostor photos")
    parser.add_argument("--no-contact", action="store_true",
                        help="skip the contact comparisons (bridge gain, EERs)")


# ------------------------------------------------------------------------------------ phantoms

def _photo_set(args):
    """The photo conditions asked for: False (default), True (--hard), "all", "lens"."""
    if getattr(args, "hard_all", False):
        return "all"
    if getattr(args, "wide_lens", False):
        return "lens"
    return bool(getattr(args, "hard", False))


def phantom_finger(seed: int, kind, *, profile: str = "full", hard: bool | str = False,
                   cloud: str = "truth-fused", contact: bool = True) -> dict:
    """One phantom finger's 3D cloud, photos and contact frames (only what this stage uses).

    The photos and scans are those of :func:`core.phantom.simulate.simulate_finger` (same part
    generators); the contact roll is simulated with :data:`CONTACT_FRAMES` frames.

    Returns
    -------
    dict with ``surface``, ``cloud`` (PointCloud, finger frame), ``photos`` (SimulatedPhoto),
    ``contact`` (list of (H, W) uint8 frames at 500 ppi) and ``fused`` (figures of the fusion).
    """
    from core.phantom import simulate as sim
    from core.phantom.contact import simulate_rolling
    from core.phantom.photo import HARD_ALL_PHOTOS, HARD_PHOTOS, PHOTO_VIEWS, WIDE_LENS_PHOTOS, simulate_photo
    from core.phantom.scan import SCAN_SIDES, simulate_scan
    from core.pointcloud import PointCloud

    prof = sim.FULL if profile == "full" else sim.SMALL
    surface, rngs = sim.phantom_surface(int(seed), FingerKind(kind))
    scans = [simulate_scan(surface, rngs[n], name=n, spacing_mm=prof.scan_spacing_mm) for n in SCAN_SIDES]
    if cloud == "truth-fused":
        pts = np.concatenate([s.pose.inverse().apply(s.cloud.points) for s in scans])
        fused = PointCloud(pts)
    else:
        fused = _fused_cloud(scans)
    conditions = {"all": HARD_ALL_PHOTOS, "lens": WIDE_LENS_PHOTOS}.get(hard, HARD_PHOTOS if hard else None)
    photos = [simulate_photo(surface, rngs[n], name=n, size=prof.photo_size, conditions=conditions)
              for n in PHOTO_VIEWS]
    frames = []
    if contact:
        seq = simulate_rolling(surface, rngs["contact"], n_frames=CONTACT_FRAMES, size_px=prof.contact_size_px,
                               coarse_spacing_mm=prof.contact_coarse_mm, n_sampled=CONTACT_FRAMES)
        frames = [seq.frames[i] for i in seq.sampled]
    return {"surface": surface, "cloud": fused, "photos": photos, "contact": frames}


def _fused_cloud(scans):
    """The fusion stage's cloud in the finger frame (:func:`station.evaluation._fused.
    fused_in_finger_frame`), so that the photos' truth applies; where the scans were not fused,
    the left scan alone (as the pipeline stage does)."""
    from core.pointcloud import PointCloud
    from station.evaluation._fused import fused_in_finger_frame

    left, right = scans                       # SCAN_SIDES order: scan-left, scan-right
    _result, points = fused_in_finger_frame(left, right)
    if points is None:
        points = left.pose.inverse().apply(np.asarray(left.cloud.points))
    return PointCloud(points)


# ------------------------------------------------------------------------------------- figures

def true_minutia_errors(reg, photo, surface) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection errors of the photo's visible true 3D minutiae under a registered camera:
    (N,) pixels and (N,) local ridge periods (the true period at each minutia magnified by
    f / depth)."""
    from core.register.contactless import camera_errors

    m = surface.minutiae_3d()
    vis = np.asarray(photo.minutiae_visible, bool)
    err = camera_errors(reg.camera, photo.minutiae_px[vis], m.positions[vis])
    depth = (photo.pose.apply(m.positions[vis]))[:, 2] * -1.0
    period_mm = float(np.median(surface.pattern.period_mm))
    return err, err / (photo.K[0, 0] * period_mm / depth)


def truth_errors(reg, photo, surface) -> dict:
    """Errors of a registered camera against the phantom's truth.

    Returns reprojection of the visible true 3D minutiae (pixels and local ridge periods:
    :func:`true_minutia_errors`), relative focal error and rotation error.
    """
    from core.phantom.photo import CV_FROM_SENSOR
    from core.register import camera as cam

    err, err_periods = true_minutia_errors(reg, photo, surface)
    c = reg.camera
    f_est = float(np.sqrt(c.focal_px[0] * c.focal_px[1]))
    R_true = CV_FROM_SENSOR @ photo.pose.rotation
    return {"reproj_px": float(np.median(err)) if len(err) else float("inf"),
            "reproj_ridges": float(np.median(err_periods)) if len(err) else float("inf"),
            "focal_rel_err": abs(f_est - photo.K[0, 0]) / photo.K[0, 0],
            "rotation_err_deg": cam.rotation_error_deg(c.R, R_true)}


def _template(image):
    from core.minutiae import build_template, get_extractor

    res = get_extractor("fpstation").extract(image)
    return build_template(res.minutiae, ppi=image.ppi), len(res.minutiae)


def _median(values) -> float:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def run(args, progress) -> dict:
    from core.image import FingerImage, ImageModality
    from core.minutiae.match import match
    from core.minutiae.metrics import eer
    from core.register.contactless import RegistrationParams, register_photo
    from core.register.finger3d import prepare_reference

    params = RegistrationParams(model=args.model, dense_rounds=0 if args.no_dense else RegistrationParams.dense_rounds,
                                flow_fallback=not args.no_dense)
    fingers, photos, impostors = [], [], []
    pending = None                     # the previous finger's photos, waiting to be impostors

    def impostor_round(prev, other):
        for ph in prev["photos"]:
            reg = register_photo(ph.rgb, other["ref"], params=params, bridge=False)
            impostors.append({"seed": prev["seed"], "against": other["seed"], "photo": ph.name,
                              "registered": bool(reg.registered), "reason": reg.reason,
                              "inliers": reg.inliers, "checks": _check_values(reg)})
            progress(f"  impostor seed {prev['seed']} {ph.name} vs {other['seed']}: "
                     f"{'REGISTERED' if reg.registered else 'not registered'} ({reg.reason})")

    first = None
    for seed, kind in phantom_cases(args, progress):
        t0 = time.perf_counter()
        data = phantom_finger(seed, kind, profile=args.profile, hard=_photo_set(args),
                              cloud=args.cloud, contact=not args.no_contact)
        t_sim = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()
        ref = prepare_reference(data["cloud"])
        t_ref, c_ref = time.perf_counter() - t0, time.process_time() - c0
        contact_t = [_template(FingerImage(frame, ppi=500.0, modality=ImageModality.CONTACT))[0]
                     for frame in data["contact"]]
        fg = {"seed": seed, "kind": kind, "ref": ref, "contact": contact_t, "sim_s": t_sim,
              "reference_s": t_ref, "reference_cpu_s": c_ref}
        progress(f"  simulated in {t_sim:.1f} s, 3D reference in {t_ref:.1f} s "
                 f"({len(ref.minutiae)} minutiae with 3D points)")
        for ph in data["photos"]:
            photos.append(_register_one(fg, ph, data["surface"], params, register_photo, args, progress))
        here = {"seed": seed, "photos": data["photos"], "ref": ref}
        if not args.no_impostors:
            if pending is not None:
                impostor_round(pending, here)
                if pending is not first:
                    pending.clear()
            else:
                first = here
            pending = here
        fg.pop("ref")                  # the impostor round keeps what it needs in ``here``
        fingers.append(fg)
        del data
    if not args.no_impostors and pending is not None and first is not None and pending is not first:
        impostor_round(pending, first)
    out = _summary(photos, impostors, fingers, args)
    if not args.no_contact:
        out.update(_contact_figures(photos, fingers, match, eer, progress))
    out["per_photo"] = [{k: v for k, v in p.items() if not k.startswith("_")} for p in photos]
    out["impostors"] = impostors
    return out


class _Kept:
    """What the contact comparisons need of a registration (its two images), not its arrays."""

    def __init__(self, reg):
        self.bridged = reg.bridged
        self.raw = reg.preprocessed.image


def _check_values(reg) -> dict:
    return {k: v for k, (v, _, _) in reg.checks.items()}


def _register_one(fg, ph, surface, params, register_photo, args, progress) -> dict:
    from core.register.contactless import RegistrationParams

    t0, c0 = time.perf_counter(), time.process_time()
    reg = register_photo(ph.rgb, fg["ref"], params=params)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rec = {"seed": fg["seed"], "kind": fg["kind"].value, "photo": ph.name, "registered": bool(reg.registered),
           "reason": reg.reason, "inliers": reg.inliers, "seconds": wall, "cpu_seconds": cpu,
           "stage_seconds": dict(reg.timings), "stage_cpu_seconds": dict(reg.cpu_timings),
           "start": reg.dense.get("start"),
           "checks": _check_values(reg), "_reg": _Kept(reg)}
    if reg.camera is not None:
        rec.update(truth_errors(reg, ph, surface))
        rec["success"] = bool(reg.registered and rec["reproj_ridges"] <= 1.0)
    else:
        rec["success"] = False
    if args.calibrated:
        cal = register_photo(ph.rgb, fg["ref"], params=RegistrationParams(model="pnp", focal_px=float(ph.K[0, 0]),
                                                                           dense_rounds=params.dense_rounds),
                             bridge=False)
        rec["calibrated"] = {"registered": bool(cal.registered), "reason": cal.reason, "inliers": cal.inliers}
        if cal.camera is not None:
            rec["calibrated"].update(truth_errors(cal, ph, surface))
    progress(f"  seed {fg['seed']} {ph.name}: {'registered' if reg.registered else 'NOT registered'}"
             f" ({reg.reason or f'{reg.inliers} inliers'})"
             + (f", true reprojection {rec['reproj_ridges']:.2f} ridges, focal {rec['focal_rel_err']:.3f}"
                if reg.camera is not None else "") + f", {wall:.2f} s")
    return rec


def _summary(photos, impostors, fingers, args) -> dict:
    n = len(photos)
    reg = [p for p in photos if p["registered"]]
    wrong = [p for p in reg if not p["success"]]
    stages: dict[str, list] = {}
    stages_cpu: dict[str, list] = {}
    for p in photos:
        for k, v in p["stage_seconds"].items():
            stages.setdefault(k, []).append(v)
        for k, v in p["stage_cpu_seconds"].items():
            stages_cpu.setdefault(k, []).append(v)
    out = {
        "cloud": args.cloud, "hard": _photo_set(args), "model": args.model,
        "dense": not args.no_dense,
        "photos": n,
        "registered": len(reg),
        "success_rate": (sum(p["success"] for p in photos) / n) if n else float("nan"),
        "wrong_registered": len(wrong),
        "reproj_err_px_median": _median(p.get("reproj_px") for p in reg),
        "reproj_err_ridges_median": _median(p.get("reproj_ridges") for p in reg),
        "focal_rel_err_median": _median(p.get("focal_rel_err") for p in reg),
        "rotation_err_deg_median": _median(p.get("rotation_err_deg") for p in reg),
        "inliers_median": _median(p["inliers"] for p in reg),
        "seconds_median": _median(p["seconds"] for p in photos),
        "cpu_seconds_median": _median(p["cpu_seconds"] for p in photos),
        "stage_seconds": {k: float(np.median(v)) for k, v in stages.items()},
        "stage_cpu_seconds": {k: float(np.median(v)) for k, v in stages_cpu.items()},
        "reference_seconds_median": _median(f["reference_s"] for f in fingers),
        "reference_cpu_seconds_median": _median(f["reference_cpu_s"] for f in fingers),
        "photo_over_reference_cpu": (_median(p["cpu_seconds"] for p in photos)
                                     / max(_median(f["reference_cpu_s"] for f in fingers), 1e-9)),
        "impostor_photos": len(impostors),
        "impostor_registered": sum(1 for i in impostors if i["registered"]),
        "failure_reasons": sorted({p["reason"] for p in photos if not p["registered"]}),
        "margins": _margins(photos, impostors),
    }
    if args.calibrated:
        cal = [p["calibrated"] for p in photos if "calibrated" in p]
        creg = [c for c in cal if c["registered"]]
        out["calibrated"] = {
            "registered": len(creg),
            "success_rate": (sum(1 for c in creg if c.get("reproj_ridges", 9) <= 1.0) / n) if n else float("nan"),
            "reproj_err_ridges_median": _median(c.get("reproj_ridges") for c in creg),
            "rotation_err_deg_median": _median(c.get("rotation_err_deg") for c in creg)}
    return out


def _margins(photos, impostors) -> dict:
    """How far accepted genuine photos and impostors are from each threshold: the worst accepted
    genuine photo, and the best impostor among those that pass every *other* check (the one
    this check alone keeps out), and the best impostor overall."""
    from core.register.contactless import DEFAULT_PARAMS

    limits = {"inliers": (DEFAULT_PARAMS.min_inliers, True),
              "reprojection_error_periods": (DEFAULT_PARAMS.max_error_periods, False),
              "ridge_correlation": (DEFAULT_PARAMS.min_ridge_correlation, True),
              "ridge_agreement": (DEFAULT_PARAMS.min_ridge_agreement, True)}

    def passes(checks, name):
        lim, higher = limits[name]
        v = checks.get(name)
        return v is not None and ((v >= lim) if higher else (v <= lim))

    out = {}
    gen = [p["checks"] for p in photos if p["registered"]]
    imp = [i["checks"] for i in impostors]
    for name, (limit, higher) in limits.items():
        pick = max if higher else min
        g = [c[name] for c in gen if name in c]
        alone = [c[name] for c in imp if name in c and all(passes(c, o) for o in limits if o != name)]
        every = [c[name] for c in imp if name in c]
        out[name] = {"limit": limit,
                     "genuine_registered_worst": (min(g) if higher else max(g)) if g else None,
                     "impostor_best_passing_the_others": pick(alone) if alone else None,
                     "impostor_best": pick(every) if every else None}
    return out


def _contact_figures(photos, fingers, match, eer, progress) -> dict:
    """Bridged and raw photos against contact frames: bridge gain, EERs (registered photos)."""
    by_seed = {f["seed"]: f for f in fingers}
    gain, gen_b, gen_r, imp_b, imp_r = [], [], [], [], []
    for p in photos:
        reg = p["_reg"]
        if not p["registered"] or reg.bridged is None:
            continue
        tb, nb = _template(reg.bridged.image)
        tr, nr = _template(reg.raw)
        p["bridged_minutiae"], p["raw_minutiae"] = nb, nr
        scores = {}
        for seed, f in by_seed.items():
            sb = max((match(tb, c, correspondences=False).score for c in f["contact"]), default=0.0)
            sr = max((match(tr, c, correspondences=False).score for c in f["contact"]), default=0.0)
            scores[seed] = (sb, sr)
        sb, sr = scores[p["seed"]]
        p["score_bridged"], p["score_raw"] = sb, sr
        gain.append(sb > sr)
        gen_b.append(sb)
        gen_r.append(sr)
        for seed, (ib, ir) in scores.items():
            if seed != p["seed"]:
                imp_b.append(ib)
                imp_r.append(ir)
    have_imp = len(imp_b) > 0 and len(gen_b) > 0
    return {
        "bridge_gain_fraction": float(np.mean(gain)) if gain else float("nan"),
        "eer_bridged_vs_contact": float(eer(gen_b, imp_b)) if have_imp else float("nan"),
        "eer_raw_vs_contact": float(eer(gen_r, imp_r)) if have_imp else float("nan"),
        "score_bridged_median": _median(gen_b), "score_raw_median": _median(gen_r),
        "impostor_score_bridged_max": max(imp_b) if imp_b else float("nan"),
        "impostor_score_raw_max": max(imp_r) if imp_r else float("nan"),
        "contact_comparisons": {"genuine": len(gen_b), "impostor": len(imp_b)},
    }
