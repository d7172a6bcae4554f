"""``fpstation eval quality`` on two small phantoms: normal rolls pass and rolls at low pressure
(the generator's ``pressure`` option) are marked for retake; ``--modality`` keeps only the
modality asked for."""
from __future__ import annotations

import json

from station.cli import main


def test_eval_quality_flags_low_pressure_rolls_and_passes_normal_ones(capsys):
    argv = ["eval", "quality", "--seed", "1", "--n", "2", "--modality", "contact-frame", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["by_modality"]) == {"contact-frame"}
    roll = out["by_modality"]["contact-frame"]
    assert (roll["cases"], roll["normal_cases"], roll["degraded_cases"]) == (4, 2, 2)
    assert roll["normal_passed_fraction"] == 1.0
    assert roll["degraded_flagged_fraction"] == 1.0
    assert roll["degraded_flagged_by_case"] == {"low-pressure": 1.0}
    assert roll["not_available"] == []
