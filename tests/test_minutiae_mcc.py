"""Minutia Cylinder-Code and the matcher: invariances, validity rules, scores, correspondences.

Uses synthetic minutiae sets with known geometry and a few real FVC2002 prints.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.errors import InputError
from core.image import ImageModality
from core.io.image_io import read_image
from core.minutiae import get_extractor
from core.minutiae.match import (DEFAULT_MATCH, compatibility, initial_pairs, lsa_r, lss_r, match,
                                 n_pairs, principal_eigenvector, relaxed_score)
from core.minutiae.mcc import (DEFAULT_MCC, build_template, cell_offsets, hull_distance,
                               local_similarity, psi)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "fvc2002"
needs_data = pytest.mark.skipif(not (DATA / "DB1_B").is_dir(), reason="FVC2002 data not present")


def random_minutiae(n=40, seed=0, size=300):
    rng = np.random.default_rng(seed)
    arr = np.zeros((n, 5))
    arr[:, 0] = rng.uniform(40, size - 40, n)
    arr[:, 1] = rng.uniform(40, size - 40, n)
    arr[:, 2] = rng.uniform(0, 2 * np.pi, n)
    arr[:, 3] = rng.integers(1, 3, n)
    arr[:, 4] = 80
    return arr


def rigid(arr, angle, tx, ty, centre=(150, 150)):
    """Rotate by ``angle`` counter-clockwise as displayed (y down) about ``centre``, then shift."""
    out = arr.copy()
    c, s = np.cos(angle), np.sin(angle)
    x, y = arr[:, 0] - centre[0], arr[:, 1] - centre[1]
    out[:, 0] = x * c + y * s + centre[0] + tx
    out[:, 1] = -x * s + y * c + centre[1] + ty
    out[:, 2] = np.mod(arr[:, 2] + angle, 2 * np.pi)
    return out


def test_cell_layout_matches_the_paper():
    off = cell_offsets()
    assert off.shape == (16 * 16, 2)
    assert np.allclose(off.mean(axis=0), 0)
    assert np.isclose(np.abs(off).max(), 70 - 70 / 16)   # centres of the outer cells
    assert psi(0.01, 0.01, 400) == pytest.approx(0.5)


def test_hull_distance_inside_outside():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    d = hull_distance(sq, np.array([[5, 5], [15, 5], [13, 14], [-3, 5]], float))
    assert np.allclose(d, [0, 5, 5, 3])


def test_cylinders_are_values_in_0_1_and_validity_follows_the_rules():
    t = build_template(random_minutiae())
    assert t.values.shape == (len(t), 16 * 16 * 6)
    assert t.values.min() >= 0 and t.values.max() <= 1
    assert 0 < len(t) <= 40
    # a lone minutia has no neighbours: its cylinder is invalid (min_m = 2)
    lone = build_template(np.array([[100, 100, 0, 1, 50]]))
    assert len(lone) == 0 and not lone.valid[0]
    empty = build_template([])
    assert len(empty) == 0 and local_similarity(empty, t).shape == (0, len(t))


def test_bad_minutiae_are_a_typed_error():
    bad = random_minutiae(5)
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        build_template(bad)
    with pytest.raises(InputError):
        build_template(random_minutiae(5), ppi=0)


@settings(max_examples=15, deadline=None)
@given(angle=st.floats(-0.7, 0.7), tx=st.floats(-60, 60), ty=st.floats(-60, 60))
def test_cylinders_are_invariant_to_rotation_and_translation(angle, tx, ty):
    a = random_minutiae(30, seed=2)
    ta, tb = build_template(a), build_template(rigid(a, angle, tx, ty))
    common = np.intersect1d(ta.index, tb.index)
    assert common.size >= 10
    ia = np.searchsorted(ta.index, common)
    ib = np.searchsorted(tb.index, common)
    sim = local_similarity(ta, tb)[ia, ib]
    assert np.median(sim) > 0.95


def test_local_similarity_self_is_one_and_direction_gate_holds():
    t = build_template(random_minutiae(30, seed=4))
    g = local_similarity(t, t)
    assert np.allclose(np.diag(g), 1.0)
    assert g.max() <= 1.0 + 1e-9 and g.min() >= 0
    # cylinders whose minutiae point more than pi/2 apart are never compared
    ang = t.angle[t.index]
    far = np.abs((ang[:, None] - ang[None] + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2
    assert np.all(g[far] == 0)


def test_resolution_is_normalised_to_500_ppi():
    a = random_minutiae(30, seed=5)
    b = a.copy()
    b[:, :2] *= 2
    ta, tb = build_template(a, 500), build_template(b, 1000)
    assert np.array_equal(ta.index, tb.index)
    assert np.allclose(ta.values, tb.values, atol=1e-5)


def test_match_scores_genuine_high_and_impostor_low():
    a = random_minutiae(35, seed=6)
    b = rigid(a, 0.3, 20, -15)
    rng = np.random.default_rng(7)
    b[:, :2] += rng.normal(scale=2.0, size=(35, 2))      # a little noise
    b[:, 2] += rng.normal(scale=0.05, size=35)
    other = random_minutiae(35, seed=8)
    genuine = match(a, b)
    impostor = match(a, other)
    assert genuine.score > 0.4 > 0.1 > impostor.score
    # the correspondences are the true ones
    assert len(genuine.pairs) >= 15
    assert np.mean(genuine.pairs[:, 0] == genuine.pairs[:, 1]) > 0.95
    # one-to-one
    assert len(set(genuine.pairs[:, 0])) == len(genuine.pairs)
    assert len(set(genuine.pairs[:, 1])) == len(genuine.pairs)


def test_both_consolidations_and_their_guards():
    a, b = random_minutiae(30, seed=9), random_minutiae(25, seed=10)
    ta, tb = build_template(a), build_template(b)
    g = local_similarity(ta, tb)
    r, c = initial_pairs(g, "lsa-r")
    assert len(set(r)) == len(r) and len(set(c)) == len(c)
    r2, c2 = initial_pairs(g, "lss-r")
    # LSS: the min(n_A, n_B) largest cells (found here by a plain sort)
    order = np.argsort(-g, axis=None, kind="stable")[:min(g.shape)]
    expected = {divmod(int(k), g.shape[1]) for k in order if g.flat[k] > 0}
    assert set(zip(r2.tolist(), c2.tolist())) == expected
    # LSA: the one-to-one assignment of largest total, against brute force on a small matrix
    import itertools
    small = np.array([[0.9, 0.8, 0.0], [0.85, 0.1, 0.2], [0.0, 0.7, 0.6], [0.3, 0.0, 0.5]])
    best = max(sum(small[i, j] for i, j in zip(rows, range(3)))
               for rows in itertools.permutations(range(4), 3))
    r3, c3 = initial_pairs(small, "lsa-r")
    assert small[r3, c3].sum() == pytest.approx(best) and best == pytest.approx(0.85 + 0.8 + 0.6)
    # a template against itself scores about 1, against an unrelated one about 0 (both scores)
    assert lss_r(ta, tb, g) < 0.1 and lsa_r(ta, tb, g) < 0.1
    gaa = local_similarity(ta, ta)
    assert lss_r(ta, ta, gaa) > 0.95 and lsa_r(ta, ta, gaa) > 0.95
    with pytest.raises(InputError):
        relaxed_score(ta, tb, g, replace(DEFAULT_MATCH, consolidation="nope"))
    assert match([], b).score == 0.0 and len(match([], b).pairs) == 0


def test_n_pairs_grows_with_the_template_size():
    assert n_pairs(2, 100) == 4 and n_pairs(100, 100) == 12
    assert 4 < n_pairs(30, 40) < 12


def test_compatibility_is_symmetric_and_one_for_rigid_copies():
    a = random_minutiae(12, seed=11)
    ta, tb = build_template(a), build_template(rigid(a, 0.4, 10, 5))
    idx = np.arange(12)
    rho = compatibility(ta, tb, idx, idx)
    assert np.allclose(rho, rho.T)
    off = ~np.eye(12, dtype=bool)
    assert rho[off].min() > 0.9 and np.all(np.diag(rho) == 0)


def test_principal_eigenvector_of_a_known_matrix():
    m = np.array([[2.0, 1.0], [1.0, 2.0]])
    assert np.allclose(principal_eigenvector(m), [np.sqrt(0.5)] * 2, atol=1e-5)


@needs_data
def test_real_genuine_pair_outscores_real_impostor_pairs():
    ex = get_extractor(keep_maps=False)

    def tpl(name):
        img = read_image(DATA / "DB1_B" / f"{name}.tif", default_ppi=500,
                         modality=ImageModality.CONTACT)
        return build_template(ex.extract(img).minutiae, img.ppi)

    t1, t2, t3, t4 = tpl("101_1"), tpl("101_2"), tpl("102_1"), tpl("103_1")
    genuine = match(t1, t2).score
    assert genuine > 0.1
    assert genuine > 3 * max(match(t1, t3).score, match(t1, t4).score, match(t2, t3).score)


def test_single_threaded_blas_restores_the_thread_count():
    from core.minutiae.blas_threads import _blas_controllers, single_threaded_blas

    before = [c.get_num_threads() for c in _blas_controllers()]
    with single_threaded_blas():
        assert all(c.get_num_threads() == 1 for c in _blas_controllers())
        rng = np.random.default_rng(12)
        a, b = rng.random((300, 1248)), rng.random((250, 1248))
        assert np.allclose(a @ b.T, np.einsum("ik,jk->ij", a, b))
    assert [c.get_num_threads() for c in _blas_controllers()] == before


def test_a_full_iso_template_builds_and_matches_quickly():
    import time

    a = random_minutiae(255, seed=13, size=800)
    t0 = time.perf_counter()
    ta = build_template(a)
    r = match(ta, ta)
    assert time.perf_counter() - t0 < 20
    assert len(ta) > 200 and r.score > 0.9
