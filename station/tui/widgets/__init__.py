"""Display widgets of the station TUI (they render state, they own none)."""
