"""One implementation each (issue 10, item 13): frame sampling, the crossing number, image
reading in the export, magic-number sniffing. Each test fails when two copies drift apart.
"""
from __future__ import annotations

import io
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from db_helpers import data_dir, database, db_url  # noqa: F401
from station.stages.extract import image_minutiae


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 400), st.integers(1, 12))
def test_the_phantom_samples_the_frames_the_recorder_marks(frames, count):
    from core.phantom.contact import sampled_indices
    from core.session_manifest import sample_indices, uniform_indices
    got = sampled_indices(frames, count).tolist()
    assert got == uniform_indices(frames, count)
    if frames >= count:
        assert got == sample_indices(frames, count)
    assert got[0] == 0 and got[-1] == (frames - 1 if count > 1 else 0)


def test_halves_round_up_in_both():
    from core.phantom.contact import sampled_indices
    # 3 of 6 frames: the middle one is at 2.5 (numpy's rint would give 2, the recorder 3)
    assert sampled_indices(6, 3).tolist() == [0, 3, 5]


def test_the_phantom_finds_its_minutiae_with_the_extractor_s_crossing_number():
    from core.minutiae import detect
    from core.phantom import pattern
    assert pattern.crossing_number is detect.crossing_number
    skel = np.zeros((9, 9), bool)
    skel[4, 1:8] = True          # a line: two endings
    skel[1:4, 4] = True          # and a branch: one bifurcation
    cn = detect.crossing_number(skel)
    assert cn[4, 1] == cn[4, 7] == cn[1, 4] == 1 and cn[4, 4] == 3


@pytest.mark.parametrize("name,data,kind", [
    ("a.png", b"\x89PNG\r\n\x1a\n" + b"\0" * 8, "png"),
    ("a.jpg", b"\xff\xd8\xff\xe0" + b"\0" * 12, "jpeg"),
    ("a.tif", b"II*\x00" + b"\0" * 12, "tiff"),
    ("a.ply", b"ply\nformat ascii 1.0\n", "ply"),
    ("a.heic", b"\0\0\0\x18ftypheic" + b"\0" * 12, "isobmff"),
    ("a.png", b"<html>502</html>" + b"\0" * 4, None),
])
def test_one_magic_number_table(name, data, kind, tmp_path):
    from core.io import sniff
    from core.session_manifest import payload_problem, sniff_extension
    from drivers.phone.upload import sniff_kind
    found = sniff.sniff(data)
    assert (found.name if found else None) == kind
    ext = "." + name.rsplit(".", 1)[1]
    assert (payload_problem(ext, data) is None) == (kind is not None)
    if kind in ("png", "jpeg", "tiff", "ply"):
        assert sniff_extension(data, (".ply", ".png", ".jpg", ".tif")) in found.extensions
    phone = sniff_kind(data)
    assert (phone.name if phone else None) == {"png": "png", "jpeg": "jpeg",
                                               "isobmff": "heic"}.get(kind)


def test_the_export_reads_sequence_pages_with_the_image_reader(database, tmp_path):
    """16-bit pages are scaled as core.io.image_io does (round(v / 257)), not clipped."""
    from PIL import Image

    from core.capture import DeviceIdentity
    from core.io.image_io import read_image
    from core.session import SessionWriter
    from db.export import ExportOptions, export
    from db.importer import import_session
    rng = np.random.default_rng(3)
    values = [rng.integers(0, 65536, (128, 128)).astype(np.uint16) for _ in range(8)]
    pages = [Image.fromarray(v) for v in values]
    buf = io.BytesIO()
    pages[0].save(buf, format="TIFF", save_all=True, append_images=pages[1:], dpi=(500, 500))
    from datetime import datetime, timezone
    t = datetime(2026, 5, 2, tzinfo=timezone.utc)
    with SessionWriter(tmp_path / "s", session_id="t16", station_id="b", software_version="t",
                       operator="op", subject_pseudonym="T16", clock=lambda: t) as w:
        w.add_capture(3, "contact-roll", buf.getvalue(), device=DeviceIdentity("ftir"),
                      sampled_pages=list(range(8)))
        w.mark_step(3, "contact-roll", "done")
    import_session(database, tmp_path / "s")
    out = tmp_path / "out"
    export(database, ExportOptions(minutiae=image_minutiae, out=out, parts=("png",)))
    images = json.loads((out / "manifest.json").read_text())["subjects"][0]["fingers"][0]["images"]
    assert len(images) == 8
    for page, image in enumerate(images):
        png = read_image(out / image["png"]["path"]).pixels
        expected = ((values[page].astype(np.int64) + 128) // 257).astype(np.uint8)
        assert np.array_equal(png, expected)
