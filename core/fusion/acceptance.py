"""Acceptance test of a registration before fusing: are these two scans of one finger, aligned?

Checks on the correspondences (minutia inliers under the final transform) and on the geometry
(overlap area, ICP residual, agreement of the ridge relief in the overlap); each failure is named.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AcceptanceParams:
    """Thresholds of the acceptance test (measured margins: docs/pipeline/fusion.md).

    Attributes
    ----------
    min_inliers : minutia pairs within ``inlier_mm`` under the final transform, needed when the
        fit came from the minutiae (a geometry-only fit is judged by the geometry alone).
    inlier_mm : distance of an inlier minutia pair, mm.
    min_overlap_mm2 : overlap area of the two aligned scans in the mosaic view, mm^2.
    max_residual_mm : largest ICP inlier RMS distance, mm.
    min_ridge_correlation : smallest correlation of the two scans' local depth (ridge relief)
        over the overlap; the same skin gives 0.5-0.95, unrelated skin about 0.
    min_block_inliers, min_block_fraction : a fallback's ridge-block fit needs this many inlier
        blocks and this fraction of its blocks (the same skin: 30-130 blocks, 75-100 %; two
        fingers: at most 14 blocks, 17 %); a weaker fit is not refined further.
    """

    min_inliers: int = 6
    inlier_mm: float = 0.2
    min_overlap_mm2: float = 10.0
    max_residual_mm: float = 0.06
    min_ridge_correlation: float = 0.3
    min_block_inliers: int = 10
    min_block_fraction: float = 0.4


DEFAULT_ACCEPTANCE = AcceptanceParams()


@dataclass(frozen=True)
class FusionChecks:
    """The figures of the acceptance test and its verdict.

    Attributes
    ----------
    method : how the fit was found ("minutiae", "fpfh-ransac", ...).
    inliers : minutia pairs consistent with the final transform.
    residual_mm : ICP inlier RMS distance, mm.
    overlap_mm2 : overlap area in the mosaic view, mm^2.
    overlap_fraction : overlap area over the smaller scan's footprint there.
    ridge_correlation : correlation of the ridge relief over the overlap.
    failures : the failed checks, as sentences (empty when passed).
    fit_inliers, fit_pairs : inliers and pairs of the coarse fit (minutia pairs, or ridge blocks
        for a fallback).
    """

    method: str
    inliers: int
    residual_mm: float
    overlap_mm2: float
    overlap_fraction: float
    ridge_correlation: float
    failures: tuple[str, ...]
    fit_inliers: int = 0
    fit_pairs: int = 0

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        return {"method": self.method, "inliers": self.inliers, "residual_mm": self.residual_mm,
                "overlap_mm2": self.overlap_mm2, "overlap_fraction": self.overlap_fraction,
                "ridge_correlation": self.ridge_correlation, "passed": self.passed,
                "failures": list(self.failures), "fit_inliers": self.fit_inliers,
                "fit_pairs": self.fit_pairs}


def check_blocks(method: str, inliers: int, blocks: int,
                 params: AcceptanceParams = DEFAULT_ACCEPTANCE) -> FusionChecks | None:
    """Pre-check of a fallback's ridge-block fit: None when it may go on to ICP, else the failed
    FusionChecks (so the attempt is reported without refining it)."""
    if inliers >= params.min_block_inliers and inliers >= params.min_block_fraction * max(blocks, 1):
        return None
    why = (f"only {inliers} of {blocks} ridge blocks agree on one alignment (at least "
           f"{params.min_block_inliers} and {params.min_block_fraction:.0%} needed)")
    return FusionChecks(method, 0, float("nan"), 0.0, 0.0, float("nan"), (why,), int(inliers), int(blocks))


def check_fusion(method: str, inliers: int, residual_mm: float, overlap_mm2: float,
                 overlap_fraction: float, ridge_correlation: float,
                 params: AcceptanceParams = DEFAULT_ACCEPTANCE) -> FusionChecks:
    """Apply the acceptance test.

    Parameters
    ----------
    method : "minutiae" or a geometry-only method name.
    inliers, residual_mm, overlap_mm2, overlap_fraction, ridge_correlation : see FusionChecks.
    params : AcceptanceParams.

    Returns
    -------
    FusionChecks (``passed`` when no check failed).
    """
    fails = []
    if overlap_mm2 < params.min_overlap_mm2:
        fails.append(f"the aligned scans overlap on {overlap_mm2:.1f} mm^2 only "
                     f"(at least {params.min_overlap_mm2:g} needed)")
    if not np.isfinite(ridge_correlation) or ridge_correlation < params.min_ridge_correlation:
        fails.append(f"the ridges do not coincide in the overlap (relief correlation "
                     f"{ridge_correlation:.2f} < {params.min_ridge_correlation:g}): different fingers, "
                     "or a wrong alignment")
    if not np.isfinite(residual_mm) or residual_mm > params.max_residual_mm:
        fails.append(f"the surfaces stay {residual_mm:.3f} mm apart after ICP "
                     f"(at most {params.max_residual_mm:g} mm)")
    if method == "minutiae" and inliers < params.min_inliers:
        fails.append(f"only {inliers} minutia pairs agree with the alignment "
                     f"(at least {params.min_inliers} needed)")
    return FusionChecks(method, int(inliers), float(residual_mm), float(overlap_mm2),
                        float(overlap_fraction), float(ridge_correlation), tuple(fails))
