"""The operator's station: a Textual TUI over the capture controller and the pipeline runner.

``make_app(TuiConfig(...))`` builds it (docs/station.md); ``fpstation`` starts it.
"""
from station.tui.config import TuiConfig

__all__ = ["TuiConfig", "make_app"]


def make_app(config: TuiConfig):
    """The station app for ``config`` (imports Textual only when called)."""
    from station.tui.app import make_app as _make_app
    return _make_app(config)
