"""Contact conditions and the elastic contact model of the phantom (core.phantom.conditions,
core.phantom.elastic): neutral defaults, each condition's effect, the mechanics' limits."""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.phantom.conditions import PRESETS, ContactConditions, realistic_conditions
from core.phantom.contact import simulate_contact
from core.phantom.elastic import ElasticParams, normal_contact, press
from core.phantom.simulate import phantom_surface


@pytest.fixture(scope="module")
def surface():
    return phantom_surface(1, "index")[0]


def _press(surface, **kw):
    return simulate_contact(surface, np.random.default_rng(3), roll_deg=10.0, size_px=(480, 400),
                            keep_uw=False, **kw)


@pytest.fixture(scope="module")
def default(surface):
    return _press(surface)


def test_neutral_conditions_change_nothing(surface, default):
    assert np.array_equal(_press(surface, conditions=ContactConditions(seed=5)).image, default.image)


def _ink(imp) -> float:
    """Fraction of dark pixels inside the contact region."""
    return float((imp.image[imp.mask] < 128).mean())


def test_each_condition_does_what_it_says(surface, default):
    dry, wet = _press(surface, conditions=PRESETS["dry"]), _press(surface, conditions=PRESETS["wet"])
    assert _ink(dry) < 0.8 * _ink(default) < 0.8 * _ink(wet)
    light = _press(surface, conditions=PRESETS["low-pressure"])
    assert light.area_mm2 < 0.75 * default.area_mm2
    noisy = _press(surface, conditions=PRESETS["noisy"])
    # a background patch far from the print: its grey-level spread is the sensor's noise
    assert noisy.image[:60, :60].std() > 2 * default.image[:60, :60].std()
    uneven = _press(surface, conditions=PRESETS["uneven"])
    corners = [uneven.image[s].mean() for s in (np.s_[:40, :40], np.s_[:40, -40:],
                                                  np.s_[-40:, :40], np.s_[-40:, -40:])]
    assert max(corners) - min(corners) > 20
    smudged = _press(surface, conditions=PRESETS["smudged"])
    darker = default.image.astype(int) - smudged.image.astype(int)
    assert (darker > 20).mean() > 0.05 and darker.min() > -40     # blotches darken, nothing lightens
    # the contact geometry and the truth do not change with the skin's conditions
    assert np.array_equal(dry.mask, default.mask)
    assert np.allclose(dry.minutiae_px, default.minutiae_px, equal_nan=True)


def test_realistic_mix_is_drawn_from_its_generator():
    a = realistic_conditions(np.random.default_rng(4))
    assert a == realistic_conditions(np.random.default_rng(4))
    draws = [realistic_conditions(np.random.default_rng(s)) for s in range(40)]
    assert 0.3 < np.mean([d.dryness > 0 for d in draws]) < 0.7
    assert all(0.5 <= d.pressure_scale <= 1.2 and d.noise <= 3.0 for d in draws)


@pytest.mark.parametrize("bad", [dict(dryness=1.5), dict(wetness=-0.1), dict(pressure_scale=0.0),
                                 dict(smudges=-1), dict(noise=-2.0)])
def test_conditions_are_checked(bad):
    with pytest.raises(InputError):
        ContactConditions(**bad)


def test_unknown_contact_model_is_refused(surface):
    with pytest.raises(InputError, match="contact model"):
        simulate_contact(surface, np.random.default_rng(0), contact_model="hertz")


def _cap(n=61, cell=0.2, radius=8.0):
    """A spherical cap's height over a grid (0 at the top) and its slopes (x right, y up)."""
    c = (np.arange(n) - n // 2) * cell
    x, y_down = np.meshgrid(c, c)
    y = -y_down
    h = -(x * x + y * y) / (2 * radius)
    return h, -x / radius, -y / radius


def test_without_tension_the_contact_is_the_set_within_the_pressing_depth():
    h, _, _ = _cap()
    pen = h + 1.0
    valid = np.ones(h.shape, bool)
    _, contact = normal_contact(pen, valid, 0.2, 1e-4)
    assert np.array_equal(contact, pen > 0)


def test_membrane_tension_shrinks_the_contact_region():
    h, _, _ = _cap()
    pen = h + 1.0
    valid = np.ones(h.shape, bool)
    w, contact = normal_contact(pen, valid, 0.2, 1.5)
    assert contact.sum() < 0.85 * (pen > 0).sum()
    assert np.all(pen[contact] > 0)
    assert np.allclose(w[contact], pen[contact])
    assert np.all(w[valid & ~contact] >= pen[valid & ~contact] - 1e-9)   # never past the platen


def test_flat_skin_without_swelling_stays_put():
    h = np.full((31, 31), -1e-6)                      # a flat skin just off the platen
    sol = press(h, np.zeros_like(h), np.zeros_like(h), 0.2, 1.0, ElasticParams(swelling=0.0))
    assert sol.contact.all()
    assert np.abs(sol.ux).max() < 1e-6 and np.abs(sol.uy).max() < 1e-6


def test_pressed_cap_spreads_outward_and_slips_at_its_edge():
    h, sx, sy = _cap()
    sol = press(h, sx, sy, 0.2, 1.0, ElasticParams(friction=0.02))
    n = h.shape[0] // 2
    # skin lands farther out than its projection (flattening a dome stretches it outward)
    assert sol.ux[n, n + 10] > 0 > sol.ux[n, n - 10]
    assert sol.uy[n - 10, n] > 0 > sol.uy[n + 10, n]
    assert abs(sol.ux[n, n]) < 1e-3 and abs(sol.uy[n, n]) < 1e-3
    # the centre sticks; the skin slips in a ring around it, where the swelling's pull on skin
    # stuck in earlier load steps exceeds the friction limit
    assert sol.slipping.any() and not sol.slipping[n, n]
    rows, cols = np.nonzero(sol.slipping)
    assert np.hypot(rows - n, cols - n).min() > 3
    assert sol.pressure[sol.slipping].max() < 0.9


def test_elastic_impression_is_a_different_but_plausible_print(surface, default):
    ela = _press(surface, contact_model="elastic")
    assert not np.array_equal(ela.mask, default.mask)
    assert 0.75 < ela.area_mm2 / default.area_mm2 < 1.3
    both = ela.minutiae_inside & default.minutiae_inside
    assert both.sum() >= 0.7 * default.minutiae_inside.sum()
    shift = np.linalg.norm(ela.minutiae_px[both] - default.minutiae_px[both], axis=1)
    assert 0.2 < np.median(shift) < 20      # pixels: the same skin lands near, not at, its place
