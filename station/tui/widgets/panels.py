"""The station's small display widgets: device list and strip, device events, the protocol's
steps, the quality verdict and the phone link (URL and QR code). Each renders a view of
:class:`station.tui.state.StationState` with Rich text; none holds state of its own."""
from __future__ import annotations

from functools import lru_cache

from rich.cells import cell_len
from rich.table import Table
from rich.text import Text
from textual.widgets import DataTable, Static

from station.protocol import ProtocolSnapshot
from station.tui.widgets.redraw import update_built, update_static
from station.tui.state import StationState, finger_label

__all__ = ["DeviceTable", "DeviceStrip", "DeviceEvents", "StepList", "FingerOverview",
           "QualityPanel", "PhoneLink", "STATE_STYLE", "ROLE_TITLES"]

ROLE_TITLES = {"scanner": "3D scanner", "contact": "contact sensor", "phone": "phone camera",
               "trigger": "foot pedal"}
STATE_STYLE = {"ready": "green", "busy": "cyan", "lost": "bold red", "error": "bold red",
               "opening": "yellow", "closed": "dim"}
STEP_MARK = {"done": ("✔", "green"), "skipped": ("⤼", "yellow"), "pending": ("·", "dim")}


class DeviceTable(DataTable):
    """Every configured device: role, state, identity, URL and the last problem."""

    COLUMNS = ("role", "state", "device", "URL", "problem")
    URL_WIDTH = 44                      # long device URLs would push "problem" off screen

    def on_mount(self) -> None:
        self.cursor_type = "row"
        self._set_rows([])

    def show(self, state: StationState) -> None:
        if state.devices_opening and not state.devices:
            self._set_rows([("…", Text("opening", "yellow"), "", "", "")])
            return
        if not state.devices:
            self._set_rows([("-", Text("none configured", "yellow"), "", "",
                             "add [devices] to the station configuration")])
            return
        rows = []
        for role, dev in state.devices.items():
            # a ready device has no problem now (its history is in the device events)
            problem = dev.problem if dev.state != "ready" else ""
            if dev.attempts and dev.state != "ready":
                problem = f"{problem} (attempt {dev.attempts})".strip()
            rows.append((ROLE_TITLES.get(role, role),
                         Text(dev.state, STATE_STYLE.get(dev.state, "")),
                         dev.identity, dev.url, problem[:60]))
        self._set_rows(rows, keys=list(state.devices))

    def _set_rows(self, rows: list[tuple], keys: list[str] | None = None) -> None:
        """The rows, under columns as wide as their widest cell: the widths are set here rather
        than measured by the table when idle, which a table under a modal screen may draw
        before (its columns then showed cut, "3D s")."""
        # role and state as wide as their longest name, so they keep still as states change
        shown = (tuple(tuple(str(c) for c in row) for row in rows), tuple(keys or ()))
        if shown == getattr(self, "_rows_shown", None):
            return                      # the same rows: not cleared and measured again
        self._rows_shown = shown
        least = (max(map(len, ROLE_TITLES.values())), max(map(len, STATE_STYLE)), 0, 0, 0)
        widths = [max([len(label), least[i]] + [cell_len(str(row[i])) for row in rows])
                  for i, label in enumerate(self.COLUMNS)]
        widths[3] = self.URL_WIDTH
        self.clear(columns=True)
        for label, width in zip(self.COLUMNS, widths):
            self.add_column(label, width=width)
        for row, key in zip(rows, keys or [None] * len(rows)):
            self.add_row(*row, key=key)


class DeviceStrip(Static):
    """One line: each device's state, for the capture screen."""

    def show(self, state: StationState) -> None:
        text = Text()
        if not state.devices:
            text.append("devices: opening…" if state.devices_opening else "no devices",
                        "yellow")
        for role, dev in state.devices.items():
            if text:
                text.append("   ")
            text.append(f"{ROLE_TITLES.get(role, role)} ")
            text.append(f"● {dev.state}", STATE_STYLE.get(dev.state, ""))
        update_static(self, text)


class DeviceEvents(Static):
    """The latest lost/restored events, newest first."""

    def show(self, state: StationState, limit: int = 6) -> None:
        if not state.device_events:
            update_static(self, Text("no device lost or restored yet", "dim"))
            return
        text = Text()
        for ev in list(state.device_events)[:limit]:
            if text:
                text.append("\n")
            style = "bold red" if ev.event == "lost" else "green"
            text.append(f"{ev.at}  {ROLE_TITLES.get(ev.role, ev.role)} ")
            text.append(ev.event, style)
            if ev.reason and ev.reason != ev.event:
                text.append(f": {ev.reason}"[:90], "dim")
        update_static(self, text)


class StepList(Static):
    """The steps of one finger with their status (the cursor's step marked)."""

    def show(self, snap: ProtocolSnapshot | None, position: int | None) -> None:
        if snap is None or position is None:
            update_static(self, "")
            return
        cursor = snap.cursor
        text = Text(finger_label(position), "bold")
        for view in snap.finger_steps(position):
            mark, style = STEP_MARK[view.status.value]
            if cursor is not None and cursor.position == position and cursor.step == view.step:
                mark, style = "▶", "bold cyan"
            text.append(f"\n{mark} ", style)
            text.append(view.step, style)
            if view.attempts > 1:
                text.append(f" ×{view.attempts}")
            if view.reason:
                text.append(f"\n   {view.reason}", "yellow")
        update_static(self, text)


def _stack(*renderables):
    grid = Table.grid()
    for r in renderables:
        grid.add_row(r)
    return grid


class FingerOverview(Static):
    """Every finger of the session: steps done / skipped / pending."""

    def show(self, snap: ProtocolSnapshot | None) -> None:
        if snap is None:
            update_static(self, "")
            return
        cur = snap.cursor.position if snap.cursor is not None else None
        rows = []
        for p in snap.fingers:
            steps = snap.finger_steps(p)
            done = sum(s.status.value == "done" for s in steps)
            skipped = sum(s.status.value == "skipped" for s in steps)
            rows.append((p, done, skipped, len(steps)))
        update_built(self, (tuple(rows), cur), lambda: self._table(rows, cur))

    @staticmethod
    def _table(rows, cur) -> Table:
        table = Table.grid(padding=(0, 1))
        table.add_column()
        table.add_column(justify="right")
        for p, done, skipped, total in rows:
            style = "bold cyan" if p == cur else ("green" if done + skipped == total else "")
            figures = f"{done}/{total}" + (f" {skipped} skipped" if skipped else "")
            table.add_row(Text(finger_label(p), style), Text(figures, style))
        return table


class QualityPanel(Static):
    """The capture's quality figures, each against its threshold, and the verdict."""

    def show(self, report, step: str | None = None) -> None:
        if report is None:
            update_static(self, Text("no capture judged yet", "dim"))
            return
        update_built(self, (report, step), lambda: self._verdict(report, step))

    @staticmethod
    def _verdict(report, step: str | None):
        verdict = getattr(report, "verdict", "?")
        head = Text()
        head.append(f"{step}: " if step else "")
        head.append(" PASS " if verdict == "pass" else " RETAKE ",
                    "bold black on green" if verdict == "pass" else "bold white on red")
        table = Table(box=None, padding=(0, 1), show_header=True, header_style="bold")
        table.add_column("figure")
        table.add_column("value", justify="right")
        table.add_column("needs", justify="right")
        table.add_column("", width=1)
        for check in getattr(report, "checks", ()):
            value = "-" if check.value is None else f"{check.value:.4g}"
            unit = f" {check.unit}" if check.unit and check.unit != check.figure else ""
            op = {">=": "≥", "<=": "≤"}.get(check.op, check.op)
            table.add_row(check.figure, value + unit, f"{op} {check.threshold:g}{unit}",
                          Text("✔", "green") if check.passed else Text("✘", "bold red"))
        reasons = Text("\n".join(getattr(report, "reasons", ())), "red")
        return _stack(head, table, reasons) if reasons else _stack(head, table)


@lru_cache(maxsize=8)
def _qr(url: str) -> str | None:
    from drivers.phone.server import qr_text
    return qr_text(url)


class PhoneLink(Static):
    """The phone upload URL as text and as a QR code (block characters)."""

    def show(self, url: str | None, *, qr: bool = True) -> None:
        if not url:
            update_static(self, Text("phone endpoint not open", "dim"))
            return
        text = Text()
        text.append("Phone upload page: ", "bold")
        text.append(url, "underline")
        code = _qr(url) if qr else None
        if code:
            text.append("\n" + code.rstrip("\n"))
        elif qr:
            text.append("\n(install the qrcode package for a QR code)", "dim")
        update_static(self, text)
