"""Sub-commands of ``fpstation``: each module registers one (see :mod:`station.cli`)."""
