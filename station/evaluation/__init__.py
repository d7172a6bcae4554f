"""Evaluation stages for ``fpstation eval STAGE``: one module per stage.

A stage module defines ``NAME`` (the stage word), ``HELP`` (one line), optionally
``add_arguments(parser)`` for its own options, and ``run(args, progress) -> dict`` returning the
figures (JSON-ready: numbers, lists, strings). Common options are ``--seed``, ``--n``, ``--kind``.
"""
