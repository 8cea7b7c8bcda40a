"""`parkpilot replay FILE [--check] [--video OUT.mp4] [--json]`: re-simulate or play back a recording."""
from __future__ import annotations

import argparse
import json
import math


def register(sub) -> None:
    p = sub.add_parser("replay", help="re-simulate a recording (--check) or play its streams, headless",
                       description="Without options: run the recorded sensor streams through the EKF and "
                                   "report its path (works for real-car recordings too). --check: "
                                   "re-simulate a simulator recording from its seed and recorded commands "
                                   "and report the largest pose difference to the recorded ground truth "
                                   "(exit 1 above --tolerance). --video: write an MP4 of the top-down "
                                   "view with the camera thumbnails.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--check", action="store_true", help="re-simulate and compare with the ground truth")
    p.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest allowed position difference for --check, m (default 1e-9)")
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="write a video (mp4v)")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def run(args: argparse.Namespace) -> int:
    from parkpilot.recording.replay import check_determinism, play

    out: dict = {"file": args.file}
    rc = 0
    if args.video:                 # checked before any work: the folder must take a new file
        from parkpilot.paths import output_file
        output_file(args.video, field="--video", suffixes=(".mp4", ".m4v", ".mov"))
    if args.check:
        report = check_determinism(args.file, tolerance_m=args.tolerance)
        out["check"] = report.to_dict()
        rc = 0 if report.ok else 1
    else:
        report = play(args.file)
        d = report.to_dict()
        d["estimated_path_points"] = len(d["estimated_path"])
        if not args.json:
            d.pop("estimated_path")
        out["play"] = d
    if args.video:
        from parkpilot.app.video import write_video
        out["video"] = write_video(args.file, args.video, fps=args.fps)
    if args.json:
        print(json.dumps(_clean(out)))
        return rc
    if "check" in out:
        c = out["check"]
        verdict = "OK (deterministic)" if c["ok"] else "MISMATCH"
        print(f"{args.file}: {verdict} - {c['compared']}/{c['ticks']} ticks compared, largest pose difference "
              f"{c['max_position_diff_m']:.3g} m / {c['max_yaw_diff_rad']:.3g} rad, speed {c['max_speed_diff_mps']:.3g} m/s"
              + (f", other fields {c['max_other_diff']:.3g}" if c["max_other_diff"] else "")
              + (f", times differ in {c['time_diffs']} ticks" if c["time_diffs"] else "")
              + (f"; {c['uncompared_ticks']} ticks have no ground truth to compare (first: tick "
                 f"{c['first_uncompared_tick']})" if c["uncompared_ticks"] else "")
              + (f", first difference at tick {c['first_diff_tick']}" if c["first_diff_tick"] is not None else "")
              + (f"; sensor samples differ in {c['sensor_mismatches']} ticks" if c["sensor_mismatches"] else ""))
    if "play" in out:
        p = out["play"]
        init = "never" if p["initialized_at_s"] is None else f"after {p['initialized_at_s']:.2f} s"
        print(f"{args.file}: {p['ticks']} ticks, {p['duration_s']:.2f} s; estimator initialised {init}; "
              f"estimated path {p['path_length_m']:.1f} m"
              + (f", end at ({p['end'][0]:.2f}, {p['end'][1]:.2f}, {math.degrees(p['end'][2]):.1f} deg)"
                 if p["end"] else "")
              + (f"; vs ground truth max {p['max_diff_to_truth_m']:.2f} m" if p["max_diff_to_truth_m"] is not None else ""))
    if "video" in out:
        v = out["video"]
        print(f"wrote {v['video']} ({v['frames']} frames, {v['size'][0]}x{v['size'][1]}, {v['bytes'] / 1e6:.1f} MB)")
    return rc
