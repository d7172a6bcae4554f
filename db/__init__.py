"""fpstation's db package (see DESIGN.md, "Layout")."""
