"""`parkpilot` command line. Sub-commands live in parkpilot/commands/*.py, one module each, found
automatically: each module defines `register(subparsers)` that adds its parser and sets `func`.
Project errors become one line on stderr and exit code 2."""
from __future__ import annotations

import argparse
import importlib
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
    except ParkpilotError as exc:
        print(f"parkpilot: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("parkpilot: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)
