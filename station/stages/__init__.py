"""Pipeline stages for the station's runner: per stage a pure ``compute(...)`` and a ``store(...)``.

Each module wraps one core stage (``core/``) and records its result through ``db.importer``.
"""
