"""`parkpilot inspect FILE [--json]`: what a recording holds (duration, frames, rates, gaps, outcome)."""
from __future__ import annotations

import argparse
import json

from parkpilot.recording.inspection import outcome_details, outcome_line


def register(subparsers) -> None:
    p = subparsers.add_parser("inspect", help="summarise a recording (.mcap)",
                              description="Check a recording and summarise it: duration, frames, rate "
                                          "and largest gap per stream, outcome, size.")
    p.add_argument("file", help="recording file (.mcap)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from parkpilot.recording import inspect_file
    info = inspect_file(args.file)
    if args.json:
        print(json.dumps(info, sort_keys=True))
    else:
        print(format_summary(info))
    return 0


def format_summary(info: dict) -> str:
    meta = info["metadata"]
    lines = [f"{info['path']}  ({info['bytes'] / 1e6:.2f} MB, schema {info['schema_version']})",
             f"scene {meta['scene_name'] or '?'} (sha256 {meta['scene_sha256'][:12] or '?'})  "
             f"seed {meta['seed']}  driver {meta['driver'] or '?'}  range {meta['episode_range'] or '?'}",
             f"started {meta['start_time'] or '?'}  ended {meta['end_time'] or '?'}",
             f"duration {info['duration_s']:.2f} s, {info['ticks']} ticks, {info['messages']} messages"]
    outcome = info["outcome"]
    lines.append("outcome: " + outcome_line(outcome, meta.get("target_label") or ""))
    if outcome:
        lines.extend(outcome_details(outcome))
    if info["recovery"]:
        rec = info["recovery"]
        lines.append(f"recovered from {rec.get('source')}: dropped {rec.get('dropped_bytes')} bytes, "
                     f"~{float(rec.get('lost_s_estimate') or 0):.2f} s lost")
    width = max([len(t) for t in info["frames"]] + [5])
    lines.append(f"{'topic':<{width}}  {'frames':>7}  {'rate Hz':>8}  {'max gap s':>9}")
    for topic, n in info["frames"].items():
        rate, gap = info["rates"][topic], info["gaps"][topic]
        lines.append(f"{topic:<{width}}  {n:>7}  {'-' if rate is None else f'{rate:.1f}':>8}  "
                     f"{'-' if gap is None else f'{gap:.3f}':>9}")
    return "\n".join(lines)
