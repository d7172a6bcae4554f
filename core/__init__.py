"""fpstation's numerical core: data types and pure functions over arrays.

Nothing here touches a device, a database or a screen (see DESIGN.md, "Layout").
"""
