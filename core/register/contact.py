"""Contact registration: pose-aware unwrapping that makes a 3D finger match a contact impression.

Paper: "Registration Between Contact-Based 2D and 3D Fingerprints". Steps: initial pairs, pose,
rigid transformation, pose-aware unwrapping, final 2D alignment and cropping (iterated).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial.transform import Rotation
from scipy.stats import hypergeom

from core.errors import InputError, PipelineError
from core.image import FingerImage, ImageModality
from core.minutiae import MCCTemplate, build_template, get_extractor
from core.minutiae.blas_threads import single_threaded_blas
from core.minutiae.extractor import ExtractionResult, MinutiaeExtractor
from core.minutiae.match import match
from core.pose import Pose
from core.register.align2d import Rigid2D, crop_region, fit_rigid, warp_to_frame
from core.register.deformation import DeformationField, deformation_field, empty_field
from core.register.gallery import NEAR_CONTACT_DEPTH_MM, GalleryFinger, lift, move_to_pose, unwrap_moved
from core.register.scaled_ortho import PoseFit, platen_mm, ransac_pose, refine_pose, rotation_error_deg
from core.views import Rendering

#: Stage names of the paper's runtime table, in its order.
STAGES = ("general_unwrapping", "feature_extraction", "pose_estimation", "rigid_transformation",
          "pose_aware_unwrapping", "alignment_cropping")


@dataclass(frozen=True)
class ContactParams:
    """Parameters of the contact registration (lengths at the impression's resolution).

    Attributes
    ----------
    pose_tol_mm : 2D error within which a 2D-3D pair supports a pose (RANSAC and refit), mm.
    align_tol_px : error within which a matched minutia pair supports the 2D alignment, pixels.
    min_impression_minutiae : an impression with fewer minutiae is "not registered".
    min_ridge_area_mm2 : below this ridge area such an impression is called too small.
    min_pose_inliers : fewer pairs agreeing on a pose end the registration ("not registered").
    min_inliers : the final 2D alignment needs at least this many inliers to be accepted (the
        pose's own minimum, ``min_pose_inliers``) ...
    max_log10_nfa : ... a number of false alarms (:class:`ChanceMatches`, the inliers chance
        alone would give for the two templates' sizes and overlap) of at most ``10 **`` this
        (0: fewer than one alignment as good expected by chance, the a-contrario threshold) ...
    min_inlier_fraction : ... and at least this fraction of the matched pairs.
    max_rms_px : ... and an inlier RMS error at most this.
    max_rounds : match -> pose -> re-unwrap rounds (continued while the inlier count grows).
    converged_deg : a round whose pose turns less than this from the previous round's ends the
        rounds without re-unwrapping (the pose-aware unwrapping depends on the rotation only,
        and a rotation this small changes the unwrapped image by less than the alignment's
        tolerance; it is also about the pose's own accuracy).
    near_contact_depth_mm : part of the cloud kept at a pose (see core.register.gallery).
    crop_margin_px : the impression's region is grown by this much before cropping.
    boundary_points : points sampled along the impression's contact boundary (pose term).
    boundary_term : use the contact-boundary term in the pose refit (False: the paper's
        objective alone, for comparison).
    boundary_inset_px : the boundary is taken this far inside the region.
    loose_tol_px : pairs within this of a rigid fit feed the deformation fields.
    seed : seed of the RANSAC sampler (results are deterministic).
    """

    pose_tol_mm: float = 0.5
    align_tol_px: float = 10.0
    min_impression_minutiae: int = 8
    min_ridge_area_mm2: float = 25.0
    min_pose_inliers: int = 6
    min_inliers: int = 6
    max_log10_nfa: float = 0.0
    min_inlier_fraction: float = 0.4
    max_rms_px: float = 6.0
    max_rounds: int = 3
    converged_deg: float = 1.0
    near_contact_depth_mm: float = NEAR_CONTACT_DEPTH_MM
    crop_margin_px: int = 8
    boundary_points: int = 80
    boundary_term: bool = True
    boundary_inset_px: int = 2
    loose_tol_px: float = 20.0
    seed: int = 0


DEFAULT_PARAMS = ContactParams()


@dataclass(frozen=True)
class ChanceMatches:
    """How many of a final alignment's inliers chance alone would give (an a-contrario test).

    Model (the classic one of fingerprint individuality, Pankanti, Prabhakar and Jain 2002):
    the overlap of the impression's region and the aligned image is ``cells`` discs of the
    alignment's tolerance; the impression's ``n`` and the image's ``m`` minutiae in it fall on
    cells at random, so the number that coincide under one alignment is hypergeometric
    (``cells``, ``n``, ``m``). The alignment search tries about ``tests`` distinct alignments
    (``cells`` translations times the rotations that move the overlap's rim by one tolerance).
    The number of false alarms ``NFA = tests * P(X >= inliers)`` bounds how many alignments as
    good chance would produce for this pair of templates; only positions are used (not the
    minutiae's directions, types or MCC similarity, which every real pair also has to agree on),
    so the bound is conservative.

    Attributes
    ----------
    overlap_px : pixels of the impression's region covered by the aligned image.
    cells : int, the overlap in tolerance discs.
    impression_minutiae, image_minutiae : minutiae of each side inside the overlap.
    inliers : the alignment's inliers.
    expected : inliers expected by chance under one alignment (``n m / cells``).
    tests : alignments tried.
    log10_nfa : log10 of the number of false alarms.
    """

    overlap_px: int
    cells: int
    impression_minutiae: int
    image_minutiae: int
    inliers: int
    expected: float
    tests: float
    log10_nfa: float


def chance_matches(inliers: int, impression_xy: np.ndarray, image_xy: np.ndarray,
                   overlap: np.ndarray, tol_px: float) -> ChanceMatches:
    """The a-contrario figures (:class:`ChanceMatches`) of a final alignment.

    Parameters
    ----------
    inliers : the alignment's inlier count.
    impression_xy : (N, 2) impression minutiae (col, row).
    image_xy : (M, 2) the aligned image's minutiae carried into the impression's frame.
    overlap : (H, W) bool, impression region covered by the aligned image.
    tol_px : the alignment's inlier tolerance, pixels.
    """
    ov = np.asarray(overlap, bool)
    h, w = ov.shape

    def inside(xy):
        xy = np.asarray(xy, float).reshape(-1, 2)
        c, r = np.rint(xy[:, 0]).astype(np.int64), np.rint(xy[:, 1]).astype(np.int64)
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        return int(np.count_nonzero(ov[r[ok], c[ok]]))

    k = int(inliers)
    area = int(np.count_nonzero(ov))
    # the inliers lie in the overlap (up to its edge): count them on both sides
    n, m = max(inside(impression_xy), k), max(inside(image_xy), k)
    disc = np.pi * tol_px ** 2
    cells = max(int(round(area / disc)), n, m, 1)
    rotations = max(1.0, 2.0 * np.pi * np.sqrt(area / np.pi) / tol_px)
    tests = cells * rotations
    log_p = float(hypergeom.logsf(k - 1, cells, n, m)) if k > 0 else 0.0
    return ChanceMatches(area, cells, n, m, k, n * m / cells, tests,
                         float(np.log10(tests) + log_p / np.log(10.0)))


@dataclass(frozen=True)
class RoundResult:
    """One match -> pose -> re-unwrap round.

    Attributes
    ----------
    pairs : matched pairs lifted to 3D and offered to the pose.
    pose_inliers : pairs the pose explains within ``pose_tol_mm``.
    pose : the estimated contact Pose (None when the round found none).
    pose_residual_px : mean 2D error of the pose's inliers (eq. contact_obj), pixels.
    boundary_rms_mm : height spread of the lifted contact boundary about its plane, mm.
    inliers : matched pairs of the re-unwrapped image that the 2D rigid alignment explains.
    matched : pairs matched between the re-unwrapped image and the impression.
    rms_px : their RMS error, pixels.
    chance : ChanceMatches of that alignment (None without one).
    converged : the pose turned less than ``converged_deg`` from the previous round's: the
        round stopped there (no re-unwrapping; the previous round's image stands).
    """

    pairs: int
    pose_inliers: int
    pose: Pose | None
    pose_residual_px: float
    boundary_rms_mm: float
    inliers: int = 0
    matched: int = 0
    rms_px: float = float("nan")
    chance: "ChanceMatches | None" = None
    converged: bool = False


@dataclass(frozen=True, eq=False)
class ContactRegistration:
    """The registration of one contact impression against one 3D finger.

    Attributes
    ----------
    registered : the pose passed the acceptance test (see ``reason`` otherwise).
    reason : None, or ``"not registered: ..."`` saying why.
    pose : Pose cloud -> platen (rotation R3, scale k, translation (t_x, t_y, 0) mm), the
        estimate of the best round; None when no pose was found. Kept even when not registered
        (for diagnosis); never use it then.
    inliers : inliers of the final 2D alignment (best round; 0 without one).
    matched : pairs matched in that round.
    residual_px : RMS error of those inliers, pixels.
    pose_inliers, pose_residual_px : the pose fit of the best round.
    generic_inliers : inliers of the same 2D alignment applied to the generic unwrapped image.
    rounds : tuple of RoundResult.
    image : FingerImage (UNWRAPPED_3D, bright ridges) of the pose-aware image in the impression's
        frame, cropped to its region; ``position_map`` in the cloud frame. None unless registered.
    alignment : Rigid2D pose-aware unwrapped image -> impression (None unless registered).
    score_generic : matcher score of the generic unwrapped image against the impression.
    score_pose_aware : matcher score of ``image`` against the impression (NaN unless registered).
    deformation_generic, deformation_pose_aware : DeformationField of each image.
    impression_minutiae : minutiae found in the impression; impression_quality : 0-100.
    stage_seconds : wall-clock seconds per stage (:data:`STAGES`; ``general_unwrapping`` is the
        gallery's, paid once per finger) plus ``scoring`` (the matcher's score of the result,
        not a registration stage).
    stage_cpu_seconds : CPU seconds (time.process_time) per stage, same keys.
    cpu_seconds : CPU seconds of the whole call.
    chance : ChanceMatches of the best round's final alignment, the acceptance's chance test
        (None when no round reached an alignment).
    """

    registered: bool
    reason: str | None
    pose: Pose | None
    inliers: int
    matched: int
    residual_px: float
    pose_inliers: int
    pose_residual_px: float
    generic_inliers: int
    rounds: tuple
    image: FingerImage | None
    alignment: Rigid2D | None
    score_generic: float
    score_pose_aware: float
    deformation_generic: DeformationField
    deformation_pose_aware: DeformationField
    impression_minutiae: int
    impression_quality: float
    stage_seconds: dict = field(default_factory=dict)
    stage_cpu_seconds: dict = field(default_factory=dict)
    cpu_seconds: float = 0.0
    chance: ChanceMatches | None = None

    def contact_image(self) -> np.ndarray | None:
        """The pose-aware image as a contact print: dark ridges on white, (H, W) uint8."""
        if self.image is None:
            return None
        return as_contact_print(self.image)


def as_contact_print(image: FingerImage) -> np.ndarray:
    """A rendering (bright ridges, mask) as a contact print: dark ridges, white outside the mask."""
    m = image.mask if image.mask is not None else np.ones(image.shape, bool)
    return np.where(m, 255 - image.pixels, 255).astype(np.uint8)


class _Timer:
    """Accumulates wall-clock seconds per stage."""

    def __init__(self) -> None:
        self.seconds = {s: 0.0 for s in STAGES[1:]}
        self.seconds["scoring"] = 0.0
        self.cpu = dict(self.seconds)
        self._name, self._t0, self._c0 = None, 0.0, 0.0
        self.cpu0 = time.process_time()

    def start(self, name: str) -> None:
        self.stop()
        self._name, self._t0, self._c0 = name, time.perf_counter(), time.process_time()

    def stop(self) -> None:
        if self._name is not None:
            self.seconds[self._name] += time.perf_counter() - self._t0
            self.cpu[self._name] += time.process_time() - self._c0
            self._name = None


#: Ridge texture: a pixel shows ridges where the grey level's local standard deviation (over
#: :data:`TEXTURE_WINDOW_PX`) is at least this many grey levels (a platen's noise is 2-10).
TEXTURE_STD = 12.0
TEXTURE_WINDOW_PX = 15


def ridge_area_mm2(pixels: np.ndarray, ppi: float = 500.0) -> float:
    """Area of the ridge-textured part of an image (mm^2): pixels whose neighbourhood has a
    grey-level spread of at least :data:`TEXTURE_STD`, the mask eroded by half the window (the
    window reaches that far past the texture's edge)."""
    img = np.asarray(pixels, np.float32)
    if img.ndim != 2:
        raise InputError(f"a frame is a grey (H, W) image, got shape {img.shape}")
    k = (TEXTURE_WINDOW_PX, TEXTURE_WINDOW_PX)
    mean = cv2.blur(img, k)
    var = cv2.blur(img * img, k) - mean * mean
    mask = cv2.erode((var >= TEXTURE_STD ** 2).astype(np.uint8), np.ones(k, np.uint8),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return float(np.count_nonzero(mask) * (25.4 / ppi) ** 2)


#: An impression is cropped to its ridge-textured part grown by this much before its minutiae
#: are extracted (the extractor's blocks and filters see the same neighbourhood as in the
#: whole frame; on phantom frames the same minutiae within one, in 60 % of the time).
EXTRACT_PAD_PX = 48


def extract_impression(extractor: MinutiaeExtractor, impression: FingerImage,
                       pad_px: int = EXTRACT_PAD_PX) -> ExtractionResult:
    """The impression's minutiae and mask, extracted from its ridge-textured part only.

    The frame is cropped to the bounding box of the pixels with ridge texture (as
    :func:`ridge_area_mm2`) grown by ``pad_px``; minutiae and mask are returned in the whole
    frame's pixels (the other maps are left out: None). A frame without texture is extracted
    whole (its reason then comes from the extractor).
    """
    img = np.asarray(impression.pixels, np.float32)
    k = (TEXTURE_WINDOW_PX, TEXTURE_WINDOW_PX)
    mean = cv2.blur(img, k)
    rows, cols = np.nonzero(cv2.blur(img * img, k) - mean * mean >= TEXTURE_STD ** 2)
    h, w = impression.shape
    if len(rows) == 0:
        return replace(extractor.extract(impression), orientation=None, coherence=None,
                       enhanced=None, skeleton=None)
    r0, r1 = max(0, int(rows.min()) - pad_px), min(h, int(rows.max()) + pad_px + 1)
    c0, c1 = max(0, int(cols.min()) - pad_px), min(w, int(cols.max()) + pad_px + 1)
    if (r0, r1, c0, c1) == (0, h, 0, w):
        res = extractor.extract(impression)
        return replace(res, orientation=None, coherence=None, enhanced=None, skeleton=None)
    sub = replace(impression, pixels=np.ascontiguousarray(impression.pixels[r0:r1, c0:c1]),
                  mask=None if impression.mask is None else impression.mask[r0:r1, c0:c1],
                  position_map=None, normal_map=None)
    res = extractor.extract(sub)
    mask = None
    if res.mask is not None:
        mask = np.zeros((h, w), bool)
        mask[r0:r1, c0:c1] = res.mask
    return replace(res, minutiae=[replace(m, x=m.x + c0, y=m.y + r0) for m in res.minutiae],
                   shape=(h, w), mask=mask, orientation=None, coherence=None, enhanced=None,
                   skeleton=None)


def contact_boundary(mask: np.ndarray, n_points: int, inset_px: int, margin_px: int = 4) -> np.ndarray:
    """Points (col, row) along the outer boundary of a contact region, ``inset_px`` inside it,
    evenly spaced; points within ``margin_px`` of the image border (where the image, not the
    contact, ends the region) are left out.

    Returns
    -------
    (B, 2) float64 (B <= n_points; 0 rows for an empty region).
    """
    m = np.asarray(mask, np.uint8)
    if inset_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inset_px + 1, 2 * inset_px + 1))
        m = cv2.erode(m, k)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=len)[:, 0, :].astype(np.float64)
    c = c[np.linspace(0, len(c) - 1, min(n_points, len(c))).astype(np.int64)]
    h, w = m.shape
    keep = ((c[:, 0] >= margin_px) & (c[:, 0] < w - margin_px)
            & (c[:, 1] >= margin_px) & (c[:, 1] < h - margin_px))
    return c[keep]


def _boundary_in_3d(source: Rendering, src_px: np.ndarray, dst_px: np.ndarray,
                    boundary_px: np.ndarray) -> np.ndarray:
    """The impression's boundary lifted to the 3D finger: a thin-plate spline through the
    inlier pairs (impression -> source image) carries each boundary point into the source
    image, whose pixel-to-3D map gives its point (cloud frame)."""
    if len(boundary_px) == 0 or len(src_px) < 4:
        return np.zeros((0, 3))
    try:
        tps = RBFInterpolator(dst_px, src_px, kernel="thin_plate_spline", smoothing=1.0)
        carried = tps(boundary_px)
    except (np.linalg.LinAlgError, ValueError):     # collinear pairs: no spline
        return np.zeros((0, 3))
    pts, _, ok = lift(source, carried)
    return pts[ok]


def _start_from_boundary(start: Pose, boundary: np.ndarray) -> Pose:
    """The RANSAC pose with its tilt replaced by the boundary plane's: the smallest rotation
    taking the plane's normal (as the start pose sees it) onto the platen normal."""
    if len(boundary) < 6:
        return start
    c = boundary.mean(axis=0)
    _, _, vt = np.linalg.svd(boundary - c)
    n = start.rotation @ vt[2]
    n = n if n[2] >= 0 else -n
    axis = np.cross(n, [0.0, 0.0, 1.0])
    s, cth = np.linalg.norm(axis), n[2]
    if s < 1e-9:
        return start
    fix = Rotation.from_rotvec(axis / s * np.arctan2(s, cth)).as_matrix()
    return Pose(fix @ start.rotation, start.translation, start.scale)


def estimate_pose(source: Rendering, src_px: np.ndarray, dst_px: np.ndarray,
                  boundary_px: np.ndarray, ppi: float, shape: tuple[int, int], params: ContactParams,
                  rng: np.random.Generator) -> tuple[PoseFit | None, float, int]:
    """Step 2: the scaled orthographic pose from matched minutiae.

    Each pair (source image pixel, impression pixel) becomes a 2D-3D pair through the source's
    pixel-to-3D map; RANSAC over minimal triples finds the pairs that agree; the contact
    boundary is lifted through them; robust least squares refines the pose from the RANSAC
    start and from that start with the boundary plane's tilt, keeping the fit with more inliers.

    Returns
    -------
    (PoseFit or None, boundary RMS mm, number of pairs lifted to 3D).
    """
    pts, _, ok = lift(source, src_px)
    if ok.sum() < 3:
        return None, float("nan"), int(ok.sum())
    p3, q2 = pts[ok], platen_mm(dst_px[ok], ppi, shape)
    first = ransac_pose(p3, q2, params.pose_tol_mm, rng)
    if first is None or first.n_inliers < params.min_pose_inliers:
        return first, float("nan"), int(ok.sum())
    inl = first.inliers
    bnd = (_boundary_in_3d(source, src_px[ok][inl], dst_px[ok][inl], boundary_px)
           if params.boundary_term else np.zeros((0, 3)))
    fits = []
    for start in (first.pose, _start_from_boundary(first.pose, bnd)):
        fit = refine_pose(p3[inl], q2[inl], start, params.pose_tol_mm, boundary=bnd)
        err = np.linalg.norm(fit.pose.apply(p3)[:, :2] - q2, axis=1)
        fits.append(replace(fit, inliers=err < params.pose_tol_mm, errors_mm=err))
    best = max(fits, key=lambda f: (f.n_inliers, -f.residual_mm if np.isfinite(f.residual_mm) else -1e9))
    return best, best.boundary_rms_mm, int(ok.sum())


def _matched(src: MCCTemplate, dst: MCCTemplate) -> tuple[float, np.ndarray, np.ndarray]:
    """Score and matched pixel positions (src, dst) of two templates."""
    res = match(src, dst)
    pairs = res.pairs
    return (res.score, src.minutiae[pairs[:, 0], :2].astype(np.float64),
            dst.minutiae[pairs[:, 1], :2].astype(np.float64))


def _loose_field(src_px, dst_px, region, ppi, tol_px) -> DeformationField:
    """Deformation field from the pairs that a loose rigid fit keeps (wrong pairs left out)."""
    fit = fit_rigid(src_px, dst_px, tol_px)
    if fit is None:
        return empty_field(25.4 / ppi)
    return deformation_field(src_px[fit.inliers], dst_px[fit.inliers], region, ppi)


def _not_registered(reason: str) -> str:
    return "not registered: " + reason


def register_contact(gallery: GalleryFinger, impression: FingerImage, *,
                     params: ContactParams = DEFAULT_PARAMS,
                     extractor: MinutiaeExtractor | None = None,
                     impression_extraction: ExtractionResult | None = None,
                     impression_template: MCCTemplate | None = None) -> ContactRegistration:
    """Register one contact impression against a 3D gallery finger (pose-aware unwrapping).

    Steps (paper, "Registration Between Contact-Based 2D and 3D Fingerprints"):

    1. *initial pairs*: the impression's minutiae matched (MCC, spectral correspondences)
       against the generic unwrapped image, lifted to 2D-3D pairs by its pixel-to-3D map;
    2. *pose*: the scaled orthographic pose (k, R3, t3) by RANSAC and robust refinement
       (:func:`estimate_pose`);
    3. *3D rigid transformation* and *pose-aware unwrapping* of the part that can touch the
       platen; the re-unwrapped image matched against the impression and *aligned* (2D rigid,
       RANSAC); rounds 1-3 repeat 1-3 from the re-unwrapped image while the inliers grow;
    4. the best round's image warped into the impression's frame and *cropped* to its region,
       if it passes the acceptance test (inliers, inlier fraction, RMS).

    Parameters
    ----------
    gallery : GalleryFinger (:func:`core.register.gallery.prepare_gallery`).
    impression : FingerImage of the contact impression (dark ridges), its ppi set.
    params : ContactParams.
    extractor : minutiae extractor (default fpstation's; the gallery's should be the same).
    impression_extraction, impression_template : the impression's minutiae when already known
        (e.g. one impression registered against many fingers).

    Returns
    -------
    ContactRegistration (``registered`` False with a reason for an impostor, a blank or too
    small impression, or a pose that does not hold).

    Raises
    ------
    ImageError
        ``impression`` is not a FingerImage.
    """
    if not isinstance(impression, FingerImage):
        raise InputError(f"the impression must be a FingerImage, got {type(impression).__name__}")
    # small products (3x3 rotations of large clouds, splines of a few dozen points) run faster
    # on one BLAS thread, above all on a shared machine
    with single_threaded_blas():
        return _register(gallery, impression, params, extractor, impression_extraction,
                         impression_template)


def _impression_shortfall(impression: FingerImage, res: ExtractionResult,
                          params: ContactParams) -> str:
    """Why an impression with too few minutiae has them: blank, too small, or the extractor's
    reason."""
    n = len(res.minutiae)
    area = ridge_area_mm2(impression.pixels, impression.ppi)
    if area == 0.0:
        why = "no ridges: the frame is blank or unreadable"
    elif area < params.min_ridge_area_mm2:
        why = (f"the impression is too small to match ({area:.0f} mm^2 of ridges, at least "
               f"{params.min_ridge_area_mm2:g} mm^2)")
    else:
        why = res.reason or "too few ridge endings and bifurcations were found"
    return (f"the impression has {n} minutiae (at least {params.min_impression_minutiae} "
            f"needed): {why}")


@dataclass(frozen=True, eq=False)
class _Round:
    """What one round leaves for the next one and for the final image."""

    summary: RoundResult
    rendering: Rendering | None = None
    alignment: Rigid2D | None = None
    fit: PoseFit | None = None
    src: np.ndarray | None = None           # matched minutiae, pose-aware image
    dst: np.ndarray | None = None           # ... and impression

    @property
    def inliers(self) -> int:
        return 0 if self.alignment is None else self.alignment.n_inliers


def _one_round(gallery: GalleryFinger, source: Rendering, src: np.ndarray, dst: np.ndarray,
               boundary: np.ndarray, tpl_imp: MCCTemplate, impression: FingerImage,
               region: np.ndarray, params: ContactParams, ex: MinutiaeExtractor,
               rng: np.random.Generator, clock: _Timer, previous: Pose | None = None) -> _Round:
    """Pose from the pairs (source image, impression), re-unwrap at it, match and align (not
    when the pose is within ``converged_deg`` of the ``previous`` round's)."""
    ppi = impression.ppi
    clock.start("pose_estimation")
    fit, brms, n_lifted = estimate_pose(source, src, dst, boundary, ppi, impression.shape,
                                        params, rng)
    if fit is None or fit.n_inliers < params.min_pose_inliers:
        got = 0 if fit is None else fit.n_inliers
        return _Round(RoundResult(n_lifted, got, None, float("nan"), float("nan")))
    summary = RoundResult(n_lifted, fit.n_inliers, fit.pose, fit.residual_mm / (25.4 / ppi), brms)
    if previous is not None and rotation_error_deg(fit.pose.rotation,
                                                   previous.rotation) < params.converged_deg:
        return _Round(replace(summary, converged=True), fit=fit)
    clock.start("rigid_transformation")
    try:
        moved = move_to_pose(gallery, fit.pose, params.near_contact_depth_mm)
        clock.start("pose_aware_unwrapping")
        rendering = unwrap_moved(moved, ppi)
    except PipelineError:
        return _Round(summary, fit=fit)
    clock.start("alignment_cropping")
    pa = ex.extract(rendering.unwrapped.image)
    if len(pa.minutiae) < 3:
        return _Round(summary, rendering, fit=fit)
    tpl_pa = build_template(pa.minutiae, ppi)
    _, p_src, p_dst = _matched(tpl_pa, tpl_imp)
    align = fit_rigid(p_src, p_dst, params.align_tol_px)
    chance = None
    if align is not None:
        h, w = impression.shape
        covered = cv2.warpAffine(rendering.unwrapped.image.mask.astype(np.uint8),
                                 align.matrix().astype(np.float32), (w, h),
                                 flags=cv2.INTER_NEAREST) > 0
        chance = chance_matches(align.n_inliers, tpl_imp.minutiae[:, :2],
                                align.apply(tpl_pa.minutiae[:, :2]), covered & region,
                                params.align_tol_px)
    summary = replace(summary, inliers=0 if align is None else align.n_inliers,
                      matched=len(p_src), rms_px=float("nan") if align is None else align.rms_px,
                      chance=chance)
    return _Round(summary, rendering, align, fit, p_src, p_dst)


def _acceptance(best: _Round, params: ContactParams, ppi: float) -> str | None:
    """None when the best round's final alignment passes the test, else why not."""
    n_in, matched = best.inliers, len(best.src)
    if n_in < params.min_inliers:
        return (f"{n_in} matched minutiae fit the final alignment (at least "
                f"{params.min_inliers} needed)")
    ch = best.summary.chance
    if ch is not None and ch.log10_nfa > params.max_log10_nfa:
        return (f"the final alignment's {n_in} inliers could come by chance ({ch.expected:.1f} "
                f"expected under one alignment for {ch.impression_minutiae} and "
                f"{ch.image_minutiae} minutiae on {ch.overlap_px * (25.4 / ppi) ** 2:.0f} mm^2; "
                f"number of false alarms 10^{ch.log10_nfa:.1f}, at most "
                f"10^{params.max_log10_nfa:g} accepted)")
    if n_in / max(matched, 1) < params.min_inlier_fraction:
        return (f"only {n_in} of {matched} matched minutiae fit the final alignment "
                f"(at least {params.min_inlier_fraction:.0%} needed)")
    if best.alignment.rms_px > params.max_rms_px:
        return (f"the final alignment leaves {best.alignment.rms_px:.1f} px RMS (at most "
                f"{params.max_rms_px:g} px accepted)")
    return None


def _in_impression_frame(best: _Round, region: np.ndarray, shape: tuple[int, int],
                         params: ContactParams, ppi: float) -> FingerImage:
    """The best round's image and pixel-to-3D map warped into the impression's frame and
    cropped to its region (grown by ``crop_margin_px``)."""
    un = best.rendering.unwrapped.image
    pix, msk = warp_to_frame(un.pixels, un.mask, best.alignment, shape)
    msk &= crop_region(region, params.crop_margin_px)
    pos_cloud = best.rendering.positions_in_cloud_frame(un.position_map)
    pos = cv2.warpAffine(np.nan_to_num(pos_cloud, nan=0.0).astype(np.float32),
                         best.alignment.matrix().astype(np.float32), (shape[1], shape[0]),
                         flags=cv2.INTER_LINEAR)
    pos[~msk] = np.nan
    return FingerImage(np.where(msk, pix, 0).astype(np.uint8), ppi=ppi,
                       modality=ImageModality.UNWRAPPED_3D, mask=msk, position_map=pos)


def _register(gallery, impression, params, extractor, impression_extraction,
              impression_template) -> ContactRegistration:
    """The body of :func:`register_contact`."""
    ex = extractor or get_extractor("fpstation", keep_maps=True)
    ppi = impression.ppi
    rng = np.random.default_rng(params.seed)
    clock = _Timer()
    clock.start("feature_extraction")
    res = (impression_extraction if impression_extraction is not None
           else extract_impression(ex, impression))
    region = res.mask if res.mask is not None else np.ones(impression.shape, bool)
    empty = empty_field(25.4 / ppi)
    base = dict(pose=None, inliers=0, matched=0, residual_px=float("nan"), pose_inliers=0,
                pose_residual_px=float("nan"), generic_inliers=0, rounds=(), image=None,
                alignment=None, score_generic=0.0, score_pose_aware=float("nan"),
                deformation_generic=empty, deformation_pose_aware=empty,
                impression_minutiae=len(res.minutiae), impression_quality=float(res.quality))

    def finish(registered: bool, reason: str | None, **kw) -> ContactRegistration:
        clock.stop()
        stage = {"general_unwrapping": float(gallery.seconds.get("general_unwrapping", 0.0))}
        stage.update(clock.seconds)
        cpu = {"general_unwrapping": float(gallery.cpu_seconds.get("general_unwrapping", 0.0))}
        cpu.update(clock.cpu)
        fields = dict(base)
        fields.update(kw)
        return ContactRegistration(registered, reason, stage_seconds=stage, stage_cpu_seconds=cpu,
                                   cpu_seconds=time.process_time() - clock.cpu0, **fields)

    if len(res.minutiae) < params.min_impression_minutiae:
        return finish(False, _not_registered(_impression_shortfall(impression, res, params)))
    tpl_imp = impression_template if impression_template is not None else build_template(res.minutiae, ppi)
    base["score_generic"], g_src, g_dst = _matched(gallery.template, tpl_imp)
    boundary = contact_boundary(region, params.boundary_points, params.boundary_inset_px)
    clock.start("alignment_cropping")
    g_fit = fit_rigid(g_src, g_dst, params.align_tol_px)
    base["generic_inliers"] = prev = 0 if g_fit is None else g_fit.n_inliers

    rounds: list[RoundResult] = []
    best: _Round | None = None
    source, src, dst = gallery.generic, g_src, g_dst
    for _ in range(params.max_rounds):           # while the inliers grow and the pose moves
        rnd = _one_round(gallery, source, src, dst, boundary, tpl_imp, impression, region,
                         params, ex, rng, clock, None if best is None else best.fit.pose)
        rounds.append(rnd.summary)
        if rnd.alignment is None and rnd.src is None:
            break                                # no pose, nothing to match at it, or converged
        if best is None or rnd.inliers > best.inliers:
            best = rnd
        if rnd.inliers <= prev:
            break
        prev = rnd.inliers
        source, src, dst = rnd.rendering, rnd.src, rnd.dst

    clock.start("alignment_cropping")
    base["rounds"] = tuple(rounds)
    if best is None:
        r0 = rounds[0]
        if r0.pose is None:
            why = (f"{r0.pose_inliers} of the {len(g_src)} matched minutiae agree on a pose "
                   f"(at least {params.min_pose_inliers} needed)")
        else:
            why = "the 3D finger could not be unwrapped and matched at the estimated pose"
        return finish(False, _not_registered(why))
    base.update(pose=best.fit.pose, pose_inliers=best.fit.n_inliers,
                pose_residual_px=best.fit.residual_mm / (25.4 / ppi), inliers=best.inliers,
                matched=len(best.src),
                residual_px=float("nan") if best.alignment is None else best.alignment.rms_px,
                chance=best.summary.chance)
    failed = _acceptance(best, params, ppi)
    if failed:
        return finish(False, _not_registered(failed))
    image = _in_impression_frame(best, region, impression.shape, params, ppi)
    clock.start("scoring")
    fin = ex.extract(image)
    score_pa, field_pa = 0.0, empty
    if fin.minutiae:
        score_pa, f_src, f_dst = _matched(build_template(fin.minutiae, ppi), tpl_imp)
        field_pa = _loose_field(f_src, f_dst, region, ppi, params.loose_tol_px)
    field_g = _loose_field(g_src, g_dst, region, ppi, params.loose_tol_px)
    return finish(True, None, image=image, alignment=best.alignment, score_pose_aware=score_pa,
                  deformation_generic=field_g, deformation_pose_aware=field_pa)
