"""A stage that declines (recorded as a result with its reason)."""
from station.pipeline import StageDeclined

NAME = "fake-declines"
REQUIRES = ()


def compute(inputs, upstream, progress):
    raise StageDeclined(f"not registered: only {len(inputs.scans)} scans")


def store(ctx, result):
    raise AssertionError("never stored")
