"""fpstation's drivers package (see DESIGN.md, "Layout")."""
