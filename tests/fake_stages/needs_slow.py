"""A stage that needs the slow one."""
NAME = "fake-needs-slow"
REQUIRES = ("fake_stages.slow",)


def compute(inputs, upstream, progress):
    return upstream["fake_stages.slow"] + 1


def store(ctx, result):
    raise AssertionError("never stored: its input was cancelled")
