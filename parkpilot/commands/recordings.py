"""`parkpilot recordings recover DIR_OR_FILE [--json]`: rebuild valid recordings from the
*.mcap.partial files a crash or kill left behind (inputs are never modified)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from parkpilot.errors import RecordingError


def register(subparsers) -> None:
    p = subparsers.add_parser("recordings", help="manage recordings (recover crashed episodes)")
    sub = p.add_subparsers(dest="recordings_command", metavar="ACTION", required=True)
    r = sub.add_parser("recover", help="rebuild valid .mcap files from *.mcap.partial",
                       description="Recover every *.mcap.partial in a folder (or one given file) into "
                                   "a valid NAME.mcap (NAME.recovered.mcap if that exists). The "
                                   "partial files are left untouched.")
    r.add_argument("path", help="a folder with *.mcap.partial files, or one such file")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=recover_command)


def recover_command(args: argparse.Namespace) -> int:
    from parkpilot.recording import recover
    path = Path(args.path)
    if path.is_dir():
        sources = sorted(path.glob("*.mcap.partial"))
    elif path.exists():
        sources = [path]
    else:
        raise RecordingError("no such file or folder", source=str(path))
    if len(sources) == 1 and not path.is_dir():
        reports, failures = [recover(sources[0])], []     # a single file: its error is the error
    else:
        reports, failures = [], []
        for src in sources:
            try:
                reports.append(recover(src))
            except RecordingError as exc:
                failures.append({"path": str(src), "error": str(exc)})
    if args.json:
        print(json.dumps({"recovered": [r.to_dict() for r in reports], "failed": failures}))
    else:
        if not sources:
            print(f"no *.mcap.partial files in {path}")
        for r in reports:
            last = "-" if r.last_time is None else f"{r.last_time:.2f} s"
            note = " (input was complete)" if r.complete else ""
            print(f"{r.source} -> {r.out_path}: kept {r.kept_ticks} ticks / {r.kept_messages} messages, "
                  f"last t {last}, dropped {r.dropped_bytes} bytes + {r.dropped_messages} messages, "
                  f"~{r.lost_s_estimate:.2f} s lost (plus at most 0.5 s never written){note}")
    for f in failures:
        print(f"parkpilot: error: {f['error']}", file=sys.stderr)
    return 2 if failures else 0
