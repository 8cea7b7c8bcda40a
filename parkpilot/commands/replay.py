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
    p.add_argument("file", help="recording (.mcap), or a CAN log (.asc, .blf, candump .log): decoded, "
                                "checked and run through the EKF headless")
    p.add_argument("--check", action="store_true", help="re-simulate and compare with the ground truth")
    p.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest allowed position difference for --check, m (default 1e-9)")
    p.add_argument("--video", default=None, metavar="OUT.mp4", help="write a video (mp4v)")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--can-profile", default=None, metavar="CAR.toml",
                   help="CAN log: the car profile (DBC, latencies; default: the reference car)")
    p.add_argument("--against", default=None, metavar="REC.mcap",
                   help="CAN log: compare the EKF track with this recording's (default: the .mcap beside it)")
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
    from parkpilot.can_replay import is_can_log
    if is_can_log(args.file):
        return run_can_log(args)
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


def run_can_log(args: argparse.Namespace) -> int:
    """A CAN log: frames -> decoder + integrity checks -> EKF; decode errors, faults with their times,
    timeouts, parkpilot's autonomy states and the EKF track (compared with the recording beside it)."""
    from parkpilot.can_replay import compare_tracks, recorded_track, recording_beside, replay_can_log
    from parkpilot.errors import ConfigError
    if args.check or args.video:
        raise ConfigError("--check and --video take a recording (.mcap), not a CAN log", field="file")
    report = replay_can_log(args.file, profile=args.can_profile)
    against = args.against or recording_beside(args.file)
    if against:
        report.against = dict(compare_tracks(report.track, recorded_track(against)), recording=str(against))
    d = report.to_dict(with_track=args.json)
    if args.json:
        print(json.dumps(_clean({"file": args.file, "can": d})))
        return 0
    init = "never" if d["initialized_at_s"] is None else f"after {d['initialized_at_s']:.2f} s"
    print(f"{args.file}: {d['frames']} frames, {d['ticks']} ticks ({d['tick_source']}), {d['duration_s']:.2f} s; "
          f"{d['decode_errors']} bad frames, {d['error_frames']} error frames, {d['foreign_frames']} foreign; "
          f"EKF initialised {init}, path {d['path_length_m']:.1f} m"
          + (f", end at ({d['end'][0]:.2f}, {d['end'][1]:.2f}, {math.degrees(d['end'][2]):.1f} deg)" if d["end"] else ""))
    if d["autonomy_states"]:
        print("autonomy: " + ", ".join(f"{t:.2f} s {s}" for t, s in d["autonomy_states"]))
    for f in d["faults"]:
        print(f"  {f['t']:9.3f} s  {f['fault']}  {f['detail']}")
    if not d["faults"]:
        print("no faults")
    for e in d["supervisor_events"][:20]:
        print(f"  supervisor {e['t']:9.3f} s  {e['kind']} {e['from']}->{e['to']} ({', '.join(e['reasons'])})")
    if d["against"]:
        a = d["against"]
        print(f"EKF track vs {a['recording']}: {a['matched']}/{a['of']} ticks matched, largest difference "
              f"{a['max_diff_m']:.4f} m")
    return 0
