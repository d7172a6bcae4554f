"""The ``fpstation minutiae``, ``fpstation match`` and ``fpstation eval fvc`` commands.

Run through station.cli.main on real FVC2002 prints (a few images, to stay fast); the tests of bad
input need no data and always run.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.minutiae.metrics import eer
from core.templates import TemplateFormat, read_template
from station.cli import main
from station.evaluation.fvc import fvc_files, protocol_pairs

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "fvc2002"
DB1 = DATA / "DB1_B"
needs_fvc = pytest.mark.skipif(not DB1.is_dir(), reason="FVC2002 data not present")


def _ridges(size: int = 200) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size].astype(float)
    img = 127 + 100 * np.cos((x + 6 * np.sin(y / 23.0)) * 2 * np.pi / 9.0)
    return img.astype(np.uint8)


@needs_fvc
def test_minutiae_writes_an_iso_template_that_reads_back(tmp_path, capsys):
    out = tmp_path / "t.iso"
    assert main(["minutiae", str(DB1 / "101_1.tif"), "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    t = read_template(out)
    assert t.format == TemplateFormat.ISO_19794_2_2005
    assert (t.width, t.height) == (388, 374)
    assert len(t.views[0].minutiae) == info["count"] >= 12
    assert info["reason"] is None and len(info["minutiae"]) == info["count"]


@needs_fvc
def test_minutiae_ansi_and_plain_output(tmp_path, capsys):
    out = tmp_path / "t.ansi"
    assert main(["minutiae", str(DB1 / "101_2.tif"), "--out", str(out), "--format", "ansi"]) == 0
    assert "minutiae" in capsys.readouterr().out
    assert read_template(out).format == TemplateFormat.ANSI_378_2004


@needs_fvc
def test_match_images_and_templates(tmp_path, capsys):
    tpl = tmp_path / "a.iso"
    main(["minutiae", str(DB1 / "101_1.tif"), "--out", str(tpl)])
    capsys.readouterr()
    assert main(["match", str(tpl), str(DB1 / "101_2.tif"), "--json"]) == 0
    genuine = json.loads(capsys.readouterr().out)
    assert genuine["a_source"] == "template" and genuine["b_source"] == "image"
    assert genuine["score"] > 0.1 and len(genuine["pairs"]) >= 5
    assert main(["match", str(DB1 / "101_1.tif"), str(DB1 / "102_1.tif")]) == 0
    impostor = float(capsys.readouterr().out)
    assert impostor < genuine["score"] / 3


def test_bad_files_are_reported_not_crashed(tmp_path, capsys):
    bad = tmp_path / "x.png"
    bad.write_text("not an image")
    assert main(["minutiae", str(bad)]) == 1
    assert "not an image" in capsys.readouterr().err
    from PIL import Image
    good = tmp_path / "finger.png"
    Image.fromarray(_ridges()).save(good, dpi=(500, 500))
    trunc = tmp_path / "t.iso"
    trunc.write_bytes(b"FMR\x00 20\x00\x00\x00")
    assert main(["match", str(trunc), str(good)]) == 1
    err = capsys.readouterr().err
    assert f"{trunc}: template is truncated" in err and str(good) not in err


@needs_fvc
def test_fvc_protocol_counts_on_db1_b():
    groups = fvc_files(DB1)
    genuine, impostor, cross = protocol_pairs(groups)
    assert (len(genuine), len(impostor), len(cross)) == (280, 45, 2880)
    ids = np.array([int(p.stem.split("_")[0]) for ps in groups.values() for p in ps])
    assert np.all(ids[genuine[:, 0]] == ids[genuine[:, 1]])
    assert np.all(ids[cross[:, 0]] != ids[cross[:, 1]])
    assert set(impostor.ravel()) == {8 * k for k in range(10)}   # the first impressions


@needs_fvc
def test_eval_fvc_on_a_small_subset(tmp_path, capsys):
    for f in (101, 102, 103):
        for i in (1, 2, 3):
            (tmp_path / f"{f}_{i}.tif").symlink_to(DB1 / f"{f}_{i}.tif")
    assert main(["eval", "fvc", "--root", str(tmp_path), "--extractor", "fpstation", "--json"]) == 0
    out = capsys.readouterr()
    fig = json.loads(out.out)
    assert (fig["genuine"], fig["impostor"], fig["impostor_cross"]) == (9, 3, 27)
    # three easy fingers: every genuine pair but at most one (of 9) beats every impostor (a
    # matcher that cannot tell fingers apart would give about 0.5)
    for key in ("eer", "fmr100", "eer_cross", "fmr100_cross"):
        assert 0 <= fig[key] <= 1 / 9 + 1e-9, (key, fig[key])
        assert 0 <= fig["lsa-r"][key] <= 1 / 9 + 1e-9, (key, fig["lsa-r"][key])
    assert fig["empty_templates"] == 0 and fig["extract_ms_mean"] > 0 and fig["match_ms_mean"] > 0
    assert fig["score"] == "lss-r" and "lsa-r" in fig and "[eval]" in out.err
    det = fig["det_cross"]
    assert len(det["fmr"]) == len(det["fnmr"]) and all(0 <= v <= 1 for v in det["fnmr"])
    assert det["fnmr"] == sorted(det["fnmr"], reverse=True)   # FNMR falls as FMR is allowed up


@needs_fvc
@pytest.mark.skipif(not (DATA / "DB2_B").is_dir(), reason="FVC2002 DB2_B not present")
def test_eval_fvc_on_several_sets(tmp_path, capsys):
    roots = []
    for k, (folder, fingers) in enumerate(((DB1, (101, 102)), (DB1.parent / "DB2_B", (101, 102)))):
        root = tmp_path / f"set{k}"
        root.mkdir()
        for f in fingers:
            for i in (1, 2):
                (root / f"{f}_{i}.tif").symlink_to(folder / f"{f}_{i}.tif")
        roots.append(root)
    argv = ["eval", "fvc", "--root", str(roots[0]), "--root", str(roots[1]), "--extractor",
            "fpstation"]
    scores = tmp_path / "scores.json"
    assert main(argv + ["--ppi", "500", "--ppi", "569", "--scores-out", str(scores), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    curves = json.loads(scores.read_text())
    assert [c["set"] for c in curves] == [f"{tmp_path.name}/{r.name}" for r in roots]
    for c, r in zip(curves, roots):
        s = fig["sets"][str(r)]
        assert c["extractor"] == "fpstation" and len(c["genuine"]) == s["genuine"]
        assert len(c["impostor_cross"]) == s["impostor_cross"]
        assert eer(c["genuine"], c["impostor_cross"]) == pytest.approx(s["eer_cross"])
    assert set(fig["sets"]) == {str(r) for r in roots}
    assert [fig["sets"][str(r)]["ppi"] for r in roots] == [500, 569]
    assert fig["eer_cross_mean"] == pytest.approx(
        np.mean([fig["sets"][str(r)]["eer_cross"] for r in roots]))
    assert all(s["genuine"] == 2 and s["impostor_cross"] == 4 for s in fig["sets"].values())
    assert main(argv + ["--ppi", "500", "--ppi", "569", "--ppi", "512"]) == 1
    assert "--ppi was given 3 times for 2 --root" in capsys.readouterr().err


def test_eval_fvc_on_a_folder_without_images(tmp_path, capsys):
    assert main(["eval", "fvc", "--root", str(tmp_path)]) == 1
    assert "no FVC images" in capsys.readouterr().err


def test_bad_images_through_the_command(tmp_path, capsys):
    from PIL import Image

    huge = tmp_path / "huge.png"
    Image.fromarray(np.zeros((4000, 5000), np.uint8)).save(huge)
    assert main(["minutiae", str(huge)]) == 1
    assert "larger than" in capsys.readouterr().err
    flat = tmp_path / "flat.png"
    Image.fromarray(np.full((300, 300), 200, np.uint8)).save(flat)
    assert main(["minutiae", str(flat), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["count"] == 0 and "no ridge area" in info["reason"]
    empty = tmp_path / "empty.tif"
    empty.write_bytes(b"")
    assert main(["minutiae", str(empty)]) == 1
    assert "error" in capsys.readouterr().err
