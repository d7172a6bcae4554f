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


def _same_payload(a: Path, b: Path) -> None:
    """Payload files made from floats (clouds, images, quantised maps) may differ in a last bit
    on another CPU model (numpy's SIMD paths); compare what they hold instead of their bytes."""
    if a.suffix == ".ply":
        pa, pb = read_point_cloud(a).points, read_point_cloud(b).points
        assert pa.shape == pb.shape and np.abs(pa - pb).max() <= 1e-5, a.name
    elif a.suffix in {".png", ".jpg"}:
        ia, ib = (read_image(f, ppi=500).pixels.astype(int) for f in (a, b))
        diff = np.abs(ia - ib)
        assert ia.shape == ib.shape and diff.max() <= 2 and (diff > 0).mean() < 1e-3, a.name
    elif a.suffix == ".npz":
        za, zb = np.load(a), np.load(b)
        assert sorted(za.files) == sorted(zb.files), a.name
        for key in za.files:
            assert za[key].shape == zb[key].shape, (a.name, key)
            d = np.abs(za[key].astype(np.float64) - zb[key].astype(np.float64))
            assert d.max() <= 1 and (d > 0).mean() < 1e-3, (a.name, key)
    else:
        raise AssertionError(f"{a.name} differs from the fixture")


def _without_hashes(manifest: dict, paths: set[str]) -> dict:
    """The manifest with the sha256 of ``paths`` blanked (their content is compared apart)."""
    text = json.dumps(manifest, sort_keys=True)
    doc = json.loads(text)
    for finger in doc["fingers"]:
        for step in finger["steps"]:
            for capture in step.get("captures", []):
                if capture.get("file") in paths:
                    capture["sha256"] = capture["bytes"] = None
    doc["truth"]["files"] = {k: (None if k in paths else v) for k, v in doc["truth"]["files"].items()}
    return doc


def test_fixture_equals_generator_output(small_session):
    assert FIXTURE.is_dir(), "regenerate with: .venv/bin/fpstation phantom --seed 7 --kind index " \
                             "--profile small --out fixtures/phantom-small-seed7-index --force"
    fresh, kept = file_hashes(small_session), file_hashes(FIXTURE)
    assert fresh.keys() == kept.keys()
    differing = {path for path in fresh if fresh[path] != kept[path]} - {"session.json"}
    # JSON is rounded to fixed decimals (core.phantom.record.JSON_DECIMALS): byte-identical anywhere
    assert not {path for path in differing if path.endswith(".json")}, differing
    for path in sorted(differing):
        _same_payload(small_session / path, FIXTURE / path)
    fresh_manifest = json.loads((small_session / "session.json").read_text())
    kept_manifest = json.loads((FIXTURE / "session.json").read_text())
    assert _without_hashes(fresh_manifest, differing) == _without_hashes(kept_manifest, differing)
    if not differing:  # on the machine the fixture was made on (or one alike) every byte agrees
        assert fresh["session.json"] == kept["session.json"]


def test_every_float_in_the_phantom_json_has_at_most_the_fixed_decimals(small_session):
    from core.phantom.record import JSON_DECIMALS

    def floats(obj):
        if isinstance(obj, float):
            yield obj
        elif isinstance(obj, dict):
            for v in obj.values():
                yield from floats(v)
        elif isinstance(obj, list):
            for v in obj:
                yield from floats(v)

    for name in ("session.json", "truth/truth.json"):
        values = list(floats(json.loads((small_session / name).read_text())))
        assert values, name
        assert all(round(v, JSON_DECIMALS) == v for v in values), name
    truth = json.loads((small_session / "truth" / "truth.json").read_text())
    # the values that escaped rounding before: pose angles and matrices
    assert any(len(repr(abs(v)).split(".")[-1]) > 6 for v in floats(truth["scans"])), \
        "poses keep their 9 decimals"


def test_phantom_session_finishes_after_its_last_capture(small_session):
    session = read_session(small_session)
    last = max(c.timestamp for c in session.captures())
    assert session.manifest.finished > last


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
