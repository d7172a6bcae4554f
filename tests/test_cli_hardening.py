"""Command-line hardening (issue 10), black-box through the ``fpstation`` command: no traceback
on an unwritable --out, a closed pipe or Ctrl-C; messages name their file; images are checked
before they are read; one rule for --out; conventions (--version, exit 2, -q, plurals, names);
``eval unwrap`` works from the installed packages alone.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from db_helpers import REPO, make_session, tiny_ply



def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``fpstation ARGS`` in this process (station.cli.main, as the console script does);
    the same result object as a subprocess run. Usage errors exit through SystemExit(2)."""
    import contextlib
    import io
    from station.cli import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _ridges(size: int = 200, ppi: float = 500.0) -> bytes:
    from core.io.image_io import encode_image
    y, x = np.mgrid[0:size, 0:size].astype(float)
    img = 127 + 100 * np.cos((x + 6 * np.sin(y / 23.0)) * 2 * np.pi / 9.0)
    return encode_image(img.astype(np.uint8), "png", ppi=ppi)


def _no_traceback(result: subprocess.CompletedProcess, command: str) -> None:
    assert "Traceback" not in result.stderr, result.stderr
    assert f"fpstation {command}: error: " in result.stderr, result.stderr


@pytest.fixture(scope="module")
def finger_png(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("img") / "finger.png"
    path.write_bytes(_ridges())
    return path


@pytest.fixture(scope="module")
def scan_ply(tmp_path_factory) -> Path:
    from db_helpers import ridged_ply
    path = tmp_path_factory.mktemp("scan") / "scan.ply"
    path.write_bytes(ridged_ply(1))
    return path


@pytest.fixture(scope="module")
def database_with_a_session(tmp_path_factory) -> tuple[str, Path]:
    root = tmp_path_factory.mktemp("db")
    url = f"sqlite:///{root / 'db.sqlite3'}"
    make_session(root / "s", seed=61, png_size=32)
    assert cli("import", str(root / "s"), "--db", url, "-q").returncode == 0
    return url, root


# ------------------------------------------------------------------ 6: no traceback

@pytest.mark.parametrize("where", ["/sys/fpstation-test-out", "FILE/below-a-file"])
def test_an_unwritable_out_is_one_line_naming_it(where, tmp_path, finger_png, scan_ply,
                                                 database_with_a_session):
    url, _ = database_with_a_session
    (tmp_path / "FILE").write_text("a file, not a folder")
    out = where.replace("FILE", str(tmp_path / "FILE"))
    cases = {
        "export": ["export", "--out", out, "--db", url, "--format", "raw"],
        "export-zip": ["export", "--out", out, "--db", url, "--format", "raw", "--zip"],
        "minutiae": ["minutiae", str(finger_png), "--out", out + ".iso"],
        "unwrap": ["unwrap", str(scan_ply), "--out", out + ".png"],
        "phantom": ["phantom", "--seed", "1", "--profile", "small", "--out", out],
    }
    for name, args in cases.items():
        result = cli(*args)
        assert result.returncode == 1, (name, result.stderr)
        _no_traceback(result, args[0])
        assert out in result.stderr, (name, result.stderr)


def test_an_out_that_is_a_folder_is_refused(tmp_path, finger_png, scan_ply):
    folder = tmp_path / "t.iso"
    folder.mkdir()
    result = cli("minutiae", str(finger_png), "--out", str(folder))
    assert result.returncode == 1 and f"--out {folder} is a folder" in result.stderr
    folder = tmp_path / "u.png"
    folder.mkdir()
    result = cli("unwrap", str(scan_ply), "--out", str(folder), "--force")
    assert result.returncode == 1 and f"--out {folder} is a folder" in result.stderr


def test_a_closed_output_pipe_ends_quietly(tmp_path):
    from core.minutia import Minutia, MinutiaType
    from core.templates import template_from_minutiae, write_iso
    t = tmp_path / "t.iso"
    t.write_bytes(write_iso(template_from_minutiae(
        [Minutia(10 + i, 20, 0.1 * i, MinutiaType.ENDING, 50) for i in range(200)],
        width=300, height=300)))
    proc = subprocess.Popen([sys.executable, "-m", "station.cli", "template", "show", str(t)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()          # like `| head` that has already exited
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == ""


def _sigint_default():
    # a test run started in the background (``pytest &`` in a non-interactive shell) ignores
    # SIGINT, and children inherit that: give the command the default disposition a terminal has
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_exits_130_with_one_line(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "station.cli", "phantom", "--seed", "3",
                             "--out", str(tmp_path / "p")], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    first = proc.stderr.readline()       # "simulating ...": the command is running
    assert first.startswith("simulating")
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 130
    assert rest.splitlines() == ["fpstation phantom: interrupted"]
    assert not (tmp_path / "p").exists()


def test_ctrl_c_while_the_commands_load_is_one_line_too(monkeypatch):
    import station.cli

    def interrupted():
        raise KeyboardInterrupt   # as if Ctrl-C came while the command modules are imported

    monkeypatch.setattr(station.cli, "build_parser", interrupted)
    result = cli("export", "--out", "x")
    assert result.returncode == 130 and result.stderr == "fpstation export: interrupted\n"


# ------------------------------------------------------------------ 7: messages name their file

def test_match_says_which_template_is_truncated_or_empty(tmp_path, finger_png):
    from core.minutia import Minutia, MinutiaType
    from core.templates import template_from_minutiae, write_iso
    good = tmp_path / "a.iso"
    good.write_bytes(write_iso(template_from_minutiae(
        [Minutia(10 + 5 * i, 20 + 3 * i, 0.1 * i, MinutiaType.ENDING, 50) for i in range(20)],
        width=300, height=300)))
    cut = tmp_path / "b.iso"
    cut.write_bytes(good.read_bytes()[:-7])
    result = cli("match", str(good), str(cut))
    assert result.returncode == 1
    assert f"fpstation match: error: {cut}: template is truncated" in result.stderr
    empty = tmp_path / "c.iso"
    empty.write_bytes(b"")
    result = cli("match", str(empty), str(good))
    assert result.returncode == 1 and f"{empty}: the template is empty (0 bytes)" in result.stderr
    assert "truncated" not in result.stderr


def test_unwrap_of_too_few_points_names_the_scan(tmp_path):
    from core.io.pointcloud_io import ply_bytes
    from core.pointcloud import PointCloud
    scan = tmp_path / "three.ply"
    scan.write_bytes(ply_bytes(PointCloud(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]))))
    result = cli("unwrap", str(scan), "--out", str(tmp_path / "u.png"))
    assert result.returncode == 1 and f"fpstation unwrap: error: {scan}: " in result.stderr


def test_no_python_api_wording_in_cli_messages(tmp_path):
    from core.minutia import Minutia, MinutiaType
    from core.templates import template_from_minutiae, write_iso
    padded = tmp_path / "p.iso"
    padded.write_bytes(write_iso(template_from_minutiae(
        [Minutia(10, 20, 0.5, MinutiaType.ENDING, 50)], width=300, height=300)) + b"\0\0")
    result = cli("template", "show", "--strict", str(padded))
    assert result.returncode == 1 and "strict" in result.stderr
    assert "tolerant=" not in result.stderr
    page = tmp_path / "upload.png"
    page.write_bytes(b"<html>502 Bad Gateway</html>")
    result = cli("minutiae", str(page))
    assert result.returncode == 1 and f"{page}: not an image file" in result.stderr
    assert "upload" not in result.stderr.replace(str(page), "")
    cloud = tmp_path / "scan.foo"
    cloud.write_bytes(tiny_ply(1))
    result = cli("unwrap", str(cloud), "--out", str(tmp_path / "u.png"))
    assert result.returncode == 1 and "format=" not in result.stderr


# ------------------------------------------------------------------ 8: images checked before read

def _sparse_tiff(path: Path, width: int, height: int) -> None:
    """An uncompressed 8-bit grey TIFF header claiming width x height, its pixels a sparse hole."""
    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8), (259, 3, 1, 1),
               (262, 3, 1, 1), (273, 4, 1, 4096), (277, 3, 1, 1), (278, 4, 1, height),
               (279, 4, 1, width * height)]
    ifd = struct.pack("<H", len(entries))
    for tag, kind, count, value in entries:
        ifd += struct.pack("<HHI", tag, kind, count) + (struct.pack("<HH", value, 0) if kind == 3
                                                        else struct.pack("<I", value))
    ifd += struct.pack("<I", 0)
    with open(path, "wb") as fh:
        fh.write(b"II*\x00" + struct.pack("<I", 8) + ifd)
        fh.truncate(4096 + width * height)   # a hole: no disk, but read_bytes would hold it all


def test_a_huge_image_is_refused_from_its_header_without_reading_it(tmp_path):
    big = tmp_path / "big.tif"
    _sparse_tiff(big, 60000, 60000)
    proc = subprocess.Popen([sys.executable, "-m", "station.cli", "minutiae", str(big)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    err = proc.stderr.read()
    assert os.waitstatus_to_exitcode(status) == 1, err
    assert f"{big}: the image has 3600000000 pixels, more than the limit" in err
    assert "Traceback" not in err
    assert usage.ru_maxrss < 1_000_000      # kB: far from the 3.6 GB the body would take


def test_images_too_small_for_a_fingerprint_are_refused(tmp_path, finger_png):
    tiny = tmp_path / "tiny.png"
    tiny.write_bytes(_ridges(size=80))          # 0.16 inch at 500 ppi
    for args in (["minutiae", str(tiny)], ["match", str(tiny), str(finger_png)],
                 ["match", str(finger_png), str(tiny)]):
        result = cli(*args)
        assert result.returncode == 1, result.stdout
        assert f"{tiny}: the image is 80 x 80 pixels at 500 ppi" in result.stderr
        assert "at least 0.2 inch" in result.stderr
    # the same pixels at 250 ppi are a 0.32-inch image: accepted
    assert cli("minutiae", str(tiny), "--ppi", "250").returncode == 0


def test_content_that_contradicts_the_extension_is_refused_everywhere(tmp_path, finger_png):
    from PIL import Image
    import io
    buf = io.BytesIO()
    Image.open(finger_png).convert("L").save(buf, "JPEG", dpi=(500, 500))
    jpeg = buf.getvalue()
    lying = tmp_path / "finger.png"
    lying.write_bytes(jpeg)
    result = cli("minutiae", str(lying))
    assert result.returncode == 1 and "holds JPEG content, not PNG" in result.stderr
    # the session writer and the phone endpoint say no to the same bytes under the same name
    from core.session_manifest import payload_problem
    from drivers.phone.upload import UnsupportedMediaError, validate_image
    assert "holds JPEG content, not PNG" in payload_problem(".png", jpeg)
    with pytest.raises(UnsupportedMediaError, match="misleading"):
        validate_image(jpeg, filename="finger.png")
    honest = tmp_path / "finger.jpg"
    honest.write_bytes(jpeg)
    assert cli("minutiae", str(honest)).returncode == 0


# ------------------------------------------------------------------ 9: conventions

def test_version_and_usage_errors():
    from core.version import __version__
    result = cli("--version")
    assert result.returncode == 0 and result.stdout.strip() == f"fpstation {__version__}"
    for args in (["no-such-command"], ["match", "only-one"], ["export"], ["eval", "fvc", "--seed",
                                                                          "3"]):
        result = cli(*args)
        assert result.returncode == 2, args
        assert "usage:" in result.stderr and "Traceback" not in result.stderr


def test_help_is_plain_text_and_offers_only_options_that_work():
    import argparse
    from station.cli import build_parser
    from station.commands.eval import stage_parser
    texts, stack = [], [build_parser(), stage_parser()]   # eval builds its stages when it runs
    while stack:  # every command and sub-command
        p = stack.pop()
        texts.append(p.format_help())
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
    assert len(texts) > 15
    for text in texts:
        assert "``" not in text and ":func:`" not in text and ":class:`" not in text, text[:200]
    result = cli("eval", "fvc", "--help")
    assert result.returncode == 0 and "--seed" not in result.stdout and "--root" in result.stdout
    assert "--seed" in cli("eval", "phantom", "--help").stdout


def test_quiet_plurals_and_one_line_per_result(tmp_path):
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    folder = make_session(tmp_path / "s", seed=62, png_size=32)
    result = cli("import", str(folder), "--db", url)
    assert result.returncode == 0
    assert result.stdout.count("sess-00062") == 1 and "imported (" not in result.stderr
    assert re.search(r"\(\d+ captures, \d+ files written\)", result.stdout), result.stdout
    result = cli("export", "--out", str(tmp_path / "e"), "--db", url, "--format", "raw")
    assert result.returncode == 0 and ": 1 subject, " in result.stdout
    assert "0 templates (0 images" in result.stdout
    assert cli("export", "--out", str(tmp_path / "e2"), "--db", url, "--format", "raw",
                   "-q").stdout == ""
    assert cli("import", str(folder), "--db", url, "-q").stdout == ""
    from core.minutia import Minutia, MinutiaType
    from core.templates import template_from_minutiae, write_iso
    one = tmp_path / "one.iso"
    one.write_bytes(write_iso(template_from_minutiae([Minutia(10, 20, 0.5, MinutiaType.ENDING, 50)],
                                                     width=300, height=300)))
    shown = cli("template", "show", str(one)).stdout
    assert "1 view, 1 minutia\n" in shown and ", 1 minutia\n" in shown.split("view 1:")[1]


def test_exported_frames_keep_their_session_names_and_no_empty_results_csv(tmp_path):
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    folder = make_session(tmp_path / "s", seed=63, png_size=32)
    assert cli("import", str(folder), "--db", url).returncode == 0
    out = tmp_path / "e"
    assert cli("export", "--out", str(out), "--db", url, "--format", "raw,png").returncode == 0
    names = sorted(p.stem for p in out.rglob("images/*.png"))
    frames = sorted(f"sess-00063_{p.stem}" for p in (folder / "fingers").rglob("contact/*.png"))
    assert len(names) == 8 and set(names) <= set(frames)
    assert not (out / "results.csv").exists()
    assert "results.csv" not in json.loads((out / "export.json").read_text())["manifests"]


def test_out_is_refused_when_it_exists_unless_force(tmp_path, finger_png, scan_ply):
    # minutiae
    t = tmp_path / "t.iso"
    t.write_bytes(b"old")
    result = cli("minutiae", str(finger_png), "--out", str(t))
    assert result.returncode == 1 and "exists" in result.stderr and "--force" in result.stderr
    assert t.read_bytes() == b"old"
    assert cli("minutiae", str(finger_png), "--out", str(t), "--force").returncode == 0
    assert t.read_bytes()[:4] == b"FMR\x00"
    # unwrap (the image and its sidecar)
    u = tmp_path / "u.png"
    assert cli("unwrap", str(scan_ply), "--out", str(u)).returncode == 0
    result = cli("unwrap", str(scan_ply), "--out", str(u))
    assert result.returncode == 1 and "--force" in result.stderr
    assert cli("unwrap", str(scan_ply), "--out", str(u), "--force").returncode == 0
    # phantom: replaces only a recorded session
    p = make_session(tmp_path / "p", seed=65)     # a recorded session is there
    result = cli("phantom", "--seed", "2", "--profile", "small", "--out", str(p))
    assert result.returncode == 1 and "--force" in result.stderr
    assert cli("phantom", "--seed", "2", "--profile", "small", "--out", str(p),
                   "--force").returncode == 0
    assert (p / "truth" / "truth.json").is_file()       # the phantom's, not the old session
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "thesis.tex").write_text("precious")
    result = cli("phantom", "--seed", "2", "--profile", "small", "--out", str(keep), "--force")
    assert result.returncode == 1 and (keep / "thesis.tex").exists()
    # export: replaces only an export, once the new one is complete
    url = f"sqlite:///{tmp_path / 'db.sqlite3'}"
    assert cli("import", str(make_session(tmp_path / "s", seed=64)), "--db", url).returncode == 0
    e = tmp_path / "e"
    args = ["export", "--out", str(e), "--db", url, "--format", "raw"]
    assert cli(*args).returncode == 0
    (e / "stale.txt").write_text("from the old export")
    result = cli(*args)
    assert result.returncode == 1 and "--force" in result.stderr
    assert cli(*args, "--force").returncode == 0
    assert (e / "export.json").is_file() and not (e / "stale.txt").exists()
    assert sorted(x.name for x in tmp_path.iterdir() if x.name.startswith(".e.")) == []
    result = cli("export", "--out", str(keep), "--db", url, "--force")
    assert result.returncode == 1 and (keep / "thesis.tex").exists()


# ------------------------------------------------------------------ 14: eval unwrap installed

def test_eval_unwrap_runs_from_the_packages_alone(tmp_path):
    site = tmp_path / "site"
    for package in ("core", "db", "drivers", "station"):   # what a wheel holds: no benchmarks/
        shutil.copytree(REPO / package, site / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, PYTHONPATH=str(site))
    result = subprocess.run([sys.executable, "-m", "station.cli", "eval", "unwrap", "--seed", "2",
                             "--kind", "middle", "--spacing", "0.08", "--reference-points", "200",
                             "--pixels", "2000", "--json"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    figures = json.loads(result.stdout)
    assert figures["scans"] == 2 and figures["depth_corr_reference"] > 0.9


def test_the_command_line_loads_no_heavy_library_to_list_its_commands():
    """``fpstation --help`` (and --version, and every command's parser) builds without OpenCV,
    SciPy, SQLAlchemy, Open3D or Textual: the commands import them when they run (eval, which
    imports every evaluation module to list its stages, once made --version take seconds)."""
    import sys
    code = ("import sys, station.cli; station.cli.build_parser(); "
            "print(' '.join(m for m in ('cv2', 'scipy', 'sqlalchemy', 'open3d', 'textual', "
            "'core.minutiae', 'db.export') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120, cwd=Path(__file__).resolve().parent.parent)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [], result.stdout
    assert "--root" in cli("eval", "fvc", "--help").stdout          # eval still lists on demand
    assert "contactless" in cli("eval", "--help").stdout
