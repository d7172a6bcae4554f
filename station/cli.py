"""The ``fpstation`` command line: one sub-command per module in :mod:`station.commands`.

Each command module defines ``register(subparsers)`` and sets ``func(args) -> int`` on its parser.
Exit status: 0 success, 1 error (``fpstation CMD: error: ...``), 2 usage error (argparse),
130 interrupted (Ctrl-C), 141 output pipe closed (as coreutils, which SIGPIPE ends).
"""
from __future__ import annotations

import argparse
import os
import re
import sys

EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 128 + 13  # SIGPIPE
#: Set to 1 to get the Python traceback of an unexpected error (a bug) instead of one line.
DEBUG_ENV = "FPSTATION_DEBUG"


#: reST markup of the commands' docstrings, which are also their --help descriptions.
_ROLE = re.compile(r":(?:func|class|mod|meth|data|attr|obj|ref|doc):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str) -> str:
    """``text`` without reST markup: ``x`` and :func:`x` become x."""
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", text))


class PlainHelpParser(argparse.ArgumentParser):
    """An argument parser whose help is plain text (sub-command parsers are of this class too)."""

    def format_help(self) -> str:
        return plain_text(super().format_help())

    def format_usage(self) -> str:
        return plain_text(super().format_usage())


def build_parser() -> argparse.ArgumentParser:
    import importlib
    import pkgutil

    import station.commands
    from core.version import __version__

    parser = PlainHelpParser(
        prog="fpstation",
        description="Enrollment station for 3D and 2D fingerprints.")
    parser.add_argument("--version", action="version", version=f"fpstation {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(station.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"station.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status. Never ends in a traceback (but with
    ``FPSTATION_DEBUG=1`` for an unexpected error)."""
    from core.memory import keep_freed_memory
    keep_freed_memory()  # numpy's large temporaries: reuse freed memory (see core.memory)
    args_list = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in args_list if not a.startswith("-")), None)
    prefix = f"fpstation {command}" if command else "fpstation"
    try:
        parser = build_parser()
        args = parser.parse_args(args_list or ["station"])  # plain `fpstation` starts the station
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USAGE
        prefix = f"fpstation {args.command}"
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except KeyboardInterrupt:
        _say(f"{prefix}: interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _discard_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # noqa: BLE001 - every error becomes one line
        from core.errors import FpstationError
        if isinstance(exc, FpstationError):
            _say(f"{prefix}: error: {exc}")
            return EXIT_ERROR
        if isinstance(exc, OSError):
            _say(f"{prefix}: error: {describe_os_error(exc)}")
            return EXIT_ERROR
        if os.environ.get(DEBUG_ENV) == "1":
            raise
        _say(f"{prefix}: internal error: {type(exc).__name__}: {exc} (this is a bug; run again "
             f"with {DEBUG_ENV}=1 for the traceback and report it)")
        return EXIT_ERROR


def describe_os_error(exc: OSError) -> str:
    """``PATH: reason`` for an operating-system error, naming the file it is about."""
    reason = exc.strerror or str(exc)
    if exc.filename is not None and exc.filename2 is not None:
        return f"{exc.filename} -> {exc.filename2}: {reason}"
    if exc.filename is not None:
        return f"{exc.filename}: {reason}"
    return reason


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):  # stderr closed too: nothing more to say
        pass


def _discard_stdout() -> None:
    """Point stdout at /dev/null so that Python's flush at exit does not complain again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
