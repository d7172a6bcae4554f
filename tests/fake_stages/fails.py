"""A stage that fails (a bug in a stage must not stop the others)."""
NAME = "fake-fails"
REQUIRES = ()


def compute(inputs, upstream, progress):
    raise ValueError("this stage is broken")


def store(ctx, result):
    raise AssertionError("never stored")
