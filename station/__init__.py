"""The fpstation application: capture protocol, pipeline runner, Textual TUI and CLI."""
