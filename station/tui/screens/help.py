"""The help screen: the capture protocol in short, every key of every screen, where things
are stored and how an interrupted session resumes."""
from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Markdown

__all__ = ["HelpScreen", "HELP_TEXT"]

HELP_TEXT = """\
# fpstation: the operator's station

**The protocol.** For each chosen finger, in ISO finger-position order: a 3D scan from the
left and from the right, three phone photos (frontal, tilted left, tilted right), then one
rolling sequence on the contact sensor (eight frames are sampled from it). Each capture is
recorded on disk before the station moves on, and judged at once: **PASS**, or **RETAKE**
with what to do. A finger is processed in the background as soon as its six steps are
captured or skipped, while the next finger is captured.

## Everywhere

| key | does |
|---|---|
| F1 or ? | this help |
| Ctrl+P | command palette (every action by name) |
| F2 | start screen: operator, devices, lost/restored events |
| F3 | capture screen |
| F4 | processing queue |
| F5 | results |
| F6 | session summary and export |
| Ctrl+Q | quit (an unfinished session can be resumed at the next start) |

## Capture screen

| key | does |
|---|---|
| pedal or Space | capture the current step (a photo step waits for the phone's upload) |
| r | retake the last capture |
| s / S | skip the step / the whole finger, with a reason |
| b / n | go back / forward one step |
| Escape | cancel a capture that waits (photo upload, device reconnecting) |

The phone opens the upload page shown as a link and a QR code on photo steps; a refused
upload is shown with its reason and the station keeps waiting.

## Start, subject, summary

Ctrl+N new session, Ctrl+R resume an unfinished session; on the subject screen type the pseudonym
(never a name), tick the consent (Ctrl+T), choose the fingers (Ctrl+G: all ten), Ctrl+S
starts. On the summary, `e` exports the subject's records, `f` finishes the session, `N` starts the next subject.

## If the station stops

Every acknowledged capture is on disk with its hash. At the next start the station offers to
resume the unfinished session where it stopped, and processes again what had not been stored.
"""


class HelpScreen(ModalScreen[None]):
    """Keys and protocol; Escape, F1 or q closes."""

    BINDINGS = [Binding("escape,f1,q,question_mark", "dismiss_help", "Close help")]
    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > VerticalScroll { width: 90%; height: 90%; border: thick $primary;
                                  background: $surface; padding: 0 1; }
    """

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Markdown(HELP_TEXT, id="help-text")

    def action_dismiss_help(self) -> None:
        self.dismiss(None)
