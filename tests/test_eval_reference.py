"""``fpstation eval reference``: candidate frames, the refined frame, and the SecuGen templates."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import InputError
from core.minutia import angle_difference, direction_vector
from station.cli import main
from station.evaluation.reference import (apply_affine, compose, frame_transform, pairs_of,
                                          refine, similarity_parameters)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "fvc2002"
needs_data = pytest.mark.skipif(not (DATA / "iso-templates-secugen").is_dir(),
                                reason="FVC2002 data not present")


def random_minutiae(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(20, 280, n), rng.uniform(20, 380, n),
                            rng.uniform(0, 2 * np.pi, n), np.ones(n), np.full(n, 50)])


def test_candidate_frames_map_the_template_corners_as_named():
    corner = np.array([[300.0, 400.0, 0.0]])
    assert np.allclose(apply_affine(frame_transform("as-is", (388, 374), (300, 400)), corner)[0, :2],
                       [300, 400])
    assert np.allclose(apply_affine(frame_transform("rescale", (388, 374), (300, 400)), corner)[0, :2],
                       [388, 374])
    assert np.allclose(apply_affine(frame_transform("centred", (388, 374), (300, 400)), corner)[0, :2],
                       [344, 387])
    with pytest.raises(InputError):
        frame_transform("flipped", (1, 1), (1, 1))


@settings(max_examples=60, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(0.5, 2.0), st.floats(-50, 50), st.floats(-50, 50),
       st.floats(0, 2 * np.pi))
def test_directions_follow_the_map(rot, scale, tx, ty, direction):
    c, s = np.cos(rot), np.sin(rot)
    m = np.array([[scale * c, -scale * s, tx], [scale * s, scale * c, ty]])
    p = np.array([[10.0, 20.0, direction]])
    q = apply_affine(m, p)
    # the mapped direction points from the mapped minutia to the mapped point along it
    ahead = apply_affine(m, p + np.r_[direction_vector(direction), 0][None])[0, :2] - q[0, :2]
    expect = np.arctan2(-ahead[1], ahead[0])
    assert angle_difference(q[0, 2], expect) < 1e-6
    assert np.allclose(compose(m, frame_transform("as-is", (1, 1), (1, 1))), m)


def test_refine_recovers_a_similarity_on_top_of_the_frame():
    ref = random_minutiae(40, 3)
    rot = np.radians(4.0)
    truth = compose(np.array([[np.cos(rot), -np.sin(rot), 6.0], [np.sin(rot), np.cos(rot), -4.0]]),
                    frame_transform("rescale", (388, 374), (300, 400)))
    found = apply_affine(truth, ref)[:32]                  # ours: most of theirs, and two of our own
    found = np.vstack([found, random_minutiae(2, 9)])
    start = frame_transform("rescale", (388, 374), (300, 400))
    m = refine(found, ref, start, 12.0, np.radians(30))
    assert np.allclose(m, truth, atol=1e-3)
    sx, sy, deg, _, _ = similarity_parameters(m)
    assert sx == pytest.approx(388 / 300, abs=1e-3) and sy == pytest.approx(374 / 400, abs=1e-3)
    assert deg == pytest.approx(4.0, abs=0.05)


def test_pairs_need_folders_and_common_names(tmp_path):
    with pytest.raises(InputError, match="not a folder"):
        pairs_of(tmp_path / "nope", tmp_path)
    (tmp_path / "img").mkdir()
    (tmp_path / "tpl").mkdir()
    (tmp_path / "img" / "1_1.tif").write_bytes(b"x")
    (tmp_path / "tpl" / "2_1.iso").write_bytes(b"x")
    with pytest.raises(InputError, match="same name"):
        pairs_of(tmp_path / "img", tmp_path / "tpl")
    (tmp_path / "tpl" / "1_1.iso").write_bytes(b"x")
    assert [(a.name, b.name) for a, b in pairs_of(tmp_path / "img", tmp_path / "tpl")] == \
        [("1_1.tif", "1_1.iso")]


@needs_data
@pytest.mark.parametrize("db, ppi, size", [("DB1_B", 500, (388, 374)), ("DB2_B", 569, (296, 560))])
def test_secugen_templates_are_in_a_rescaled_frame_and_agree_with_ours(tmp_path, capsys, db, ppi,
                                                                       size):
    images, templates = tmp_path / "img", tmp_path / "tpl"
    images.mkdir()
    templates.mkdir()
    for name in ("101_1", "102_3", "103_5", "104_7", "105_2", "106_8"):
        if (DATA / db / f"{name}.tif").is_file():
            (images / f"{name}.tif").symlink_to(DATA / db / f"{name}.tif")
            (templates / f"{name}.iso").symlink_to(DATA / "iso-templates-secugen" / db / f"{name}.iso")
    assert main(["eval", "reference", "--images", str(images), "--templates", str(templates),
                 "--ppi", str(ppi), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["best_frame"] == "rescale"
    assert fig["refined_median"]["scale_x"] == pytest.approx(size[0] / 300, rel=0.02)
    assert fig["refined_median"]["scale_y"] == pytest.approx(size[1] / 400, rel=0.02)
    assert fig["rescale"]["recall"] > 0.7 and fig["rescale"]["precision"] > 0.6
    assert fig["as-is"]["recall"] < 0.3


def test_the_human_table_flattens_nested_figures():
    from station.commands.eval import _flatten

    rows = dict(_flatten({"images": 2, "rescale": {"recall": 0.9, "deep": {"x": 1}}, "empty": {}}))
    assert rows == {"images": 2, "rescale.recall": 0.9, "rescale.deep.x": 1, "empty": {}}
