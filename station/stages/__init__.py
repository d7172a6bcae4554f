"""Pipeline stages the runner (``station.pipeline``) runs: one module per stage, each with
``compute`` (worker process, pure core calls) and ``store`` (main process, through ``db``).

Interface: docs/station.md ("Pipeline stages"). A stage listed in ``STAGE_ORDER`` whose module
is missing here is shown as "not available".
"""
