"""The parts an export can write (``fpstation export --format``), in a module of their own so the
command line lists them without loading the exporter (SQLAlchemy, NumPy)."""

PARTS = ("raw", "png", "iso", "ansi", "ply")
