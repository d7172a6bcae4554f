"""``fpstation replay`` of the bundled fixture: through the replay:// adapters, the protocol
state machine, the recording tap, the pipeline runner and the database, it gives the results
written below.

How the expected figures were obtained (2026-12-17, by hand, not by the code under test):

- unwrapped image sizes: ``fpstation unwrap FIXTURE/fingers/02-right-index/scan-left.ply
  --out /tmp/l.png`` (and scan-right), sizes read with ``core.io.image_io.read_image``:
  366 x 589 and 353 x 588 px;
- contact minutiae: ``fpstation minutiae .../contact/frame-NNN.png --out frame-NNN.iso`` for the
  eight sampled frames (000 001 003 004 005 006 008 009), counted with ``fpstation template
  show --json``: 52 51 53 56 58 61 59 61;
- contact genuine scores: ``fpstation match frame-A.iso frame-B.iso`` for the seven
  consecutive sampled pairs: 0.4253 0.1516 0.4730 0.3662 0.4995 0.2226 0.5696, median 0.4253;
- unwrapped minutiae and their scores against the middle sampled frame (005): the stage
  extracts within the unwrapping's mask, which ``fpstation minutiae`` on the PNG cannot do
  (it finds 152 and 138 minutiae, border ones included), so by a five-line script
  (``core.views.generic_view`` of the parsed PLY, ``get_extractor().extract`` of its unwrapped
  image, ``template_from_minutiae`` + ``write_iso``), then ``fpstation match`` against
  frame-005.iso: 110 and 109 minutiae, scores 0.1547 and 0.1205.
"""
from __future__ import annotations

import json

import pytest

from core.capture import CaptureModality
from core.session import read_session
from db.engine import connect
from db.verify import verify
from station.cli import main

from test_drivers_contract import FIXTURE

EXPECTED_UNWRAP = {"scan-left": (366, 589), "scan-right": (353, 588)}
EXPECTED_CONTACT_MINUTIAE = {"frame-000": 52, "frame-001": 51, "frame-003": 53, "frame-004": 56,
                             "frame-005": 58, "frame-006": 61, "frame-008": 59, "frame-009": 61}
EXPECTED_UNWRAPPED_MINUTIAE = {"unwrapped-scan-left": 110, "unwrapped-scan-right": 109}
EXPECTED_CONTACT_GENUINE_MEDIAN = 0.4253
EXPECTED_UNWRAPPED_VS_CONTACT = {"unwrapped-scan-left": 0.1547, "unwrapped-scan-right": 0.1205}


def test_replay_of_the_fixture_gives_the_recorded_results(tmp_path, capsys):
    db_url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    argv = ["replay", str(FIXTURE), "--db", db_url, "--data-dir", str(tmp_path / "data"),
            "--out", str(tmp_path / "sessions"), "--workers", "1", "--json", "-q"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    (finger,) = out["results"]
    assert finger["position"] == 2 and finger["captures"] == 6
    unwrap = {row["figures"]["step"]: (row["figures"]["width_px"], row["figures"]["height_px"])
              for row in finger["stages"]["unwrap-generic"]}
    assert unwrap == EXPECTED_UNWRAP
    (extract,) = finger["stages"]["extract"]
    minutiae = extract["figures"]["minutiae"]
    assert {k: v for k, v in minutiae.items() if k.startswith("frame-")} == \
        EXPECTED_CONTACT_MINUTIAE
    assert {k: v for k, v in minutiae.items() if k.startswith("unwrapped")} == \
        EXPECTED_UNWRAPPED_MINUTIAE
    assert extract["figures"]["contact_genuine_median"] == \
        pytest.approx(EXPECTED_CONTACT_GENUINE_MEDIAN, abs=1e-4)
    vs_contact = {k: v for k, v in extract["figures"]["image_vs_contact"].items()
                  if k.startswith("unwrapped")}
    assert vs_contact == pytest.approx(EXPECTED_UNWRAPPED_VS_CONTACT, abs=1e-4)
    # the replayed session holds the recorded bytes; the database verifies
    replayed = read_session(out["session"], verify=True)
    original = read_session(FIXTURE)
    for modality in CaptureModality:
        assert sorted(c.sha256 for c in replayed.captures(modality=modality)) == \
            sorted(c.sha256 for c in original.captures(modality=modality))
    assert replayed.manifest.finished is not None
    database = connect(db_url, data_dir=tmp_path / "data")
    try:
        assert verify(database).ok
    finally:
        database.close()
