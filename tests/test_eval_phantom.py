"""``fpstation eval phantom``: one JSON object whose measured figures lie in realistic ranges."""
from __future__ import annotations

import json

import numpy as np

from station.cli import main


def test_eval_phantom_json_figures_are_realistic(capsys):
    assert main(["eval", "phantom", "--seed", "3", "--n", "1", "--kind", "ring",
                 "--profile", "small", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    fig = json.loads(out[0])
    for key in ("scan_points", "scan_spacing_mm", "ridge_period_mm", "relief_mm",
                "contact_minutiae", "contact_area_mm2", "seconds"):
        assert key in fig, key
    assert fig["kinds"] == ["ring"] and len(fig["scan_points"]) == 2
    assert 0.09 <= fig["scan_spacing_mm"] <= 0.11          # the small profile samples at 0.1 mm
    assert 0.40 <= fig["ridge_period_mm"] <= 0.55
    assert 0.025 <= fig["relief_mm"] <= 0.085
    assert len(fig["contact_minutiae"]) == 8
    assert 30 <= min(fig["contact_minutiae"]) and max(fig["contact_minutiae"]) <= 80
    assert 100 <= np.median(fig["contact_area_mm2"]) <= 300


def test_eval_phantom_human_output_lists_every_figure(capsys):
    assert main(["eval", "phantom", "--seed", "4", "--kind", "little", "--profile", "small"]) == 0
    text = capsys.readouterr().out
    for key in ("scan_points", "ridge_period_mm", "contact_area_mm2"):
        assert key in text
