"""The fast matcher gives the old matcher's results: a saved reference and literal formulas.

``fixtures/mcc-reference-dc5dd06.npz`` holds minutiae of real FVC prints (four sets) and of
phantom unwrapped scans and photos (97-226 minutiae), and the scores, similarity figures and
correspondences that the implementation of commit dc5dd06 (dense cylinders) computed for every
pair of them (``benchmarks/mcc_reference.py``).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from core.minutiae.match import DEFAULT_MATCH, match, relaxed_score
from core.minutiae.mcc import (DEFAULT_MCC, _cells_near_hull, build_template, cell_offsets,
                               disc_cells, hull_depth, hull_distance, local_similarity, psi)

REFERENCE = Path(__file__).resolve().parents[1] / "fixtures" / "mcc-reference-dc5dd06.npz"


@pytest.fixture(scope="module")
def reference():
    ref = np.load(REFERENCE)
    names = [str(n) for n in ref["names"]]
    templates = {n: build_template(ref[f"m:{n}"], float(ref[f"ppi:{n}"])) for n in names}
    return ref, names, templates


def test_reference_covers_large_templates(reference):
    ref, names, _ = reference
    sizes = [len(ref[f"m:{n}"]) for n in names]
    assert len(names) == 16 and max(sizes) >= 220 and min(sizes) < 60


def test_valid_cylinders_are_the_reference_ones(reference):
    ref, names, templates = reference
    for n in names:
        assert np.array_equal(templates[n].index, ref[f"valid:{n}"]), n


def test_scores_and_correspondences_equal_the_reference(reference):
    ref, _, templates = reference
    lsa = replace(DEFAULT_MATCH, consolidation="lsa-r")
    for k, (a, b) in enumerate(ref["pair_names"]):
        ta, tb = templates[str(a)], templates[str(b)]
        r = match(ta, tb)
        g = local_similarity(ta, tb)
        lss_ref, lsa_ref, g_sum, g_max, g_count = ref["figures"][k]
        assert r.score == pytest.approx(lss_ref, abs=1e-12), (a, b)
        assert relaxed_score(ta, tb, g, lsa) == pytest.approx(lsa_ref, abs=1e-12), (a, b)
        assert g.sum() == pytest.approx(g_sum, rel=1e-12, abs=1e-12)
        assert g.max(initial=0.0) == pytest.approx(g_max, abs=1e-12)
        assert int((g > 0).sum()) == int(g_count)
        assert np.array_equal(r.pairs, ref[f"pairs:{k}"]), (a, b)
        assert np.allclose(r.weights, ref[f"weights:{k}"], atol=1e-9)


def literal_cylinders(arr: np.ndarray, p=DEFAULT_MCC):
    """Eqs. 2-8 of Cappelli et al. cell by cell (loops over cylinders and cells): values (N, C, ND)
    and the hull test of each cell (N, C)."""
    from scipy.special import erf

    xy = np.stack([arr[:, 0], -arr[:, 1]], axis=1)
    ang = np.mod(arr[:, 2], 2 * np.pi)
    off = cell_offsets(p)
    dd = 2 * np.pi / p.nd
    phik = -np.pi + (np.arange(1, p.nd + 1) - 0.5) * dd
    values = np.zeros((len(arr), len(off), p.nd))
    ok = np.zeros((len(arr), len(off)), bool)
    for m in range(len(arr)):
        c, s = np.cos(ang[m]), np.sin(ang[m])
        for ci, (ox, oy) in enumerate(off):
            centre = xy[m] + np.array([c * ox - s * oy, s * ox + c * oy])
            ok[m, ci] = (np.hypot(ox, oy) <= p.radius
                         and hull_distance(xy, centre[None])[0] <= p.omega)
            for k in range(p.nd):
                total = 0.0
                for t in range(len(arr)):
                    d = np.hypot(*(centre - xy[t]))
                    if t == m or d > 3 * p.sigma_s:
                        continue
                    gs = np.exp(-d * d / (2 * p.sigma_s ** 2)) / (p.sigma_s * np.sqrt(2 * np.pi))
                    dtheta = np.mod(ang[m] - ang[t] + np.pi, 2 * np.pi) - np.pi
                    alpha = np.mod(phik[k] - dtheta + np.pi, 2 * np.pi) - np.pi
                    kk = p.sigma_d * np.sqrt(2)
                    total += gs * 0.5 * (erf((alpha + dd / 2) / kk) - erf((alpha - dd / 2) / kk))
                values[m, ci, k] = psi(total, p.mu_psi, p.tau_psi) if ok[m, ci] else 0.0
    return values, ok


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 10), spread=st.floats(20, 200))
@example(seed=2, n=10, spread=200.0)             # 9 of 10 cylinders valid
def test_cylinders_equal_the_literal_formulas(seed, n, spread):
    rng = np.random.default_rng(seed)
    arr = np.zeros((n, 5))
    arr[:, :2] = rng.uniform(200, 200 + spread, (n, 2))
    arr[:, 2] = rng.uniform(0, 2 * np.pi, n)
    arr[1, :2] = arr[0, :2] + 0.5               # two minutiae almost on top of each other
    t = build_template(arr)
    values, ok = literal_cylinders(arr)
    xy = arr[:, :2]
    others = (np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1)) <= 70 + 28).sum(1) - 1
    literal_valid = (ok.sum(axis=1) / len(disc_cells()) >= 0.75) & (others >= 2)
    assert np.array_equal(t.valid, literal_valid)
    v = len(t.index)
    assert np.allclose(t.values, values[t.index].reshape(v, 16 * 16 * 6), atol=1e-12)
    assert np.array_equal(t.cell_valid, ok[t.index].reshape(v, 16 * 16).astype(float))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40))
def test_hull_shortcut_equals_the_exact_distance(seed, n):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, rng.uniform(5, 300), (n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    disc = disc_cells()
    off = cell_offsets()[disc]
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    q = np.stack([xy[:, 0, None] + c * off[:, 0] - s * off[:, 1],
                  xy[:, 1, None] + s * off[:, 0] + c * off[:, 1]], axis=2).reshape(-1, 2)
    exact = (hull_distance(xy, q) <= DEFAULT_MCC.omega).reshape(n, len(disc))
    assert np.array_equal(_cells_near_hull(xy, ang, disc, DEFAULT_MCC), exact)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 30))
def test_hull_depth_is_the_distance_to_the_boundary(seed, n):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 100, (n, 2))
    query = rng.uniform(-20, 120, (50, 2))
    depth = hull_depth(pts, query)
    outside = hull_distance(pts, query) > 0
    assert np.all(depth[outside] == 0) and np.all(depth >= 0)
    # inside, the depth is the distance to the nearest hull edge (a literal segment distance)
    import cv2
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(float)
    for qi in np.nonzero(~outside)[0]:
        best = np.inf
        for e in range(len(hull)):
            a, b = hull[e], hull[(e + 1) % len(hull)]
            t = np.clip(np.dot(query[qi] - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
            best = min(best, np.hypot(*(query[qi] - a - t * (b - a))))
        assert depth[qi] == pytest.approx(best, abs=1e-6)
