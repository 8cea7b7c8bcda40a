"""Thin entry point: `python main.py ...` is the same as the `parkpilot` console script."""
from parkpilot.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
