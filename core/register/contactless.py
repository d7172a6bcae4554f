"""Contactless 2D-3D registration (paper: "Registration Between Contactless 2D and 3D Fingerprints").

A phone photo's camera P = K [R | t] from 2D-3D minutia pairs: MCC + spectral matching, RANSAC
over the normalised DLT, guided re-matching, E_g refinement, decomposition, acceptance checks;
then the 3D-guided unwrapping of the photo (core.register.bridge).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from core.errors import InputError
from core.minutia import angle_difference, direction_from_vector, minutiae_to_array
from core.minutiae import build_template, get_extractor
from core.minutiae.match import DEFAULT_MATCH, match
from core.minutiae.photo import PreprocessedPhoto, normalise_contrast, preprocess_photo
from core.register import camera as cam
from core.register.bridge import BridgedImage, bridge_photo, surface_to_photo
from core.register.coarse import align_flow, pseudo_pairs
from core.register.dense import DenseConstraints, dense_constraints
from core.register.finger3d import Reference3D

#: Camera models: the paper's free P ("dlt", 11 degrees of freedom); a phone camera (square
#: pixels, no skew, principal point at the image centre; focal length, R, t: 7) initialised by
#: the DLT ("constrained", the default); the same with the lens' radial distortion k1, k2
#: ("constrained-radial"); and the calibrated variant with a known focal length ("pnp").
MODELS = ("dlt", "constrained", "constrained-radial", "pnp")


@dataclass(frozen=True)
class RegistrationParams:
    """Parameters of :func:`register_photo` (lengths in ridge periods of the photo, T).

    Attributes
    ----------
    model : one of :data:`MODELS`.
    focal_px : known focal length (pixels) for ``model="pnp"`` (the station's configuration or
        the photo's EXIF focal length).
    hypotheses : RANSAC samples on the initial pairs (guided rounds use a quarter).
    initial_periods : inlier threshold on the initial (MCC) pairs.
    inlier_periods : inlier threshold once the camera is guided (and for the final error).
    guided_periods : search radius of guided matching, first round then later rounds.
    guided_angle_deg : largest direction difference of a guided pair.
    max_rounds : guided matching rounds (it stops earlier when the inliers stop growing).
    min_inliers : fewest inliers of an accepted camera.
    max_error_periods : largest median inlier reprojection error of an accepted camera.
    focal_range : accepted focal lengths, times the photo's long side.
    max_aspect_dev, max_skew : accepted |f_y / f_x - 1| and |skew| / f_x (the free DLT).
    distance_mm : accepted distances from the camera centre to the inliers' centroid.
    min_facing : fraction of inlier minutiae whose surface faces the camera.
    min_spread : the inliers' photo positions must spread over at least this fraction of the
        finger's extent in the photo (square root of the area ratio of their bounding boxes).
    dense_rounds : rounds of dense ridge alignment after the minutiae (0: minutiae only, the
        paper's method).
    dense_sigma_periods : the error (ridge periods) given to a dense constraint of correlation 1.
    coarse_rounds : most rounds of each coarse dense level.
    flow_fallback : when minutiae give no camera, start one from the ridge flow
        (:mod:`core.register.coarse`).
    min_ridge_correlation : the median block correlation of the bridged photo with the 3D
        image's ridges an accepted camera reaches (dense rounds only).
    min_ridge_agreement : the fraction of the photo's ridge blocks that line up with the 3D
        image's (shift below 0.15 ridge periods) for an accepted camera (dense rounds only).
    min_flow_score : the flow-field correlation a flow-started camera needs.
    typical_focal : focal length (times the long side) a flow-started camera holds until its
        ridges are aligned (phone main cameras: 0.7-0.9, 2x lenses 1.5-2).
    seed : of RANSAC's generator (results are deterministic).
    """

    model: str = "constrained"
    focal_px: float | None = None
    hypotheses: int = 1000
    initial_periods: float = 0.5
    inlier_periods: float = 0.6
    guided_periods: tuple[float, float] = (1.0, 0.8)
    guided_angle_deg: float = 40.0
    max_rounds: int = 6
    min_inliers: int = 10
    max_error_periods: float = 0.5
    focal_range: tuple[float, float] = (0.3, 6.0)
    max_aspect_dev: float = 0.1
    max_skew: float = 0.05
    distance_mm: tuple[float, float] = (10.0, 500.0)
    min_facing: float = 0.9
    min_spread: float = 0.3
    dense_rounds: int = 2
    coarse_rounds: int = 5
    flow_fallback: bool = True
    dense_sigma_periods: float = 0.08
    min_ridge_correlation: float = 0.3
    min_ridge_agreement: float = 0.6
    min_flow_score: float = 0.4
    typical_focal: float = 1.1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"unknown camera model {self.model!r}; use one of {MODELS}")
        if self.model == "pnp" and not (self.focal_px and self.focal_px > 0):
            raise InputError("the calibrated variant (pnp) needs the focal length in pixels")


DEFAULT_PARAMS = RegistrationParams()

#: Spectral matching between a photo and the unwrapped 3D image: the two differ by perspective
#: and by the curvature the unwrapping flattens, so pairs are compatible at larger distance
#: differences than between two prints (rho's distance sigmoid at 20 px instead of 5, and a
#: lower bar to join): on phantom photos this finds 19-23 pairs (18-21 right) where the
#: print setting finds 4 (all right), and 7-9 right pairs on hard photos where it finds 0-4.
PAIR_MATCH = replace(DEFAULT_MATCH, mu_rho=(20.0, np.pi / 12, np.pi / 12), tau_rho=(-0.4, -30.0, -30.0),
                     spectral_min_compat=0.2)


@dataclass(frozen=True, eq=False)
class ContactlessRegistration:
    """The registration of one photo to a 3D finger.

    Attributes
    ----------
    registered : True only when a camera passed every check (``checks``).
    reason : None when registered, else why not ("too few minutiae: 7 pairs", ...).
    camera : the estimated Camera (also for a rejected camera, to show; None when none was fitted).
    model : the camera model used.
    inliers : number of inlier 2D-3D pairs.
    pairs : (K, 2) int indices (photo minutia, 3D minutia) of the inliers.
    pairs_uv : (K, 2) photo pixels of the inlier photo minutiae; pairs_xyz : (K, 3) their 3D points.
    error_px : (K,) reprojection errors of the inliers (pixels).
    reprojection_error_px : median of ``error_px``; reprojection_error_periods : the same in
        photo ridge periods.
    period_px : the photo's ridge period (pixels).
    checks : name -> (value, limit, passed) of every acceptance test (the margins).
    photo_minutiae : (N, 5) photo minutiae in photo pixels (x, y, direction, type, quality).
    initial_pairs : number of MCC + spectral pairs; rounds : inliers after each round.
    preprocessed : the PreprocessedPhoto.
    bridged : BridgedImage (registered photos only) or None.
    timings : seconds per step ("preprocess", "extract", "match", "camera", "dense", "checks",
        "bridge", "total").
    dense : figures of the last dense round ("dense_constraints", "dense_agreeing",
        "dense_ncc_median") and how the camera was started ("start": "minutiae" or "flow").
    cpu_timings : CPU seconds per step (``time.process_time``; the wall clock of a shared
        machine says little).
    """

    registered: bool
    reason: str | None
    camera: cam.Camera | None
    model: str
    inliers: int
    pairs: np.ndarray
    pairs_uv: np.ndarray
    pairs_xyz: np.ndarray
    error_px: np.ndarray
    reprojection_error_px: float
    reprojection_error_periods: float
    period_px: float
    checks: dict
    photo_minutiae: np.ndarray
    initial_pairs: int
    rounds: tuple
    preprocessed: PreprocessedPhoto
    bridged: BridgedImage | None = None
    timings: dict = field(default_factory=dict)
    dense: dict = field(default_factory=dict)
    cpu_timings: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready figures (no arrays but the camera's)."""
        return {"registered": self.registered, "reason": self.reason, "model": self.model,
                "camera": self.camera.to_dict() if self.camera is not None else None,
                "inliers": self.inliers, "initial_pairs": self.initial_pairs,
                "rounds": list(self.rounds), "photo_minutiae": int(len(self.photo_minutiae)),
                "reprojection_error_px": self.reprojection_error_px,
                "reprojection_error_periods": self.reprojection_error_periods,
                "period_px": self.period_px, **self.dense,
                "checks": {k: {"value": v, "limit": lim, "passed": ok} for k, (v, lim, ok) in self.checks.items()},
                "timings_s": dict(self.timings), "cpu_seconds": dict(self.cpu_timings)}


def camera_errors(camera: cam.Camera, uv: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(N,) reprojection errors (pixels) of pairs under a camera (inf behind it)."""
    px, depth = camera.project(xyz)
    err = np.linalg.norm(px - uv, axis=1)
    return np.where((depth > 0) & np.isfinite(err), err, np.inf)


def guided_pairs(camera: cam.Camera, reference: Reference3D, uv: np.ndarray, angle: np.ndarray,
                 size: tuple[int, int], radius_px: float, max_angle_rad: float) -> np.ndarray:
    """Guided matching: the 3D minutiae projected with the current camera, each paired one to
    one (Hungarian, on distance) with a photo minutia within ``radius_px`` whose direction
    agrees within ``max_angle_rad``; only 3D minutiae on surface facing the camera count.

    Returns
    -------
    (K, 2) int pairs (photo index, 3D index).
    """
    px, depth = camera.project(reference.points)
    ahead, _ = camera.project(reference.ahead)
    pdir = direction_from_vector(ahead[:, 0] - px[:, 0], ahead[:, 1] - px[:, 1])
    to_cam = camera.centre[None, :] - reference.points
    facing = np.sum(reference.normals * to_cam, axis=1) > 0
    ok3 = (depth > 0) & facing & np.all(np.isfinite(px), axis=1)
    ok3 &= (px[:, 0] >= -radius_px) & (px[:, 0] <= size[0] + radius_px)
    ok3 &= (px[:, 1] >= -radius_px) & (px[:, 1] <= size[1] + radius_px)
    j3 = np.flatnonzero(ok3)
    if len(j3) == 0 or len(uv) == 0:
        return np.zeros((0, 2), np.intp)
    d = np.linalg.norm(uv[:, None, :] - px[None, j3, :], axis=2)
    ad = angle_difference(angle[:, None], pdir[None, j3])
    ok = (d < radius_px) & (ad < max_angle_rad)
    if not ok.any():
        return np.zeros((0, 2), np.intp)
    rows, cols = linear_sum_assignment(np.where(ok, d, 1e6))
    keep = ok[rows, cols]
    return np.stack([rows[keep], j3[cols[keep]]], axis=1).astype(np.intp)


def acceptance_checks(camera: cam.Camera, inlier_uv: np.ndarray, inlier_xyz: np.ndarray,
                      inlier_normals: np.ndarray, errors_periods: float, finger_mask: np.ndarray,
                      size: tuple[int, int], model: str, params: RegistrationParams) -> dict:
    """Every test an accepted camera passes: name -> (value, limit, passed).

    Inliers and their error; a real camera (focal lengths in range, and for the free DLT
    square-ish pixels, little skew and the principal point inside the image; det R = +1 and
    positive focal lengths hold by construction of the decomposition and are checked anyway);
    the finger in front of the camera at a plausible distance with its pad toward it; inliers
    spread over the finger (a cluster fits many wrong cameras).
    """
    long_side = float(max(size))
    fx, fy = camera.focal_px
    n = len(inlier_uv)
    out: dict = {}
    out["inliers"] = (n, params.min_inliers, n >= params.min_inliers)
    out["reprojection_error_periods"] = (errors_periods, params.max_error_periods,
                                         bool(errors_periods <= params.max_error_periods))
    lo, hi = params.focal_range
    rel = min(fx, fy) / long_side, max(fx, fy) / long_side
    out["focal_over_long_side"] = (float(np.sqrt(fx * fy) / long_side), [lo, hi],
                                   bool(fx > 0 and fy > 0 and rel[0] >= lo and rel[1] <= hi))
    det = float(np.linalg.det(camera.R))
    out["det_R"] = (det, 1.0, bool(abs(det - 1.0) < 1e-6))
    if model == "dlt":
        out["aspect_deviation"] = (abs(fy / fx - 1.0), params.max_aspect_dev, bool(abs(fy / fx - 1.0) <= params.max_aspect_dev))
        sk = abs(float(camera.K[0, 1])) / fx
        out["skew"] = (sk, params.max_skew, bool(sk <= params.max_skew))
        cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
        inside = 0 <= cx <= size[0] - 1 and 0 <= cy <= size[1] - 1
        out["principal_point_inside"] = ([cx, cy], [size[0] - 1, size[1] - 1], bool(inside))
    if n:
        _, depth = camera.project(inlier_xyz)
        front = float(np.mean(depth > 0))
        out["in_front"] = (front, 1.0, bool(front == 1.0))
        dist = float(np.linalg.norm(camera.centre - inlier_xyz.mean(axis=0)))
        out["distance_mm"] = (dist, list(params.distance_mm),
                              bool(params.distance_mm[0] <= dist <= params.distance_mm[1]))
        to_cam = camera.centre[None, :] - inlier_xyz
        facing = float(np.mean(np.sum(inlier_normals * to_cam, axis=1) > 0))
        out["facing_camera"] = (facing, params.min_facing, bool(facing >= params.min_facing))
        rr, cc = np.nonzero(finger_mask)
        if len(rr):
            box_f = max(np.ptp(cc), 1) * max(np.ptp(rr), 1)
            box_i = np.ptp(inlier_uv[:, 0]) * np.ptp(inlier_uv[:, 1])
            spread = float(np.sqrt(box_i / box_f))
            out["spread"] = (spread, params.min_spread, bool(spread >= params.min_spread))
    return out


def _reason(checks: dict) -> str | None:
    """The first failed check, said for people."""
    words = {
        "inliers": lambda v, lim: f"too few inliers: {v} 2D-3D pairs agree with one camera (at least {lim})",
        "reprojection_error_periods": lambda v, lim: f"reprojection error {v:.2f} ridge periods (at most {lim:g})",
        "focal_over_long_side": lambda v, lim: f"implausible camera: focal length {v:.2f} x the photo's long side (expected {lim[0]:g}-{lim[1]:g})",
        "det_R": lambda v, lim: f"implausible camera: det R = {v:.3f}",
        "aspect_deviation": lambda v, lim: f"implausible camera: pixel aspect off by {100 * v:.0f} % (at most {100 * lim:.0f} %)",
        "skew": lambda v, lim: f"implausible camera: skew {v:.3f} of the focal length (at most {lim:g})",
        "principal_point_inside": lambda v, lim: f"implausible camera: principal point ({v[0]:.0f}, {v[1]:.0f}) outside the photo",
        "in_front": lambda v, lim: f"implausible camera: {100 * (1 - v):.0f} % of the matched minutiae behind it",
        "distance_mm": lambda v, lim: f"implausible camera: {v:.0f} mm from the finger (expected {lim[0]:g}-{lim[1]:g} mm)",
        "facing_camera": lambda v, lim: f"implausible camera: only {100 * v:.0f} % of the matched minutiae face it",
        "spread": lambda v, lim: f"the matched minutiae cluster in {100 * v:.0f} % of the finger (at least {100 * lim:.0f} %)",
        "ridge_correlation": lambda v, lim: f"the photo's ridges do not line up with the 3D finger's: correlation {v:.2f} (at least {lim:g})",
        "ridge_agreement": lambda v, lim: f"the photo's ridges line up with the 3D finger's in {100 * v:.0f} % of the finger (at least {100 * lim:.0f} %)",
    }
    for name, (value, limit, ok) in checks.items():
        if not ok:
            return words[name](value, limit)
    return None


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _lap(wall: dict, cpu: dict, name: str, since: tuple[float, float]) -> None:
    """Record wall and CPU seconds of a step (CPU seconds say what a free core would take)."""
    wall[name] = time.perf_counter() - since[0]
    cpu[name] = time.process_time() - since[1]


def minutia_weights(angle: np.ndarray, period: float, along: float = 0.45,
                    across: float = 0.25) -> np.ndarray:
    """(N, 2, 2) residual weights of minutia pairs: errors of ``along`` ridge periods along a
    minutia's direction and ``across`` across it weigh the same (a minutia is found less
    precisely along its ridge: its end moves with the image's phase)."""
    d = np.stack([np.cos(angle), -np.sin(angle)], axis=1)          # (N, 2) along, (col, row)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return (np.einsum("ni,nj->nij", d, d) / (along * period)
            + np.einsum("ni,nj->nij", n, n) / (across * period))


def _dense_measure(camera: cam.Camera, grey: np.ndarray, pre: PreprocessedPhoto,
                   reference: Reference3D, size, *, block: int = 32, step: int = 16,
                   max_shift_periods: float = 0.5) -> DenseConstraints:
    """One dense alignment of the photo through ``camera`` with the 3D image's ridges."""
    col, row, visible = surface_to_photo(reference, camera, size)
    c = np.clip(np.rint(np.nan_to_num(col)).astype(np.int64), 0, size[0] - 1)
    r = np.clip(np.rint(np.nan_to_num(row)).astype(np.int64), 0, size[1] - 1)
    visible &= pre.photo_valid[r, c]
    if visible.sum() < 2000:
        return dense_constraints(np.zeros(visible.shape, np.float32), np.zeros(visible.shape, bool),
                                 col, row, reference, 1)
    sampled = cv2.remap(grey, np.where(visible, col, -10).astype(np.float32),
                        np.where(visible, row, -10).astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    ridges = normalise_contrast(sampled, visible, reference.period_px)
    corr = float(np.sum(ridges[visible] * reference.ridges[visible]))
    return dense_constraints(ridges, visible, col, row, reference, 1 if corr >= 0 else -1,
                             block=block, step=step, max_shift_periods=max_shift_periods)


def _agreement(dc, reference: Reference3D) -> int:
    """Dense blocks that already line up (shift below 0.15 ridge periods)."""
    return int(np.sum(np.abs(dc.shift_px) < 0.15 * reference.period_px))


#: Dense levels (block px, step px, largest shift in ridge periods): large blocks hold curved
#: ridges and minutiae, so their correlation peak is unique over more than a ridge period and
#: pulls in a camera that far off; small blocks then measure the shifts precisely.
COARSE_LEVELS = ((64, 24, 1.2),)
FLOW_LEVELS = ((96, 32, 2.0), (64, 24, 1.2))
FINE_LEVEL = (32, 16, 0.5)


def _dense_refine(camera: cam.Camera, grey: np.ndarray, pre: PreprocessedPhoto, reference: Reference3D,
                  m_uv: np.ndarray, m_angle: np.ndarray, m_xyz: np.ndarray, size, period: float,
                  params: RegistrationParams, levels=COARSE_LEVELS) -> tuple[cam.Camera, dict]:
    """Dense ridge alignment (core.register.dense) and weighted E_g refinement of the camera on
    dense constraints and minutia pairs together, coarse levels then the fine one.

    Each level repeats (at most ``params.coarse_rounds`` times; ``params.dense_rounds`` for
    the fine level) until the camera moves the dense points by less than 0.05 ridge periods.
    Returns the camera and the figures of the last measurement.
    """
    m_w = minutia_weights(m_angle, period)
    model = params.model
    schedule = [(lv, params.coarse_rounds, 2.0) for lv in levels] + [(FINE_LEVEL, params.dense_rounds, 1.0)]
    dc = None
    for (block, step, shift), rounds, widen in schedule:
        for _ in range(rounds):
            dc = _dense_measure(camera, grey, pre, reference, size, block=block, step=step,
                                max_shift_periods=shift)
            if len(dc) < 20:
                break
            sigma = widen * params.dense_sigma_periods * period / np.clip(dc.ncc, 0.3, 1.0)
            d_w = np.einsum("ni,nj->nij", dc.normal_uv, dc.normal_uv) / sigma[:, None, None]
            before, _ = camera.project(dc.xyz)
            camera = cam.refine_weighted(camera, np.vstack([m_xyz, dc.xyz]), np.vstack([m_uv, dc.uv]),
                                         np.concatenate([m_w, d_w]), size, model, focal=params.focal_px,
                                         loss="soft_l1", f_scale=2.0, focal_range=params.focal_range)
            after, _ = camera.project(dc.xyz)
            if np.median(np.linalg.norm(after - before, axis=1)) < 0.05 * period:
                break
    dc = _dense_measure(camera, grey, pre, reference, size)
    info = {"dense_constraints": len(dc), "dense_agreeing": _agreement(dc, reference),
            "dense_ncc_median": float(np.median(dc.ncc)) if len(dc) else float("nan")}
    return camera, info


def _flow_camera(pre: PreprocessedPhoto, reference: Reference3D, size, period: float,
                 params: RegistrationParams) -> tuple[cam.Camera | None, str]:
    """A starting camera from the ridge flow alone (:mod:`core.register.coarse`): the best 2D
    similarity of the flow fields gives pseudo 2D-3D pairs (good to one or two ridge periods),
    to which the DLT and then the model are fitted robustly."""
    al = align_flow(pre, reference)
    if al is None or al.score < params.min_flow_score:
        score = 0.0 if al is None else al.score
        return None, f"the ridge flow matches the 3D finger nowhere (correlation {score:.2f}, at least {params.min_flow_score:g})"
    uvp, xyzp = pseudo_pairs(al, pre, reference)
    if len(uvp) < 20:
        return None, f"the ridge flow overlaps the 3D finger in {len(uvp)} places only"
    # pseudo pairs are good to a ridge period or two and do not fix the focal length: hold it at
    # a typical phone's until the ridges themselves are aligned
    focal = params.focal_px or params.typical_focal * max(size)
    try:
        P = cam.dlt(uvp, xyzp)
        start = cam.refine_constrained(P, uvp, xyzp, size, focal=focal)
        w = np.repeat(np.eye(2)[None] / period, len(uvp), axis=0)
        camera = cam.refine_weighted(start, xyzp, uvp, w, size, "pnp", focal=focal, loss="soft_l1",
                                     f_scale=2.0, focal_range=params.focal_range)
    except InputError as exc:
        return None, f"no camera fits the ridge flow: {exc}"
    return camera, ""


def _robust_fit(model: str, start: cam.Camera, uv: np.ndarray, angle: np.ndarray, xyz: np.ndarray,
                size, period: float, params: RegistrationParams) -> cam.Camera:
    """The camera of ``model`` fitted to minutia pairs with their along/across-ridge weights and a
    robust loss (soft L1 beyond about half a ridge period), from ``start``."""
    if model == "dlt":
        return cam.decompose(cam.refine(start.P, uv, xyz, loss="soft_l1", f_scale=0.5 * period))
    fit_model = "pnp" if model == "pnp" else ("constrained" if model == "constrained" else "constrained-radial")
    return cam.refine_weighted(start, xyz, uv, minutia_weights(angle, period), size, fit_model,
                               focal=params.focal_px, loss="soft_l1", f_scale=1.5,
                               focal_range=params.focal_range)


def _initial_camera(uv, angle, reference, pairs0, size, period, params, rng):
    """RANSAC (normalised DLT) on the initial pairs, a robust fit of the model on all of them,
    then guided matching rounds while the inliers grow.

    The free DLT fits any 6 noisy pairs exactly and predicts the others poorly; the 7 parameters
    of a phone camera fitted robustly to every initial pair are a far better start for guided
    matching (minutiae are located to about 0.3-0.5 ridge periods in a photo).

    Returns (camera, pairs, rounds) or (None, reason, rounds)."""
    n0 = len(pairs0)
    u0, x0 = uv[pairs0[:, 0]], reference.points[pairs0[:, 1]]
    rs = cam.ransac_dlt(u0, x0, params.initial_periods * period, rng=rng, hypotheses=params.hypotheses)
    rounds = [int(rs.inliers.sum())]
    if rs.P is None:
        return None, (f"no camera fits the minutia pairs: RANSAC found {rounds[0]} inliers of {n0} "
                      f"pairs (at least {cam.MIN_DLT_PAIRS})"), rounds
    model = params.model
    try:
        if model == "dlt":
            current = cam.decompose(rs.P)
        else:
            inl = rs.inliers
            current = cam.refine_constrained(rs.P, u0[inl], x0[inl], size, focal=params.focal_px,
                                             radial=False)
            current = _robust_fit(model, current, u0, angle[pairs0[:, 0]], x0, size, period, params)
    except InputError:
        current = None
    best = None
    thr = params.inlier_periods * period
    for k in range(params.max_rounds):
        if current is None:
            break
        radius = (params.guided_periods[0] if k == 0 else params.guided_periods[1]) * period
        gp = guided_pairs(current, reference, uv, angle, size, radius, np.radians(params.guided_angle_deg))
        if len(gp) < cam.MIN_DLT_PAIRS:
            break
        g_uv, g_xyz = uv[gp[:, 0]], reference.points[gp[:, 1]]
        try:
            fitted = _robust_fit(model, current, g_uv, angle[gp[:, 0]], g_xyz, size, period, params)
        except InputError:
            break
        inl = camera_errors(fitted, g_uv, g_xyz) < thr
        rounds.append(int(inl.sum()))
        if best is not None and inl.sum() <= len(best[1]):
            break
        best = (fitted, gp[inl])
        current = fitted
    if best is None:
        return None, (f"too few minutiae: guided matching found fewer than {cam.MIN_DLT_PAIRS} pairs "
                      f"near the projected 3D minutiae ({n0} initial pairs, {rounds[0]} RANSAC inliers)"), rounds
    return best[0], best[1], rounds


def register_photo(rgb: np.ndarray, reference: Reference3D, *,
                   params: RegistrationParams = DEFAULT_PARAMS, extractor=None,
                   bridge: bool = True) -> ContactlessRegistration:
    """Estimate a photo's camera against the 3D finger and bridge the photo onto it.

    Steps: preprocessing (:func:`core.minutiae.photo.preprocess_photo`, to the 3D image's ridge
    period), minutiae (CONTACTLESS parameter set), initial pairs (MCC + spectral matching against
    the unwrapped 3D image's minutiae, each of which knows its 3D point), RANSAC over the
    normalised DLT, guided matching rounds (project the 3D minutiae, re-pair in a neighbourhood,
    re-fit) while the inliers grow, E_g refinement of the chosen model, optional dense rounds
    (the photo resampled through the camera against the 3D image's ridges:
    :mod:`core.register.dense`), acceptance checks, and the 3D-guided unwrapping of the photo
    (registered photos only).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 photo.
    reference : the 3D finger (:func:`core.register.finger3d.prepare_reference`).
    params : RegistrationParams.
    extractor : minutiae extractor (default fpstation's, CONTACTLESS set by modality).
    bridge : also make the bridged image.

    Returns
    -------
    ContactlessRegistration (``registered`` False with ``reason`` for any photo it cannot
    register: no finger, too few minutiae, another finger, ...).
    """
    t0 = _now()
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    rgb = np.asarray(rgb)
    size = (int(rgb.shape[1]), int(rgb.shape[0])) if rgb.ndim >= 2 else (0, 0)
    pre = preprocess_photo(rgb, target_period_px=reference.period_px, finger_width_mm=reference.width_mm)
    _lap(timings, cpu, "preprocess", t0)
    empty2 = np.zeros((0, 2))

    def fail(reason, *, camera=None, photo_m=np.zeros((0, 5)), initial=0, rounds=(), period=float("nan"),
             checks=None):
        _lap(timings, cpu, "total", t0)
        return ContactlessRegistration(False, reason, camera, params.model, 0, np.zeros((0, 2), np.intp),
                                       empty2, np.zeros((0, 3)), np.zeros(0), float("nan"), float("nan"),
                                       period, checks or {}, photo_m, initial, tuple(rounds), pre, None, timings,
                                       {}, cpu)

    if pre.image is None:
        return fail(pre.reason)
    period = pre.period_px if np.isfinite(pre.period_px) else reference.period_px / pre.scale
    t1 = _now()
    res = (extractor or get_extractor("fpstation")).extract(pre.image)
    m = minutiae_to_array(res.minutiae)
    _lap(timings, cpu, "extract", t1)
    photo_m = m.copy()
    if len(m):
        photo_m[:, :2] = pre.to_photo(m[:, :2])
    uv, angle = photo_m[:, :2], photo_m[:, 2]
    t1 = _now()
    pairs0 = np.zeros((0, 2), np.intp)
    if len(m) >= cam.MIN_DLT_PAIRS:
        pairs0 = match(build_template(m, ppi=pre.image.ppi), reference.template, q=PAIR_MATCH).pairs
    _lap(timings, cpu, "match", t1)
    n0 = len(pairs0)
    t1 = _now()
    rng = np.random.default_rng(params.seed)
    camera, pairs, rounds, why = None, np.zeros((0, 2), np.intp), [], None
    if len(m) < cam.MIN_DLT_PAIRS:
        why = f"too few minutiae: {len(m)} in the photo" + (f" ({res.reason})" if res.reason else "")
    elif n0 < cam.MIN_DLT_PAIRS:
        why = f"too few minutiae: {n0} pairs"
    else:
        current, got, rounds = _initial_camera(uv, angle, reference, pairs0, size, period, params, rng)
        if current is None:
            why = got
        else:
            try:
                camera = _robust_fit(params.model, current, uv[got[:, 0]], angle[got[:, 0]],
                                     reference.points[got[:, 1]], size, period, params)
                pairs = got
            except InputError as exc:
                why = f"implausible camera: {exc}"
    _lap(timings, cpu, "camera", t1)
    start = "minutiae"
    levels = COARSE_LEVELS
    if camera is None and params.flow_fallback and params.dense_rounds > 0:
        t1 = _now()
        camera, flow_why = _flow_camera(pre, reference, size, period, params)
        _lap(timings, cpu, "flow", t1)
        if camera is None:
            why = f"{why}; {flow_why}"
        else:
            start, levels = "flow", FLOW_LEVELS
    if camera is None:
        return fail(why, photo_m=photo_m, initial=n0, rounds=rounds, period=period)
    thr = params.inlier_periods * period
    dense_info: dict = {}
    # the photo's ridge channel, low-passed to the unwrapped image's resolution: for the dense
    # rounds and the bridge (which then need not blur it again: photo_scale 1)
    grey = rgb[..., :3].astype(np.float32) @ pre.channel_weights
    if pre.scale < 1.0:
        grey = cv2.GaussianBlur(grey, (0, 0), 0.5 / pre.scale)
    if params.dense_rounds > 0:
        t1 = _now()
        camera, dense_info = _dense_refine(camera, grey, pre, reference, uv[pairs[:, 0]], angle[pairs[:, 0]],
                                           reference.points[pairs[:, 1]], size, period, params, levels)
        _lap(timings, cpu, "dense", t1)
    dense_info["start"] = start
    # the final minutia inliers of the final camera
    t1 = _now()
    gp = guided_pairs(camera, reference, uv, angle, size, params.guided_periods[1] * period,
                      np.radians(params.guided_angle_deg))
    if len(gp):
        err = camera_errors(camera, uv[gp[:, 0]], reference.points[gp[:, 1]])
        pairs, err = gp[err < thr], err[err < thr]
    else:
        pairs, err = gp, np.zeros(0)
    rounds.append(int(len(pairs)))
    p_uv, p_xyz = uv[pairs[:, 0]], reference.points[pairs[:, 1]]
    med = float(np.median(err)) if len(err) else float("inf")
    checks = acceptance_checks(camera, p_uv, p_xyz, reference.normals[pairs[:, 1]], med / period,
                               pre.finger_mask, size, params.model, params)
    if params.dense_rounds > 0:
        ncc = dense_info.get("dense_ncc_median", float("nan"))
        ncc = float(ncc) if np.isfinite(ncc) else 0.0
        checks["ridge_correlation"] = (ncc, params.min_ridge_correlation, bool(ncc >= params.min_ridge_correlation))
        n_d = dense_info.get("dense_constraints", 0)
        agree = dense_info.get("dense_agreeing", 0) / n_d if n_d else 0.0
        checks["ridge_agreement"] = (float(agree), params.min_ridge_agreement,
                                     bool(agree >= params.min_ridge_agreement))
    reason = _reason(checks)
    _lap(timings, cpu, "checks", t1)
    bridged = None
    if reason is None and bridge:
        t1 = _now()
        bridged = bridge_photo(grey, pre.photo_valid, reference, camera, photo_scale=1.0)
        _lap(timings, cpu, "bridge", t1)
    _lap(timings, cpu, "total", t0)
    return ContactlessRegistration(reason is None, reason, camera, params.model, int(len(pairs)), pairs,
                                   p_uv, p_xyz, err, med, med / period, period, checks, photo_m, n0,
                                   tuple(rounds), pre, bridged, timings, dense_info, cpu)
