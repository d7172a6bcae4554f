"""The per-finger results table: what each stage's column says, from hand-made stored rows."""
from station.results import FingerResults, StageResult, results_table


def _row(generic, pose_aware=None, reason=None):
    return {"score_generic": generic, "score_pose_aware": pose_aware, "reason": reason,
            "figures": {"frame_index": 0}}


def test_contact_column_gives_median_scores_of_registered_frames_and_their_count():
    rows = (_row(0.01, reason="not registered: too few pairs"), _row(0.02, 0.05),
            _row(0.04, 0.09), _row(0.03, 0.07))
    finger = FingerResults(position=2, stages={"contact-registration":
                                               StageResult("contact-registration", rows)})
    header, row = results_table([finger])
    text = row[header.index("generic/pose-aware")]
    assert text == "0.03/0.07 3/4"      # medians of (0.02, 0.03, 0.04) and (0.05, 0.07, 0.09)


def test_a_stage_not_available_or_not_stored_says_so():
    finger = FingerResults(position=1, stages={})
    header, row = results_table([finger], {"contact-registration": "not available (issue 14)"})
    assert row[header.index("generic/pose-aware")] == "n/a"
    assert row[header.index("fusion mm")] == "-"
