"""The phantom command end to end: a session the reader accepts, deterministic per seed,
and the committed fixture still equal to what the generator makes from its seed."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.io.image_io import read_image
from core.io.pointcloud_io import read_point_cloud
from core.phantom.record import load_contact_map
from core.session import read_session
from station.cli import main

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "fixtures" / "phantom-small-seed7-index"
FIXTURE_ARGS = ["--seed", "7", "--kind", "index", "--profile", "small"]


def file_hashes(folder: Path) -> dict[str, str]:
    import hashlib
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def small_session(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("phantom") / "s7"
    assert main(["phantom", *FIXTURE_ARGS, "--out", str(out)]) == 0
    return out


def test_fixture_equals_generator_output(small_session):
    assert FIXTURE.is_dir(), "regenerate with: .venv/bin/fpstation phantom --seed 7 --kind index " \
                             "--profile small --out fixtures/phantom-small-seed7-index"
    assert file_hashes(small_session) == file_hashes(FIXTURE)


def test_session_is_complete_and_readable(small_session):
    session = read_session(small_session)
    steps = [s.name for s in session.fingers[0].steps]
    assert steps == ["scan-left", "scan-right", "photo-frontal", "photo-left", "photo-right", "contact-roll"]
    scans = session.captures(modality="scan-3d")
    assert len(scans) == 2
    cloud = read_point_cloud(session.path_of(scans[0]))
    assert len(cloud) > 1000 and cloud.normals is None
    photos = session.captures(modality="photo")
    assert len(photos) == 3 and all(session.path_of(p).suffix == ".jpg" for p in photos)
    frames = session.captures(modality="contact-frame")
    sampled = session.sampled_frames(session.fingers[0].position)
    assert len(sampled) == 8 and len(frames) >= 8
    frame = read_image(session.path_of(sampled[0]))
    assert frame.ppi == pytest.approx(500)
    truth = json.loads(session.truth_path("truth/truth.json").read_text())
    assert truth["generator"]["seed"] == 7
    assert len(truth["contact"]["frames"]) == len(frames)
    assert truth["contact"]["sampled"] == sorted(c.frame_index for c in sampled)
    uw = load_contact_map(np.load(session.truth_path("truth/contact-maps.npz")), sampled[0].frame_index)
    assert uw.shape == frame.pixels.shape + (2,)
    # ridges are where the skin touches: the contact map covers the dark pixels of the frame
    dark = frame.pixels < 100
    assert np.isfinite(uw[..., 0])[dark].mean() > 0.95
    # true minutiae inside the contact area sit on pixels whose map is defined
    t = truth["contact"]["frames"][sampled[0].frame_index]
    px = np.rint(np.asarray(t["minutiae_px"])[np.asarray(t["minutiae_inside"])]).astype(int)
    assert len(px) > 0 and np.isfinite(uw[px[:, 1], px[:, 0], 0]).all()


def test_another_seed_gives_another_finger(small_session, tmp_path):
    out = tmp_path / "s8"
    assert main(["phantom", "--seed", "8", "--kind", "index", "--profile", "small", "--out", str(out)]) == 0
    a, b = file_hashes(small_session), file_hashes(out)
    assert a.keys() == b.keys()
    assert all(a[k] != b[k] for k in a if k.endswith((".ply", ".jpg", ".npz")))


def test_existing_output_is_refused(small_session, capsys):
    assert main(["phantom", *FIXTURE_ARGS, "--out", str(small_session)]) == 1
    assert "exists" in capsys.readouterr().err
