"""``fpstation eval STAGE``: run a pipeline stage on phantoms (or real data) and print its figures."""
from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
import time

import station.evaluation
from core.finger import FingerKind

HELP = "measure a pipeline stage and print its figures"


def _stages() -> dict:
    stages = {}
    for info in pkgutil.iter_modules(station.evaluation.__path__):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"station.evaluation.{info.name}")
        stages[module.NAME] = module
    return dict(sorted(stages.items()))


def register(sub) -> None:
    # The stages' parsers are built when ``eval`` runs (stage_parser): building them imports
    # every evaluation module, and with them OpenCV, SciPy and the matchers, which every other
    # command (even ``fpstation --version``) would otherwise load first.
    parser = sub.add_parser("eval", help=HELP, description=__doc__, add_help=False,
                            usage="fpstation eval [-h] STAGE ...")
    parser.add_argument("-h", "--help", action=_StageHelp, nargs=0,
                        help="show the stages and exit")
    parser.add_argument("arguments", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    parser.set_defaults(func=_dispatch)


class _StageHelp(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        stage_parser().print_help()
        parser.exit()


def stage_parser() -> argparse.ArgumentParser:
    """The parser of ``fpstation eval``'s arguments: one sub-command per evaluation module."""
    from station.cli import PlainHelpParser

    parser = PlainHelpParser(prog="fpstation eval", description=__doc__)
    stage_sub = parser.add_subparsers(dest="stage", metavar="STAGE", required=True)
    for name, module in _stages().items():
        p = stage_sub.add_parser(name, help=module.HELP, description=module.HELP)
        if getattr(module, "PHANTOMS", True):  # stages on real data do not take phantom options
            p.add_argument("--seed", type=int, default=1, help="first phantom seed (default 1)")
            p.add_argument("--n", type=int, default=1,
                           help="number of phantoms: seeds S, S+1, ... (default 1)")
            p.add_argument("--kind", default=None, choices=[k.value for k in FingerKind],
                           help="finger kind; default: cycle through kinds")
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        if hasattr(module, "add_arguments"):
            module.add_arguments(p)
        p.set_defaults(stage_module=module)
    return parser


def _dispatch(args: argparse.Namespace) -> int:
    return _run(stage_parser().parse_args(args.arguments))


def _progress(quiet: bool):
    def report(msg: str) -> None:
        print(f"[eval] {msg}", file=sys.stderr, flush=True)
    return report


def _format_value(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list) and len(value) > 12:
        return "[" + ", ".join(_format_value(v) for v in value[:12]) + f", ... ({len(value)} values)]"
    if isinstance(value, list):
        return "[" + ", ".join(_format_value(v) for v in value) + "]"
    return str(value)


def _run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    figures = args.stage_module.run(args, _progress(args.json))
    figures.setdefault("seconds", time.perf_counter() - start)
    if args.json:
        json.dump(figures, sys.stdout, default=float)
        sys.stdout.write("\n")
    else:
        rows = list(_flatten(figures))
        width = max(len(k) for k, _ in rows)
        for key, value in rows:
            print(f"{key:<{width}}  {_format_value(value)}")
    return 0


def _flatten(figures: dict, prefix: str = ""):
    """(key, value) rows of the figures, nested dicts as ``outer.inner`` keys."""
    for key, value in figures.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            yield from _flatten(value, name + ".")
        else:
            yield name, value
