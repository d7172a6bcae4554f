"""The capture screen: the current step with its instruction for the operator and the subject,
live device state, transfer progress, the capture's quality figures with the pass/retake
verdict, a preview of the capture, and the phone's upload URL (text and QR code)."""
from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Header, Label, ProgressBar, Static

from core.capture import CaptureModality
from station.protocol import STEP_NAMES
from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.state import StationState, finger_label
from station.tui.widgets.panels import (DeviceStrip, FingerOverview, PhoneLink, QualityPanel,
                                        StepList)
from station.tui.widgets.preview import Preview
from station.tui.widgets.redraw import set_display, update_static

__all__ = ["CaptureScreen", "PHASE_TEXT"]

PHASE_TEXT = {
    "idle": ("Ready: press the pedal or Space to capture.", ""),
    "capturing": ("Capturing…", "cyan"),
    "waiting": ("Waiting for the device to come back…", "bold yellow"),
    "acknowledged": ("Recorded.", "green"),
    "retry": ("The device asks to try again.", "bold yellow"),
    "failed": ("The capture did not happen.", "bold red"),
    "cancelled": ("Cancelled.", "yellow"),
}


def processing_line(state: StationState) -> Text:
    """Where the background processing stands, in a few words per finger."""
    if not state.processing:
        return Text("")
    text = Text("Processing (F4)", "bold")
    for position, finger in sorted(state.processing.items()):
        running = [(k, p) for k, s, p, _m in finger.stages if s in ("running", "storing")]
        if finger.finished:
            failed = [k for k, s, _p, _m in finger.stages if s == "failed"]
            word, style = ("failed: " + ", ".join(failed), "red") if failed else ("done", "green")
        elif running:
            key, progress = running[0]
            word, style = f"{key} {progress:.0%}", "cyan"
        else:
            word, style = "queued", ""
        text.append(f"\n{finger_label(position)} ")
        text.append(word, style)
    return text


class CaptureScreen(StationScreen):
    """One protocol step at a time; the pedal (or Space) captures."""

    BINDINGS = [
        Binding("space", "app.capture", "Capture"),
        Binding("r", "app.retake", "Retake"),
        Binding("s", "app.skip_step", "Skip step"),
        Binding("S", "app.skip_finger", "Skip finger"),
        Binding("b", "app.back", "Back"),
        Binding("n", "app.forward", "Next"),
        Binding("escape", "app.cancel_capture", "Cancel"),
    ]

    DEFAULT_CSS = """
    CaptureScreen #capture-head { height: 1; padding: 0 1; background: $boost; }
    CaptureScreen #capture-body { height: 1fr; }
    CaptureScreen #capture-left { width: 30; padding: 0 1; border-right: solid $primary-background; }
    CaptureScreen #capture-middle { width: 1fr; padding: 0 1; }
    CaptureScreen #capture-right { width: 60; padding: 0 1; border-left: solid $primary-background; }
    CaptureScreen .section { text-style: bold; margin-top: 1; }
    CaptureScreen #overview { margin-top: 1; }
    CaptureScreen #processing-line { margin-top: 1; }
    CaptureScreen #transfer { margin: 0 0 1 0; }
    CaptureScreen #transfer Bar { width: 1fr; }
    CaptureScreen #phone { height: auto; }
    CaptureScreen #rejections { color: $warning; height: auto; }
    """

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="capture-head")
        with Horizontal(id="capture-body"):
            with VerticalScroll(id="capture-left"):
                yield StepList(id="steps")
                yield FingerOverview(id="overview")
                yield Static(id="processing-line")
            with VerticalScroll(id="capture-middle"):
                yield Label("Operator", classes="section")
                yield Static(id="instruction-operator")
                yield Label("Subject", classes="section")
                yield Static(id="instruction-subject")
                yield Label("Capture", classes="section")
                yield Static(id="capture-status")
                yield ProgressBar(total=None, show_eta=False, show_percentage=False,
                                  id="transfer")
                yield DeviceStrip(id="device-strip")
                yield Static(id="rejections")
                yield PhoneLink(id="phone")
            with VerticalScroll(id="capture-right"):
                yield Label("Quality", classes="section")
                yield QualityPanel(id="quality")
                yield Preview(self.app.config.preview, "Preview", id="preview")
        yield KeyBar()

    def render_state(self, state: StationState, changed: frozenset[str]) -> None:
        snap = state.protocol
        cap = state.capture
        shown = cap.request if cap.busy and cap.request is not None else \
            (snap.request if snap is not None else None)
        if changed & {"protocol", "session", "capture"}:
            self._head(state, shown)
            position = shown.position if shown is not None else (
                snap.fingers[-1] if snap is not None and snap.fingers else None)
            self.query_one(StepList).show(snap, position)
            self.query_one(FingerOverview).show(snap)
            if shown is not None:
                self.put("#instruction-operator", shown.instruction.operator)
                self.put("#instruction-subject", shown.instruction.subject)
            else:
                done = snap is not None and snap.complete
                self.put("#instruction-operator",
                    "Every step is captured or skipped: open the summary (F6) to finish the "
                    "session." if done else "Start or resume a session first.")
                self.put("#instruction-subject", "")
        if changed & {"capture", "protocol"}:
            self._status(state)
            last = cap if cap.phase == "acknowledged" else None
            step = last.request.step if last is not None else None
            report = last.quality if last is not None else self._last_quality(state)
            self.query_one(QualityPanel).show(report, step or self._last_step(state))
            preview = last.preview if last is not None else None
            if preview is None and last is not None:
                preview = state.previews.get(last.request.key)
            caption = ""
            if last is not None:
                caption = f"{finger_label(last.request.position)} {last.request.step}"
                if preview is None and last.request.modality == CaptureModality.SCAN_3D:
                    caption += " (drawing the scan…)"
            self.query_one(Preview).show(preview, caption)
        if changed & {"devices"}:
            self.query_one(DeviceStrip).show(state)
        if changed & {"processing", "session"}:
            self.put("#processing-line", processing_line(state))
        if changed & {"phone", "capture", "protocol"}:
            phone = self.query_one(PhoneLink)
            wants = state.wants_phone()
            set_display(phone, wants)
            if wants:
                phone.show(state.phone_url)
            rejections = self.query_one("#rejections", Static)
            if wants and state.rejections:
                r = state.rejections[0]
                update_static(rejections, Text(f"Last upload refused ({r.status} {r.reason}): "
                                               f"{r.message}"))
            else:
                update_static(rejections, "")

    def _head(self, state: StationState, shown) -> None:
        snap = state.protocol
        text = Text()
        if snap is None or state.session is None:
            text.append("no session", "dim")
        else:
            text.append(f"{snap.subject}", "bold")
            if shown is not None:
                index = STEP_NAMES.index(shown.step) + 1
                text.append(f"  ·  {finger_label(shown.position)}  ·  ")
                text.append(f"{shown.step}", "bold cyan")
                text.append(f" ({index} of {len(STEP_NAMES)})")
                if shown.is_retake:
                    text.append(f"  retake, attempt {shown.attempt}", "yellow")
            text.append(f"  ·  session {snap.done + snap.skipped} of {snap.total} steps"
                        + (f", {snap.skipped} skipped" if snap.skipped else ""))
            if state.session.resumed:
                text.append("  (resumed)", "dim")
        self.put("#capture-head", text)

    def _status(self, state: StationState) -> None:
        cap = state.capture
        head, style = PHASE_TEXT.get(cap.phase, (cap.phase, ""))
        text = Text(head, style)
        if cap.phase == "capturing" and cap.request is not None:
            if cap.request.modality == CaptureModality.PHOTO:
                text = Text("Waiting for the phone upload… (Escape cancels)", "cyan")
            elif cap.request.modality == CaptureModality.CONTACT_FRAME:
                text = Text("Recording the rolling sequence…", "cyan")
            else:
                text = Text("Scanning and transferring…", "cyan")
        if cap.phase == "acknowledged" and cap.quality is not None and \
                not getattr(cap.quality, "passed", True):
            text.append("  The quality check asks for a retake: press r.", "bold red")
        if cap.message:
            text.append(f"\n{cap.message}")
        self.put("#capture-status", text)
        bar = self.query_one("#transfer", ProgressBar)
        set_display(bar, cap.busy or cap.phase == "acknowledged")
        if cap.busy:
            bar.update(total=None)
        elif cap.phase == "acknowledged":
            bar.update(total=1, progress=1)

    @staticmethod
    def _last_quality(state: StationState):
        snap = state.protocol
        if snap is None or snap.last is None:
            return None
        return state.quality.get(snap.last)

    @staticmethod
    def _last_step(state: StationState) -> str | None:
        snap = state.protocol
        if snap is None or snap.last is None or snap.last not in state.quality:
            return None
        return snap.last.step
