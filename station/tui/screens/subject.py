"""The subject screen: the subject's pseudonym, the consent, and the fingers to capture (all
ten in ISO order by default)."""
from __future__ import annotations

import re

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Checkbox, Header, Input, Label, SelectionList, Static
from textual.widgets.selection_list import Selection

from station.protocol import ISO_ORDER
from station.tui.screens.base import StationScreen
from station.tui.widgets.keybar import KeyBar
from station.tui.state import finger_label

__all__ = ["SubjectScreen", "SubjectChoice", "check_pseudonym"]

PSEUDONYM = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
CONSENT_TEXT = ("The subject has read the information sheet and consents to the capture and "
                "storage of their fingerprints for this enrollment.")


def check_pseudonym(text: str) -> str | None:
    """What is wrong with a pseudonym (None when it is acceptable)."""
    if not text:
        return "Type the subject's pseudonym (never a name)."
    if not PSEUDONYM.match(text):
        return ("A pseudonym is 1-64 letters, digits, '.', '_' or '-', starting with a letter "
                "or digit; change it.")
    return None


class SubjectChoice:
    """What the subject screen hands to the app: pseudonym, consent, fingers."""

    __slots__ = ("pseudonym", "consent", "fingers")

    def __init__(self, pseudonym: str, consent: bool, fingers: tuple[int, ...]):
        self.pseudonym, self.consent, self.fingers = pseudonym, consent, fingers


class SubjectScreen(StationScreen):
    """Pseudonym, consent, fingers; Start opens the capture screen."""

    BINDINGS = [
        Binding("escape", "app.show('start')", "Back"),
        Binding("ctrl+s", "start", "Start capture"),
        Binding("ctrl+t", "consent", "Consent given"),
        Binding("ctrl+g", "all_fingers", "All fingers"),
    ]

    DEFAULT_CSS = """
    SubjectScreen #subject-body { padding: 1 2; }
    SubjectScreen .section { text-style: bold; margin-top: 1; }
    SubjectScreen #pseudonym { width: 40; }
    SubjectScreen #fingers { height: 12; width: 50; }
    SubjectScreen #subject-problem { color: $error; height: auto; }
    SubjectScreen #subject-buttons { height: 3; margin-top: 1; }
    SubjectScreen #subject-buttons Button { margin-right: 2; }
    """

    def compose(self) -> ComposeResult:
        default = set(self.app.config.fingers or range(1, 11))
        yield Header()
        with Vertical(id="subject-body"):
            yield Label("Subject pseudonym", classes="section")
            yield Input(placeholder="e.g. P-0042 (never the subject's name)", id="pseudonym")
            yield Label("Consent", classes="section")
            yield Checkbox(CONSENT_TEXT, id="consent")
            yield Label("Fingers (ISO order; space toggles)", classes="section")
            yield SelectionList[int](
                *[Selection(finger_label(int(p)), int(p), int(p) in default) for p in ISO_ORDER],
                id="fingers")
            yield Static("", id="subject-problem")
            with Horizontal(id="subject-buttons"):
                yield Button("Back", id="back")
                yield Button("Start capture", variant="primary", id="start")
        yield KeyBar()

    def on_screen_resume(self) -> None:
        # StationScreen's handler redraws too (Textual calls the handler of every class)
        self.query_one("#pseudonym", Input).focus()

    def reset(self) -> None:
        """Clear the form for the next subject."""
        self.query_one("#pseudonym", Input).value = ""
        self.query_one("#consent", Checkbox).value = False
        fingers = self.query_one("#fingers", SelectionList)
        default = set(self.app.config.fingers or range(1, 11))
        fingers.deselect_all()
        for p in default:
            fingers.select(p)
        self.query_one("#subject-problem", Static).update("")

    def choice(self) -> tuple[SubjectChoice | None, str | None]:
        """The form's content, or what is missing."""
        pseudonym = self.query_one("#pseudonym", Input).value.strip()
        problem = check_pseudonym(pseudonym)
        if problem:
            return None, problem
        consent = self.query_one("#consent", Checkbox).value
        if not consent:
            return None, "Tick the consent box once the subject has agreed; without it nothing " \
                         "is captured."
        fingers = tuple(sorted(self.query_one("#fingers", SelectionList).selected))
        if not fingers:
            return None, "Choose at least one finger."
        return SubjectChoice(pseudonym, consent, fingers), None

    def action_consent(self) -> None:
        """Tick (or untick) the consent box from anywhere on the form."""
        box = self.query_one("#consent", Checkbox)
        box.value = not box.value

    def action_all_fingers(self) -> None:
        self.query_one("#fingers", SelectionList).select_all()

    def action_start(self) -> None:
        choice, problem = self.choice()
        self.query_one("#subject-problem", Static).update(problem or "")
        if choice is not None:
            self.app.start_session(choice)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.query_one("#consent", Checkbox).focus()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        if event.button.id == "start":
            self.action_start()
        else:
            self.app.action_show("start")
