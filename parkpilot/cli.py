"""`parkpilot` command line. Sub-commands live in parkpilot/commands/*.py, one module each, found
automatically: each module defines `register(subparsers)` that adds its parser and sets `func`.
Project errors become one line on stderr and exit code 2."""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from parkpilot import __version__
from parkpilot.errors import ParkpilotError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="parkpilot", description="Learn to park a car end to end.")
    parser.add_argument("--version", action="version", version=f"parkpilot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    import parkpilot.commands as commands
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"parkpilot.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
        sys.stdout.flush()            # inside the try: a reader that went away shows here at the latest
    except BrokenPipeError:
        return _reader_gone()
    except ParkpilotError as exc:
        print(f"parkpilot: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("parkpilot: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


def _reader_gone() -> int:
    """stdout's reader closed the pipe (`parkpilot ... --json | head`): end quietly, as a command killed by
    SIGPIPE does (status 141), with no traceback, neither now nor from the interpreter's last flush."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):     # no real stdout (a test's capture): nothing left to flush
        pass
    return 141
