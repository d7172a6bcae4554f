"""The main job end to end on the small profile: every stage leaves its output, and the
stored session, database and export agree with each other."""
from __future__ import annotations

import json

from core.session import read_session
from core.templates import read_template
from db.engine import connect
from db.verify import verify
from station.cli import main


def test_demo_small_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--profile", "small", "--seed", "7", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    session = read_session(out / "session", verify=True)
    assert summary["captures"] == len(session.captures()) == 2 + 3 + 10
    assert summary["import"] == "imported"
    # every sampled frame and both unwrapped scans gave minutiae
    assert len(summary["minutiae"]) == 8 + 2 and min(summary["minutiae"].values()) > 10
    # genuine scores against floors well above impostors: this finger's unwrapped scans against
    # another phantom's frames score 0.016-0.020; measured here: contact-contact median 0.068,
    # unwrapped vs contact 0.143 and 0.124 (seed 7, small profile)
    assert 0.04 < summary["genuine_score_contact_median"] <= 1.0
    cross = summary["genuine_score_unwrapped_vs_contact"]
    assert set(cross) == {"unwrapped-scan-left", "unwrapped-scan-right"}
    assert min(cross.values()) > 0.06
    for step in ("scan-left", "scan-right"):
        assert (out / "images" / f"unwrapped-{step}.png").stat().st_size > 1000
    database = connect(f"sqlite:///{out / 'fpstation.sqlite3'}", data_dir=out / "data")
    try:
        assert verify(database).ok
    finally:
        database.close()
    templates = sorted((out / "export").rglob("*.fmr"))
    # ISO and ANSI templates of the 8 sampled frames and of the 2 unwrapped scans
    assert len(templates) == 2 * (8 + 2)
    assert all(len(read_template(p).views[0].minutiae) > 0 for p in templates)
    # running again: refused without --force (as every --out), replaced with it
    assert main(["demo", "--out", str(out), "--profile", "small", "--seed", "7"]) == 1
    assert "pass --force to replace it" in capsys.readouterr().err
    assert main(["demo", "--out", str(out), "--profile", "small", "--seed", "7", "--force"]) == 0


def test_demo_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "precious.txt").write_text("keep me")
    assert main(["demo", "--out", str(tmp_path), "--profile", "small", "--force"]) == 1
    assert "not a demo output folder" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").exists()
