"""The real ``fpstation`` binary in a tmux pane, for the terminal tests: start it, send keys,
read the screen, kill it (SIGKILL), read its exit status. One private tmux server per test."""
from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "phantom-small-seed7-index"
FPSTATION = Path(sys.executable).parent / "fpstation"


def need_tmux() -> str:
    path = shutil.which("tmux")
    if path is None:
        pytest.skip("tmux is not installed (python3 tools/bootstrap.py setup installs it where "
                    "it may use apt-get)")
    return path


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def replay_config(folder: Path, phone_port: int | None = None, *, station_id="tmux-booth",
                  token: str = "terminal-test-0001") -> Path:
    """A station configuration on the bundled fixture's replay:// devices (looped) and, with a
    port, the real HTTP phone endpoint."""
    lines = ["[station]", f'id = "{station_id}"', "", "[devices]",
             f'scanner = "replay://{FIXTURE}?device=scanner&loop=true"',
             f'contact = "replay://{FIXTURE}?device=contact&loop=true"']
    if phone_port is not None:
        spool = folder / "phone-spool"
        lines.append(f'phone = "http://127.0.0.1:{phone_port}?token={token}&spool={spool}"')
    path = folder / "station.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _zombie_status(pid: int) -> int | None:
    """Exit status of a process that has exited but is not reaped yet (a zombie), from
    /proc/PID/stat's exit_code field; None while it runs. tmux sometimes leaves its pane's
    process unreaped for a long while here, so its own status never comes."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()     # from field 3 (state) on
    if fields[0] != "Z" or len(fields) < 50:
        return None
    code = int(fields[49])                             # field 52: exit_code as waitpid gives it
    return code >> 8 if code & 0x7F == 0 else 128 + (code & 0x7F)


class TmuxStation:
    """``fpstation station ...`` in a detached tmux session of its own server."""

    def __init__(self, folder: Path, args: list[str], *, width: int = 140, height: int = 44):
        self.tmux = need_tmux()
        self.folder = folder
        self.args = [str(FPSTATION), "station", *args]
        self.width, self.height = width, height
        self.socket = f"fpstation-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.runs = 0
        self.target = ""

    def _tmux(self, *args: str, check: bool = True) -> str:
        done = subprocess.run([self.tmux, "-L", self.socket, "-f", "/dev/null", *args],
                              capture_output=True, text=True, timeout=30)
        if check and done.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout

    def start(self) -> "TmuxStation":
        """Start the station (again) in a new tmux session; its pane stays after it exits."""
        if self.target:      # the dead pane of the last run (tmux 3.3 fails beside it)
            self._tmux("kill-session", "-t", self.target, check=False)
        self.runs += 1
        self.target = f"station{self.runs}"
        env = {"TERM": "xterm-256color", "COLORTERM": "truecolor",
               "COLUMNS": str(self.width), "LINES": str(self.height)}
        command = " ".join(f"{k}={shlex.quote(v)}" for k, v in env.items()) + " exec " + \
            shlex.join(self.args)
        size = f"{self.width}x{self.height}"
        self._tmux("new-session", "-d", "-s", self.target, "-x", str(self.width), "-y",
                   str(self.height), "-c", str(self.folder), command, ";",
                   "set-option", "-g", "window-size", "manual", ";",
                   "set-option", "-g", "default-size", size, ";",
                   "set-option", "-t", self.target, "remain-on-exit", "on", ";",
                   "resize-window", "-t", self.target, "-x", str(self.width), "-y",
                   str(self.height))
        return self

    @property
    def pid(self) -> int:
        return int(self._tmux("display-message", "-p", "-t", self.target, "#{pane_pid}").strip())

    def alive(self) -> bool:
        return self._tmux("display-message", "-p", "-t", self.target,
                          "#{pane_dead}").strip() != "1"

    def exit_status(self) -> int | None:
        if self.alive():
            return None
        # tmux marks the pane dead when its terminal closes, which can come before the process
        # has exited and been reaped: until then its status is empty (still exiting)
        status, signal = self._tmux("display-message", "-p", "-t", self.target,
                                    "#{pane_dead_status}|#{pane_dead_signal}").strip().split("|")
        if status:
            return int(status)
        if signal:
            return 128 + int(signal)
        return _zombie_status(self.pid)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", self.target)

    def send(self, *keys: str) -> None:
        """Keys by tmux name (Enter, Space, Escape, F1, C-q, ...)."""
        self._tmux("send-keys", "-t", self.target, *keys)

    def type(self, text: str) -> None:
        self._tmux("send-keys", "-t", self.target, "-l", text)

    def wait(self, pattern: str, timeout: float = 60.0) -> re.Match:
        """Wait until the screen matches ``pattern`` (a regular expression)."""
        end = time.monotonic() + timeout
        screen = ""
        while time.monotonic() < end:
            screen = self.screen()
            found = re.search(pattern, screen)
            if found:
                return found
            if not self.alive():
                break
            time.sleep(0.1)
        raise AssertionError(f"the station's screen never showed {pattern!r} (alive: "
                             f"{self.alive()}); it shows:\n{screen}")

    def wait_exit(self, timeout: float = 60.0) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            status = self.exit_status()
            if status is not None:
                return status
            time.sleep(0.1)
        raise AssertionError(f"the station did not exit within {timeout:g} s:\n{self.screen()}")

    def children(self) -> list[int]:
        """Process ids of the station's child processes (pipeline workers, trackers)."""
        try:
            text = Path(f"/proc/{self.pid}/task/{self.pid}/children").read_text()
        except OSError:
            return []
        return [int(p) for p in text.split()]

    def kill(self) -> list[int]:
        """SIGKILL the station (not its children); returns the children it had."""
        children = self.children()
        os.kill(self.pid, signal.SIGKILL)
        self.wait_exit(10)
        return children

    def close(self) -> None:
        if self.target and self.alive():
            try:
                os.kill(self.pid, signal.SIGTERM)
            except OSError:
                pass
        self._tmux("kill-server", check=False)


def wait_gone(pids: list[int], timeout: float = 30.0) -> list[int]:
    """Wait for processes to end; returns those still running after ``timeout``."""
    end = time.monotonic() + timeout
    left = list(pids)
    while left and time.monotonic() < end:
        left = [p for p in left if _running(p)]
        time.sleep(0.1)
    return left


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
