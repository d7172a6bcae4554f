"""Evaluation stages for ``fpstation eval STAGE``: one module per stage.

A stage module defines ``NAME`` (the stage word), ``HELP`` (one line), optionally
``add_arguments(parser)`` for its own options, and ``run(args, progress) -> dict`` returning the
figures (JSON-ready: numbers, lists, strings). Stages on phantoms get the common options
``--seed``, ``--n``, ``--kind``; a stage on real data sets ``PHANTOMS = False`` and gets none.
"""

from collections.abc import Iterator

from core.finger import FingerKind

#: Finger kinds used in turn when ``--kind`` is not given.
KIND_CYCLE = (FingerKind.INDEX, FingerKind.MIDDLE, FingerKind.RING, FingerKind.LITTLE,
              FingerKind.THUMB)


def phantom_cases(args, progress) -> Iterator[tuple[int, FingerKind]]:
    """The (seed, kind) of each phantom of a run: seeds S .. S+N-1, kinds from ``--kind`` or
    :data:`KIND_CYCLE`; reports each one through ``progress``."""
    for k in range(args.n):
        seed = args.seed + k
        kind = FingerKind(args.kind) if args.kind else KIND_CYCLE[k % len(KIND_CYCLE)]
        progress(f"phantom {k + 1}/{args.n}: seed {seed}, {kind.value}")
        yield seed, kind
