"""Fusion of two side scans into one cloud (paper: "3D Fingerprint Fusion"): the steps in order.

Correspondences, coarse fit (or the geometry-only fallback), ICP, acceptance test, seam-aware
mosaicking and the fusion error; one FusionResult with the stage times and a reason when declined.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np

from core.errors import PipelineError, PointCloudError
from core.fusion.acceptance import DEFAULT_ACCEPTANCE, AcceptanceParams, FusionChecks, check_blocks, \
    check_fusion
from core.fusion.coarse import RigidFit, coarse_rigid_fit
from core.fusion.correspondences import Correspondences, ScanFeatures, minutia_correspondences, \
    render_scan, scan_features
from core.fusion.error import DepthDiscrepancy, depth_discrepancy
from core.fusion.blocks import ScanGeometry, refine_with_blocks
from core.fusion.cylinder import cylinder_registration
from core.fusion.global_registration import DEFAULT_VOXEL_MM, geometric_registration
from core.fusion.mosaic import DEFAULT_BAND_MM, DEFAULT_LAMBDA, Mosaic, AlignedScan, mosaic
from core.fusion.projection import Grid, OrthoMaps, bisector_frame, project, shared_grid
from core.fusion.refine import DEFAULT_STAGES, Refinement, refine_icp
from core.image import DEFAULT_PPI
from core.pointcloud import PointCloud
from core.fusion import transforms
from core.pose import Pose
from core.visualize import DEFAULT_RADIUS_MM

#: Names of the timed stages, in order (``FusionResult.stage_seconds`` keys).
STAGES = ("render", "minutiae", "match", "coarse", "fallback", "refine", "project", "mosaic")
#: Methods a FusionResult can report: the minutia fit, the fallbacks, or none.
METHODS = ("minutiae", "ridge", "fpfh-ransac", "fpfh-fgr", "none")
#: Geometry-only fallbacks, tried in the order given by ``FusionParams.fallback``.
FALLBACKS = ("ridge", "fpfh-ransac", "fpfh-fgr")


@dataclass(frozen=True)
class FusionParams:
    """Parameters of the fusion (lengths in mm).

    Attributes
    ----------
    radius_mm, ppi : local-depth radius and image resolution of the renderings.
    min_points : a scan with fewer points is declined (a fingertip scan has 10^5 or more).
    extractor : minutiae extractor name.
    ransac_threshold_mm : inlier distance of the coarse minutia fit.
    min_coarse_inliers : a minutia fit with fewer inliers goes to the fallback directly.
    fallback : the geometry-only fallbacks tried, in order, when the minutia fit is missing or
        fails the acceptance test: "ridge" (finger axis from the shape, then the relief
        correlated on a cylinder about it), "fpfh-ransac" / "fpfh-fgr" (Open3D FPFH features with
        RANSAC or fast global registration); each global step is refined by ridge blocks and ICP.
        An empty tuple turns the fallback off.
    fallback_voxel_mm : voxel of the FPFH fallbacks' downsampled clouds.
    icp_stages : ICP (max correspondence distance, Tukey width) stages.
    icp_overlap_mm : distance within which points count as overlapping after the coarse fit
        (the fallback uses 2.5 times this: its coarse fit is looser).
    icp_max_source, icp_max_target : overlap subsample sizes for ICP.
    grid_mm : projection grid size k of the mosaicking (and of the fusion error).
    lam : lambda of the seam penalty.
    band_mm : half-width of the blending band around the seam.
    acceptance : AcceptanceParams.
    seed : random seed of RANSAC and of the subsampling (results are reproducible).
    """

    radius_mm: float = DEFAULT_RADIUS_MM
    ppi: float = DEFAULT_PPI
    min_points: int = 2000
    extractor: str = "fpstation"
    ransac_threshold_mm: float = 0.2
    min_coarse_inliers: int = 5
    fallback: tuple = ("ridge", "fpfh-ransac")
    fallback_voxel_mm: float = DEFAULT_VOXEL_MM
    icp_stages: tuple = DEFAULT_STAGES
    icp_overlap_mm: float = 0.4
    icp_max_source: int = 10000
    icp_max_target: int = 40000
    grid_mm: float = 0.1
    lam: float = DEFAULT_LAMBDA
    band_mm: float = DEFAULT_BAND_MM
    acceptance: AcceptanceParams = DEFAULT_ACCEPTANCE
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = [f for f in self.fallback if f not in FALLBACKS]
        if unknown:
            raise PipelineError(f"unknown fusion fallback {unknown[0]!r}: use any of {FALLBACKS}")


DEFAULT_FUSION = FusionParams()


@dataclass(frozen=True, eq=False)
class FusionDiagnostics:
    """What the report pictures are drawn from (kept in memory, not stored).

    Attributes
    ----------
    left, right : ScanFeatures (renderings, minutiae) of the two scans, or None.
    correspondences : Correspondences, or None.
    mosaic_pose : Pose, left frame -> mosaic frame.
    grid : Grid of the mosaic projection.
    maps_left, maps_right : OrthoMaps of the aligned scans.
    discrepancy : DepthDiscrepancy.
    mosaic : Mosaic (penalty maps, seam, side map, band).
    attempts : one FusionChecks per registration tried, in order.
    """

    left: ScanFeatures | None = None
    right: ScanFeatures | None = None
    correspondences: Correspondences | None = None
    mosaic_pose: Pose | None = None
    grid: Grid | None = None
    maps_left: OrthoMaps | None = None
    maps_right: OrthoMaps | None = None
    discrepancy: DepthDiscrepancy | None = None
    mosaic: Mosaic | None = None
    attempts: tuple = ()


@dataclass(frozen=True, eq=False)
class FusionResult:
    """The fusion of a left and a right scan.

    Attributes
    ----------
    fused : PointCloud in the left scan's frame (mm) with normals and the attributes ``source``
        (int8: 0 left, 1 right, 2 blended) and ``depth`` (local depth, mm); None when not fused.
    transform : Pose, right scan frame -> left scan frame; None when no registration passed.
    method : "minutiae", "fpfh-ransac" / "fpfh-fgr" (the geometry-only fallback) or "none".
    inliers : inlier pairs of the accepted coarse fit: minutia pairs (method "minutiae") or
        ridge-block pairs (a fallback); ``checks.inliers`` counts the minutia pairs consistent
        with the final transform.
    correspondences : minutia pairs found by matching.
    fusion_error_mm : mean absolute depth discrepancy in the overlap (the paper's metric), mm.
    residual_rms_mm : ICP inlier RMS distance between the aligned scans, mm.
    checks : FusionChecks of the accepted registration (or of the last one tried).
    seam : (K, 2) int (row, col) seam pixels of the mosaic grid, or None.
    mosaicked : a seam was built (False: one scan contained the other, see ``note``).
    note : why mosaicking was skipped, or None.
    reason : None when fused, else "not fused: ..." saying why.
    stage_seconds, stage_cpu_seconds : wall and CPU seconds per stage (:data:`STAGES`).
    diagnostics : FusionDiagnostics for the report pictures.
    """

    fused: PointCloud | None
    transform: Pose | None
    method: str
    inliers: int
    correspondences: int
    fusion_error_mm: float
    residual_rms_mm: float
    checks: FusionChecks | None
    seam: np.ndarray | None
    mosaicked: bool
    note: str | None
    reason: str | None
    stage_seconds: dict = field(default_factory=dict)
    stage_cpu_seconds: dict = field(default_factory=dict)
    diagnostics: FusionDiagnostics = field(default_factory=FusionDiagnostics, repr=False)

    @property
    def ok(self) -> bool:
        """The scans were fused."""
        return self.reason is None

    def summary(self) -> dict:
        """JSON-ready figures (no arrays)."""
        return {
            "fused": self.ok, "reason": self.reason, "method": self.method, "inliers": self.inliers,
            "correspondences": self.correspondences, "fusion_error_mm": self.fusion_error_mm,
            "residual_rms_mm": self.residual_rms_mm, "mosaicked": self.mosaicked, "note": self.note,
            "points": len(self.fused) if self.fused is not None else 0,
            "transform": self.transform.to_dict() if self.transform is not None else None,
            "checks": self.checks.to_dict() if self.checks is not None else None,
            "seam_pixels": int(len(self.seam)) if self.seam is not None else 0,
            "stage_seconds": dict(self.stage_seconds), "stage_cpu_seconds": dict(self.stage_cpu_seconds),
        }


class _Timer:
    """Wall and CPU seconds per named stage (added up when a stage runs twice)."""

    def __init__(self) -> None:
        self.wall = {name: 0.0 for name in STAGES}
        self.cpu = {name: 0.0 for name in STAGES}

    @contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[name] += time.perf_counter() - t0
            self.cpu[name] += time.process_time() - c0


def _check_scan(cloud, name: str, min_points: int) -> str | None:
    """Validate one input cloud: raise on what no fusion can fix, or say why it is declined."""
    if not isinstance(cloud, PointCloud):
        raise PointCloudError(f"the {name} scan must be a PointCloud, got {type(cloud).__name__}")
    if len(cloud) < min_points:
        return f"the {name} scan has {len(cloud)} points; fusion needs at least {min_points}"
    cloud.check_millimetres()
    return None


def _declined(reason: str, timer: _Timer, *, diagnostics: FusionDiagnostics | None = None,
              checks: FusionChecks | None = None, correspondences: int = 0) -> FusionResult:
    return FusionResult(None, None, "none", checks.inliers if checks else 0, correspondences,
                        float("nan"), checks.residual_mm if checks else float("nan"), checks, None,
                        False, None, "not fused: " + reason, timer.wall, timer.cpu,
                        diagnostics or FusionDiagnostics())


@dataclass(frozen=True, eq=False)
class _Attempt:
    """One registration tried: its fit, refinement, projections and acceptance figures."""

    fit: RigidFit
    refinement: Refinement | None
    checks: FusionChecks
    mosaic_pose: Pose | None = None
    grid: Grid | None = None
    sides: tuple | None = None
    discrepancy: DepthDiscrepancy | None = None


def fuse(left: PointCloud, right: PointCloud, params: FusionParams = DEFAULT_FUSION) -> FusionResult:
    """Register the right scan onto the left one and mosaic them into one cloud.

    Steps: render both scans (generic view, unwrapped image with its pixel-to-3D map), extract
    minutiae, match them once (MCC + spectral correspondences) and lift the pairs to 3D; coarse
    rigid fit (RANSAC + Kabsch); if it has too few inliers or fails the acceptance test, the
    geometry-only fallback; ICP on the overlap; the acceptance test (minutia inliers, overlap,
    residual, ridge agreement); seam-aware mosaicking; the fusion error.

    Parameters
    ----------
    left, right : PointCloud of the left and right side scans, each in its scanner frame
        (looking along -z), millimetres.
    params : FusionParams.

    Returns
    -------
    FusionResult (``reason`` set and ``fused`` None when the scans are not fused: too few points,
    identical scans, no registration passing the acceptance test).

    Raises
    ------
    PointCloudError : an input is not a PointCloud, or is in metres.
    """
    timer = _Timer()
    for cloud, name in ((left, "left"), (right, "right")):
        why = _check_scan(cloud, name, params.min_points)
        if why:
            return _declined(why, timer)
    if len(left) == len(right) and np.array_equal(left.points, right.points):
        return _declined("the left and right scans are the same capture (identical points); "
                         "take the other side of the finger", timer)
    with timer("render"):
        rl = render_scan(left, radius_mm=params.radius_mm, ppi=params.ppi)
        rr = render_scan(right, radius_mm=params.radius_mm, ppi=params.ppi)
    with timer("minutiae"):
        fl = scan_features(rl, extractor=params.extractor)
        fr = scan_features(rr, extractor=params.extractor)
    with timer("match"):
        corr = minutia_correspondences(fl, fr)
    with timer("coarse"):
        fit = coarse_rigid_fit(corr, threshold_mm=params.ransac_threshold_mm, seed=params.seed)
    scans = _ScanPair(left, right, rl, rr, corr)
    attempts = []
    if fit is not None and fit.n_inliers >= params.min_coarse_inliers:
        attempts.append(_try(fit, scans, params, timer, params.icp_overlap_mm))
    if not (attempts and attempts[-1].checks.passed):
        for attempt in _fallback_attempts(scans, params, timer):
            attempts.append(attempt)
            if attempt.checks.passed:
                break
    diag = FusionDiagnostics(fl, fr, corr, attempts=tuple(a.checks for a in attempts))
    accepted = next((a for a in attempts if a.checks.passed), None)
    if accepted is None:
        if not attempts:
            why = (f"no registration found: {len(corr)} minutia correspondences, "
                   f"{fit.n_inliers if fit else 0} consistent (at least {params.min_coarse_inliers} "
                   "needed), and the geometry-only fallback "
                   f"{'is off' if not params.fallback else 'found no consistent ridge blocks'}")
            return _declined(why, timer, diagnostics=diag, correspondences=len(corr))
        last = attempts[-1]
        why = "; ".join(f"{a.checks.method}: " + ", ".join(a.checks.failures) for a in attempts)
        return _declined(why, timer, diagnostics=diag, checks=last.checks, correspondences=len(corr))
    with timer("mosaic"):
        a_side, b_side = accepted.sides
        mos = mosaic(a_side, b_side, lam=params.lam, band_mm=params.band_mm)
        back = accepted.mosaic_pose.inverse()
        fused = PointCloud(transforms.apply(back, mos.points), transforms.rotate(back, mos.normals),
                           {"source": mos.source, "depth": mos.depth.astype(np.float32)})
    diag = FusionDiagnostics(fl, fr, corr, accepted.mosaic_pose, accepted.grid, a_side.maps, b_side.maps,
                             accepted.discrepancy, mos, tuple(a.checks for a in attempts))
    return FusionResult(fused, accepted.refinement.pose, accepted.fit.method, accepted.fit.n_inliers,
                        len(corr), accepted.discrepancy.mean_abs_mm, accepted.refinement.inlier_rmse_mm,
                        accepted.checks, mos.seam, mos.seam is not None, mos.skipped, None,
                        timer.wall, timer.cpu, diag)


@dataclass(frozen=True, eq=False)
class _ScanPair:
    """The two input scans with their renderings and minutia correspondences."""

    left: PointCloud
    right: PointCloud
    rendering_left: object
    rendering_right: object
    corr: Correspondences

    @property
    def geometry_left(self) -> ScanGeometry:
        d = self.rendering_left.depth
        return ScanGeometry(self.left.points, d.normals, d.depth)

    @property
    def geometry_right(self) -> ScanGeometry:
        d = self.rendering_right.depth
        return ScanGeometry(self.right.points, d.normals, d.depth)


def _fallback_attempts(scans: _ScanPair, params: FusionParams, timer: _Timer):
    """Yield the fallbacks' attempts in order: each global step's candidates, refined by ridge
    blocks, pre-checked, then refined by ICP and tested (the caller stops at the first accepted)."""
    for name in params.fallback:
        with timer("fallback"):
            rough = _rough_fits(name, scans, params)
        for guess in rough:
            with timer("fallback"):
                refined = refine_with_blocks(scans.geometry_left, scans.geometry_right, guess.pose,
                                             method=name, seed=params.seed)
            if refined is None:
                continue
            weak = check_blocks(name, refined.n_inliers, len(refined.inliers), params.acceptance)
            yield _Attempt(refined, None, weak) if weak is not None else \
                _try(refined, scans, params, timer, params.icp_overlap_mm)


def _rough_fits(name: str, scans: _ScanPair, params: FusionParams) -> tuple:
    """The global step of one fallback: candidate rough fits, best first (may be empty)."""
    gl, gr = scans.geometry_left, scans.geometry_right
    if name == "ridge":
        try:
            return cylinder_registration(gl.points, gl.normals, gl.depth, gr.points, gr.normals, gr.depth).fits
        except PipelineError:
            return ()
    fit = geometric_registration(gr.points, gr.normals, gl.points, gl.normals, voxel_mm=params.fallback_voxel_mm,
                                 method="fgr" if name == "fpfh-fgr" else "ransac", seed=params.seed)
    return () if fit is None else (fit,)


def _try(fit: RigidFit, scans: _ScanPair, params: FusionParams, timer: _Timer, overlap_mm: float) -> _Attempt:
    """Refine one coarse fit by ICP, project both scans in the mosaic view, apply the acceptance test."""
    attempt = _refine_and_check(fit, scans, params, timer, overlap_mm)
    checks = replace(attempt.checks, fit_inliers=fit.n_inliers, fit_pairs=len(fit.inliers))
    return replace(attempt, checks=checks)


def _refine_and_check(fit: RigidFit, scans: _ScanPair, params: FusionParams, timer: _Timer,
                      overlap_mm: float) -> _Attempt:
    rl, rr = scans.rendering_left, scans.rendering_right
    with timer("refine"):
        try:
            ref = refine_icp(scans.right.points, scans.left.points, rl.depth.normals, fit.pose,
                             stages=params.icp_stages, overlap_mm=overlap_mm,
                             max_source=params.icp_max_source, max_target=params.icp_max_target,
                             seed=params.seed)
        except PipelineError as exc:
            checks = FusionChecks(fit.method, 0, float("nan"), 0.0, 0.0, float("nan"), (str(exc),))
            return _Attempt(fit, None, checks)
    with timer("project"):
        pose = ref.pose
        inl = 0
        if len(scans.corr):
            d = np.linalg.norm(transforms.apply(pose, scans.corr.source) - scans.corr.target, axis=1)
            inl = int(np.count_nonzero(d < params.acceptance.inlier_mm))
        m_pose = bisector_frame(pose, scans.left.points.mean(axis=0))
        to_mosaic_right = m_pose @ pose
        pa = transforms.apply(m_pose, scans.left.points)
        na = transforms.rotate(m_pose, rl.depth.normals)
        pb = transforms.apply(to_mosaic_right, scans.right.points)
        nb = transforms.rotate(to_mosaic_right, rr.depth.normals)
        try:
            grid = shared_grid([pa, pb], params.grid_mm)
        except PipelineError as exc:
            checks = FusionChecks(fit.method, inl, ref.inlier_rmse_mm, 0.0, 0.0, float("nan"), (str(exc),))
            return _Attempt(fit, ref, checks)
        ma = project(pa, na, rl.depth.depth, grid)
        mb = project(pb, nb, rr.depth.depth, grid)
        disc = depth_discrepancy(ma, mb)
        smaller = max(min(int(ma.mask.sum()), int(mb.mask.sum())), 1)
        checks = check_fusion(fit.method, inl, ref.inlier_rmse_mm, disc.area_mm2,
                              disc.pixels / smaller, disc.ridge_correlation, params.acceptance)
    return _Attempt(fit, ref, checks, m_pose, grid,
                    (AlignedScan(pa, na, rl.depth.depth, ma), AlignedScan(pb, nb, rr.depth.depth, mb)), disc)
