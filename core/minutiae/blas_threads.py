"""One BLAS thread around the matcher's small matrix products.

The matcher's products (a few hundred rows) run faster on one thread than on several, above
all on a shared machine where the extra threads spin waiting for a core.
"""
from __future__ import annotations

from contextlib import contextmanager

_CONTROLLERS: list | None = None


def _blas_controllers() -> list:
    """threadpoolctl's controllers of the BLAS libraries loaded in this process (found once)."""
    global _CONTROLLERS
    if _CONTROLLERS is None:
        try:
            from threadpoolctl import ThreadpoolController
            _CONTROLLERS = list(ThreadpoolController().select(user_api="blas").lib_controllers)
        except Exception:                     # no threadpoolctl, or a BLAS it cannot drive
            _CONTROLLERS = []
    return _CONTROLLERS


@contextmanager
def single_threaded_blas():
    """Run the block with every loaded BLAS on one thread, then restore the previous counts.

    Setting and restoring costs about 2 microseconds. Other threads of the process that call
    BLAS meanwhile also run on one thread.
    """
    saved = [(c, c.get_num_threads()) for c in _blas_controllers()]
    for c, n in saved:
        if n != 1:
            c.set_num_threads(1)
    try:
        yield
    finally:
        for c, n in saved:
            if n != 1:
                c.set_num_threads(n)
