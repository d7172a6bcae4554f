#!/usr/bin/env python3
"""Set up fpstation on a fresh machine and run its main job or its tests.

Usage: ``python3 tools/bootstrap.py demo [ARGS...]`` or ``python3 tools/bootstrap.py test [PYTEST ARGS...]``.
Needs only Python >= 3.11 and the OS; everything else is installed into ``.venv/`` here.
"""
from __future__ import annotations

import ctypes.util
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv"
STAMP = VENV / ".fpstation-installed"
# The system packages the project can use; installed when running as root on Debian/Ubuntu.
# libusb-1.0 is also shipped by the `libusb-package` wheel, which fpstation falls back on
# (see docs/install.md), so a non-root machine still works.
APT_PACKAGES = {"libusb-1.0-0": "usb-1.0"}
# Programs the tests use (the station's terminal smoke test runs it in tmux), by command name.
APT_TOOLS = {"tmux": "tmux"}


def say(msg: str) -> None:
    print(f"[bootstrap] {msg}", flush=True)


def ensure_system_libraries() -> None:
    missing = [pkg for pkg, lib in APT_PACKAGES.items() if ctypes.util.find_library(lib) is None]
    missing += [pkg for pkg, exe in APT_TOOLS.items() if shutil.which(exe) is None]
    if not missing:
        return
    if os.name != "posix" or os.geteuid() != 0 or shutil.which("apt-get") is None:
        say(f"system packages {missing} not found and cannot be installed here (not root, or no "
            "apt-get); the pip-installed libusb-package is used instead, and the tests that need "
            "tmux are skipped")
        return
    say(f"installing system packages: {' '.join(missing)}")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        subprocess.run(["apt-get", "update", "-qq"], check=True, env=env)
        subprocess.run(["apt-get", "install", "-y", "-qq", *missing], check=True, env=env)
    except subprocess.CalledProcessError as exc:  # the wheel fallback still works
        say(f"apt-get failed ({exc}); continuing with the pip-installed libusb-package")


def venv_python() -> Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"fpstation needs Python >= 3.11; this is {sys.version.split()[0]}")
    if not venv_python().exists():
        say(f"creating {VENV}")
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()
                            + (ROOT / "constraints.txt").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == digest:
        return
    say("installing fpstation and its dependencies into .venv (first run takes a few minutes)")
    py = str(venv_python())
    subprocess.run([py, "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    # constraints.txt pins the tested versions: phantom fixtures are byte-identical only with them
    subprocess.run([py, "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"),
                    "-e", f"{ROOT}[test]"], check=True)
    STAMP.write_text(digest + "\n")


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "setup"}:
        print(__doc__)
        return 2
    ensure_system_libraries()
    ensure_venv()
    bindir = venv_python().parent
    if argv[0] == "setup":
        return 0
    if argv[0] == "demo":
        # --force: the main job replaces its own previous output (never another folder)
        return subprocess.call([str(bindir / "fpstation"), "demo", "--force", *argv[1:]], cwd=ROOT)
    return subprocess.call([str(venv_python()), "-m", "pytest", *argv[1:]], cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
