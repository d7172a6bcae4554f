"""Template comparison: the MCC global score with relaxation (LSS-R or LSA-R), and
correspondences by spectral matching (Leordeanu and Hebert, ICCV 2005).

Everything is vectorised over cylinder pairs; loops run over relaxation iterations only.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from core.errors import InputError
from core.minutiae.mcc import DEFAULT_MCC, MCCParams, MCCTemplate, _dphi, abs_dphi, \
    build_template, local_similarity, psi


@dataclass(frozen=True)
class MatchParams:
    """Global-score and correspondence parameters (Cappelli et al. 2010, Table 2).

    Attributes
    ----------
    min_np, max_np, mu_p, tau_p : number of top pairs n_P averaged by the score (4, 12, 30, 2/5;
        the paper has mu_P = 20: with 30 a template of fewer than about 30 minutiae, a partial
        print, is scored on fewer pairs, see docs/pipeline/minutiae.md).
    n_rel, w_r : relaxation iterations and weight (5, 1/2).
    mu_rho, tau_rho : sigmoids of the pair compatibility rho on distance (5 px at 500 ppi,
        -8/5), direction difference (pi/12, -30) and radial angle (pi/12, -30).
    consolidation : "lss-r" (the n_R top cells of the similarity matrix, Local Similarity Sort,
        default) or "lsa-r" (pairs chosen one-to-one by the Hungarian algorithm, the paper's
        Local Similarity Assignment).
    spectral_candidates : candidate assignments for spectral matching (top local similarities).
    spectral_min_compat : an assignment joins the spectral solution only when its mean
        compatibility with the pairs already chosen is at least this.
    quality_power : the relaxation starts from the local similarity times
        (q_a q_b / 100^2)^(quality_power / 2), q the minutiae's ISO quality (0: quality unused).
    quality_select : the initial pairs are chosen on the local similarity times the same factor
        with this exponent instead (0: chosen on the local similarity alone). Both are off by
        default (docs/pipeline/minutiae.md).
    """

    min_np: int = 4
    max_np: int = 12
    mu_p: float = 30.0
    tau_p: float = 0.4
    n_rel: int = 5
    w_r: float = 0.5
    mu_rho: tuple = (5.0, np.pi / 12, np.pi / 12)
    tau_rho: tuple = (-8.0 / 5.0, -30.0, -30.0)
    spectral_candidates: int = 80
    spectral_min_compat: float = 0.3
    consolidation: str = "lss-r"
    quality_power: float = 0.0
    quality_select: float = 0.0


DEFAULT_MATCH = MatchParams()


@dataclass
class MatchResult:
    """Result of comparing two templates.

    Attributes
    ----------
    score : MCC relaxed global similarity in [0, 1] (LSS-R by default, see MatchParams).
    pairs : (K, 2) int indices (into a's and b's minutiae) of the corresponding minutiae found by
        spectral matching, best first.
    weights : (K,) float64 principal-eigenvector weight of each pair.
    """

    score: float
    pairs: np.ndarray
    weights: np.ndarray


def n_pairs(na: int, nb: int, q: MatchParams = DEFAULT_MATCH) -> int:
    """n_P of the paper (eq. 23): how many top pairs the global score averages."""
    z = psi(min(na, nb), q.mu_p, q.tau_p)
    return int(q.min_np + round(float(z) * (q.max_np - q.min_np)))


def compatibility(a: MCCTemplate, b: MCCTemplate, ia: np.ndarray, ib: np.ndarray,
                  q: MatchParams = DEFAULT_MATCH) -> np.ndarray:
    """Pairwise geometric compatibility rho(t, k) of assignments (eq. 25).

    Parameters
    ----------
    a, b : MCCTemplate; ia, ib : (K,) indices into a.xy / b.xy of K assignments.

    Returns
    -------
    (K, K) float64 in [0, 1], the product of three sigmoids of the differences in distance,
    relative direction and radial angle; the diagonal is 0.
    """
    ga, gb = a.geometry(), b.geometry()
    sa, sb = np.ix_(ia, ia), np.ix_(ib, ib)
    d1 = np.abs(ga.distance[sa] - gb.distance[sb])
    turn = _dphi(a.angle[ia], b.angle[ib])                        # rotation each pair implies
    d2 = abs_dphi(turn[:, None], turn[None, :])
    d3 = abs_dphi(ga.radial[sa], gb.radial[sb])
    rho = (psi(d1, q.mu_rho[0], q.tau_rho[0]) * psi(d2, q.mu_rho[1], q.tau_rho[1])
           * psi(d3, q.mu_rho[2], q.tau_rho[2]))
    np.fill_diagonal(rho, 0.0)
    return rho


def initial_pairs(gamma: np.ndarray, consolidation: str = "lss-r"):
    """The n_R = min(n_A, n_B) cylinder pairs the relaxation starts from.

    Parameters
    ----------
    gamma : (n_A, n_B) local similarity matrix.
    consolidation : "lsa-r": a one-to-one assignment maximising the total similarity
        (Hungarian algorithm, the paper's LSA); "lss-r": the n_R largest cells (LSS).

    Returns
    -------
    r, c : (K,) int row and column indices (pairs with zero similarity dropped).
    """
    na, nb = gamma.shape
    nr = min(na, nb)
    if consolidation == "lsa-r":
        r, c = linear_sum_assignment(gamma, maximize=True)
    elif consolidation == "lss-r":
        flat = gamma.ravel()
        top = np.argpartition(-flat, nr - 1)[:nr] if nr < flat.size else np.arange(flat.size)
        r, c = np.divmod(top, nb)
    else:
        raise InputError(f"unknown consolidation {consolidation!r}; use 'lsa-r' or 'lss-r'")
    keep = gamma[r, c] > 0
    return r[keep], c[keep]


def relaxed_score(a: MCCTemplate, b: MCCTemplate, gamma: np.ndarray,
                  q: MatchParams = DEFAULT_MATCH) -> float:
    """Global score with relaxation (LSS-R / LSA-R, Cappelli et al. 2010, section 4.3).

    The n_R initial pairs (see :func:`initial_pairs`) are relaxed n_rel times with the
    compatibility rho, lambda_t <- w_R lambda_t + (1 - w_R) sum_k rho(t, k) lambda_k / (n_R - 1)
    (eq. 24); the n_P pairs of highest efficiency (relaxed / initial similarity) are averaged.

    Parameters
    ----------
    a, b : MCCTemplate; gamma : (len(a), len(b)) local similarity matrix.

    Returns
    -------
    float in [0, 1].
    """
    na, nb = gamma.shape
    if na == 0 or nb == 0:
        return 0.0
    sel = gamma
    if q.quality_select:
        qa = a.minutiae[a.index, 4] / 100.0
        qb = b.minutiae[b.index, 4] / 100.0
        sel = gamma * np.maximum(qa[:, None] * qb[None, :], 1e-4) ** (q.quality_select / 2)
    r, c = initial_pairs(sel, q.consolidation)
    if r.size == 0:
        return 0.0
    lam0 = gamma[r, c]
    if q.quality_power:
        qa = a.minutiae[a.index[r], 4] / 100.0
        qb = b.minutiae[b.index[c], 4] / 100.0
        lam0 = lam0 * np.maximum(qa * qb, 1e-4) ** (q.quality_power / 2)
    rho = compatibility(a, b, a.index[r], b.index[c], q)
    lam = lam0.copy()
    denom = max(len(r) - 1, 1)
    for _ in range(q.n_rel):
        lam = q.w_r * lam + (1 - q.w_r) * (rho @ lam) / denom
    eff = lam / lam0
    npairs = min(n_pairs(na, nb, q), len(r))
    best = np.argpartition(-eff, npairs - 1)[:npairs]
    return float(lam[best].mean())


def lss_r(a: MCCTemplate, b: MCCTemplate, gamma: np.ndarray) -> float:
    """The LSS-R score of the paper (:func:`relaxed_score` with consolidation "lss-r")."""
    return relaxed_score(a, b, gamma, replace(DEFAULT_MATCH, consolidation="lss-r"))


def lsa_r(a: MCCTemplate, b: MCCTemplate, gamma: np.ndarray) -> float:
    """The LSA-R score of the paper (:func:`relaxed_score` with consolidation "lsa-r")."""
    return relaxed_score(a, b, gamma, replace(DEFAULT_MATCH, consolidation="lsa-r"))


def principal_eigenvector(m: np.ndarray, iterations: int = 50, tol: float = 1e-6) -> np.ndarray:
    """Principal eigenvector of a symmetric non-negative matrix by power iteration.

    Parameters
    ----------
    m : (K, K) symmetric, entries >= 0.

    Returns
    -------
    (K,) unit vector with entries >= 0 (Perron vector).
    """
    x = np.full(len(m), 1.0 / np.sqrt(max(len(m), 1)))
    for _ in range(iterations):
        y = m @ x
        n = np.linalg.norm(y)
        if n == 0:
            return x
        y /= n
        if np.abs(y - x).max() < tol:
            return y
        x = y
    return x


def spectral_correspondences(a: MCCTemplate, b: MCCTemplate, gamma: np.ndarray,
                             q: MatchParams = DEFAULT_MATCH):
    """Minutia correspondences by spectral matching (Leordeanu and Hebert 2005).

    Candidate assignments are the top local similarities; the affinity matrix holds the local
    similarity on its diagonal and the geometric compatibility rho between non-conflicting
    assignments elsewhere; its principal eigenvector ranks the assignments, which are taken
    greedily while they conflict with none taken and agree with those taken.

    Returns
    -------
    pairs : (K, 2) int indices into a.minutiae and b.minutiae; weights : (K,) float64.
    """
    na, nb = gamma.shape
    empty = np.zeros((0, 2), np.intp), np.zeros(0)
    if na == 0 or nb == 0:
        return empty
    flat = gamma.ravel()
    k = min(q.spectral_candidates, int((flat > 0).sum()))
    if k == 0:
        return empty
    top = np.argpartition(-flat, k - 1)[:k]
    r, c = np.divmod(top, nb)
    ia, ib = a.index[r], b.index[c]
    rho = compatibility(a, b, ia, ib, q)
    conflict = (r[:, None] == r[None, :]) | (c[:, None] == c[None, :])
    m = np.where(conflict, 0.0, rho)
    m[np.diag_indices(k)] = flat[top]
    x = principal_eigenvector(m)
    order = np.argsort(-x)
    chosen = []
    blocked = np.zeros(k, bool)
    agreement = np.zeros(k)                # sum of rho with the assignments chosen so far
    for t in order[x[order] > 1e-9]:                               # at most k greedy steps
        if blocked[t]:
            continue
        if chosen and agreement[t] < q.spectral_min_compat * len(chosen):
            continue
        chosen.append(t)
        blocked |= conflict[t]
        agreement += rho[:, t]
    chosen = np.array(chosen, np.intp)
    return np.stack([ia[chosen], ib[chosen]], axis=1), x[chosen]


def match(a, b, ppi_a: float = 500.0, ppi_b: float = 500.0, correspondences: bool = True,
          mcc: MCCParams = DEFAULT_MCC, q: MatchParams = DEFAULT_MATCH) -> MatchResult:
    """Compare two templates.

    Parameters
    ----------
    a, b : MCCTemplate, or minutiae (list of Minutia or (N, 5) array) at ``ppi_a`` / ``ppi_b``.
    correspondences : also find the corresponding minutiae (spectral matching).

    Returns
    -------
    MatchResult.
    """
    ta = a if isinstance(a, MCCTemplate) else build_template(a, ppi_a, mcc)
    tb = b if isinstance(b, MCCTemplate) else build_template(b, ppi_b, mcc)
    gamma = local_similarity(ta, tb, mcc)
    score = relaxed_score(ta, tb, gamma, q)
    if correspondences:
        pairs, weights = spectral_correspondences(ta, tb, gamma, q)
    else:
        pairs, weights = np.zeros((0, 2), np.intp), np.zeros(0)
    return MatchResult(score, pairs, weights)
