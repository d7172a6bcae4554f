"""Modal dialogs: an error (a title and one sentence saying what to do), the skip reason, the
offer to resume an unfinished session, a yes/no question and the export folder."""
from __future__ import annotations

from pathlib import Path

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, OptionList, Static
from textual.widgets.option_list import Option

from station.tui.state import finger_label

__all__ = ["ErrorModal", "SkipModal", "ResumeModal", "ConfirmModal", "ExportModal",
           "SKIP_REASONS"]

#: Reasons offered when a step or finger is skipped (any other text may be typed).
SKIP_REASONS = ("finger missing (amputation)", "finger injured or bandaged",
                "device unavailable", "subject declined this capture")

MODAL_CSS = """
{name} {{ align: center middle; }}
{name} > Vertical {{ width: 76; height: auto; max-height: 90%; border: thick $primary;
                     background: $surface; padding: 1 2; }}
{name} .modal-title {{ text-style: bold; width: 100%; margin-bottom: 1; }}
{name} .modal-buttons {{ height: auto; margin-top: 1; align-horizontal: right; }}
{name} .modal-buttons Button {{ margin-left: 2; }}
"""


def _first_sentence(text: str) -> str:
    """One sentence saying what to do: a message's first sentence (our messages put what to
    do after a semicolon in the same sentence), capitalised, with its full stop."""
    text = " ".join(str(text).split())
    head, sep, _rest = text.partition(". ")
    if sep and len(head) > 20:
        text = head
    text = text[:1].upper() + text[1:]
    return text if text.endswith((".", "!", "?")) else text + "."


class ErrorModal(ModalScreen[None]):
    """A title and one sentence saying what to do; Enter or Escape closes it."""

    DEFAULT_CSS = MODAL_CSS.format(name="ErrorModal") + """
    ErrorModal > Vertical { border: thick $error; }
    ErrorModal .modal-title { color: $error; }
    """
    BINDINGS = [Binding("escape,enter", "dismiss_modal", "Close")]

    def __init__(self, title: str, text: str):
        super().__init__()
        self.error_title = title
        self.text = _first_sentence(text)

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.error_title, classes="modal-title", id="error-title")
            yield Static(self.text, id="error-text")
            with Horizontal(classes="modal-buttons"):
                yield Button("OK", variant="primary", id="ok")

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(None)

    def action_dismiss_modal(self) -> None:
        self.dismiss(None)


class SkipModal(ModalScreen[str | None]):
    """Why is the step (or finger) skipped: a reason from the list, or typed."""

    DEFAULT_CSS = MODAL_CSS.format(name="SkipModal")
    BINDINGS = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, what: str):
        super().__init__()
        self.what = what

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(f"Skip {self.what}: why?", classes="modal-title")
            yield OptionList(*[Option(r, id=f"r{i}") for i, r in enumerate(SKIP_REASONS)],
                             id="reasons")
            yield Input(placeholder="or type the reason and press Enter", id="reason")
            with Horizontal(classes="modal-buttons"):
                yield Button("Cancel", id="cancel")
                yield Button("Skip", variant="warning", id="skip")

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        self.query_one("#reason", Input).value = str(event.option.prompt)
        self._done()

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self._done()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "skip":
            self._done()
        else:
            self.dismiss(None)

    def _done(self) -> None:
        reason = self.query_one("#reason", Input).value.strip()
        if not reason:
            self.notify("Say why the step is skipped: choose a reason or type one.",
                        severity="warning")
            return
        self.dismiss(reason)

    def action_cancel(self) -> None:
        self.dismiss(None)


class ResumeModal(ModalScreen[Path | None]):
    """Unfinished sessions found at start: resume one, or not now."""

    DEFAULT_CSS = MODAL_CSS.format(name="ResumeModal")
    BINDINGS = [Binding("escape", "cancel", "Not now")]

    def __init__(self, sessions: list):
        super().__init__()
        self.sessions = sessions

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label("Resume an unfinished session?", classes="modal-title")
            yield Static("The station stopped before these sessions were finished; every "
                         "acknowledged capture is kept. Choose one to go on where it stopped.")
            options = []
            for i, s in enumerate(self.sessions):
                nxt = (f"next: {finger_label(s.next_step.position)} {s.next_step.step}"
                       if s.next_step is not None else "all steps captured")
                options.append(Option(f"{s.subject}  ·  {s.captures} captures  ·  {nxt}  ·  "
                                      f"{s.session_id}", id=f"s{i}"))
            yield OptionList(*options, id="sessions")
            with Horizontal(classes="modal-buttons"):
                yield Button("Not now", id="cancel")
                yield Button("Resume", variant="primary", id="resume")

    def on_mount(self) -> None:
        self.query_one("#sessions", OptionList).highlighted = 0

    def on_option_list_option_selected(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(self.sessions[event.option_index].folder)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "resume":
            index = self.query_one("#sessions", OptionList).highlighted or 0
            self.dismiss(self.sessions[index].folder)
        else:
            self.dismiss(None)

    def action_cancel(self) -> None:
        self.dismiss(None)


class ConfirmModal(ModalScreen[bool]):
    """A question with a yes and a no button (Escape: no)."""

    DEFAULT_CSS = MODAL_CSS.format(name="ConfirmModal")
    BINDINGS = [Binding("escape", "no", "No"), Binding("y", "yes", "Yes")]

    def __init__(self, title: str, text: str, yes: str = "Yes", no: str = "No"):
        super().__init__()
        self.question_title, self.text, self.yes, self.no = title, text, yes, no

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.question_title, classes="modal-title")
            yield Static(self.text)
            with Horizontal(classes="modal-buttons"):
                yield Button(self.no, id="no")
                yield Button(self.yes, variant="warning", id="yes")

    def on_button_pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")

    def action_yes(self) -> None:
        self.dismiss(True)

    def action_no(self) -> None:
        self.dismiss(False)


class ExportModal(ModalScreen[Path | None]):
    """Where to export the subject's records (a new folder)."""

    DEFAULT_CSS = MODAL_CSS.format(name="ExportModal")
    BINDINGS = [Binding("escape", "cancel", "Cancel")]

    def __init__(self, default: Path):
        super().__init__()
        self.default = default

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label("Export this subject's records", classes="modal-title")
            yield Static("Templates, images, point clouds and manifests go to a new folder "
                         "(docs/formats/export.md).")
            yield Input(str(self.default), id="folder")
            with Horizontal(classes="modal-buttons"):
                yield Button("Cancel", id="cancel")
                yield Button("Export", variant="primary", id="export")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self._done()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "export":
            self._done()
        else:
            self.dismiss(None)

    def _done(self) -> None:
        text = self.query_one("#folder", Input).value.strip()
        if not text:
            self.notify("Type the folder to export to.", severity="warning")
            return
        self.dismiss(Path(text).expanduser())

    def action_cancel(self) -> None:
        self.dismiss(None)
