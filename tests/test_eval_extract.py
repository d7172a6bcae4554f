"""``fpstation eval extract``: the one-to-one minutia matching and the end-to-end figures."""
from __future__ import annotations

import json

import numpy as np

from station.cli import main
from station.evaluation.extract import count_matches


def test_count_matches_is_one_to_one_within_distance_and_angle():
    true_xy = np.array([[10.0, 10.0], [40.0, 10.0], [80.0, 80.0]])
    true_dir = np.array([0.0, np.pi / 2, np.pi])
    found = np.array([
        [12.0, 11.0, 0.1],            # matches the first
        [11.0, 9.0, 0.0],             # a second candidate for the first: one-to-one, not counted
        [40.0, 30.0, np.pi / 2],      # 20 px away: too far
        [80.0, 80.0, 0.0],            # right place, opposite direction: not a match
    ])
    tol = np.radians(30)
    assert count_matches(found, true_xy, true_dir, 12.0, tol) == 1
    assert count_matches(found, true_xy, true_dir, 25.0, tol) == 2
    assert count_matches(found, true_xy, true_dir, 12.0, np.pi) == 2
    assert count_matches(np.zeros((0, 5)), true_xy, true_dir, 12.0, tol) == 0


def test_eval_extract_small_phantom(capsys):
    assert main(["eval", "extract", "--seed", "2", "--kind", "middle", "--profile", "small", "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["contact_images"] == 8 and fig["unwrapped_images"] == 2
    assert fig["contact_true"] > 8 * 20
    # most extracted minutiae are true ones and most true ones are found (small profile, seed 2:
    # contact 0.99 / 0.90, unwrapped 0.76 / 0.82; full-profile figures in docs/pipeline/minutiae.md)
    assert fig["contact_precision"] >= 0.85 and fig["contact_recall"] >= 0.75
    assert fig["unwrapped_true"] > 2 * 60
    assert fig["unwrapped_precision"] >= 0.6 and fig["unwrapped_recall"] >= 0.65
