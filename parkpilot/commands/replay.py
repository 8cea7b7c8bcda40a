"""`parkpilot replay FILE [--check] [--check-sim] [--video OUT.mp4] [--json]`: re-run the software stack on a
recording (process replay), re-simulate its physics, or play it back."""
from __future__ import annotations

import argparse
import json
import math


def register(sub) -> None:
    p = sub.add_parser("replay", help="re-run the stack on a recording (--check), re-simulate it (--check-sim) "
                                      "or play its streams, headless",
                       description="Without options: run the recorded sensor streams through the EKF and "
                                   "report its path (works for real-car recordings too). --check (process "
                                   "replay): re-run the EKF, the recorded driver and the supervisor on the "
                                   "recorded sensor streams and compare every tick's estimate, commands and "
                                   "supervisor mode with the recording (exit 1 on any difference). "
                                   "--check-sim: re-simulate a simulator recording from its seed and recorded "
                                   "commands and report the largest difference to the recorded ground truth "
                                   "(exit 1 above --tolerance). --video: write an H.264 MP4 of the "
                                   "top-down view with the camera thumbnails.")
    p.add_argument("file", help="recording (.mcap), or a CAN log (.asc, .blf, candump .log): decoded, "
                                "checked and run through the EKF headless")
    p.add_argument("--check", action="store_true",
                   help="process replay: re-run the stack on the recorded sensor streams and compare the "
                        "estimate, every command and the supervisor's mode with the recording, tick by tick")
    p.add_argument("--check-sim", action="store_true",
                   help="re-simulate the physics from the seed and the recorded commands and compare with the "
                        "recorded ground truth")
    p.add_argument("--tolerance", type=float, default=None,
                   help="--check: largest allowed difference of any number (default 0: exact); --check-sim: "
                        "of position (m), heading, speed and the rest (default 1e-9)")
    p.add_argument("--video", default=None, metavar="OUT.mp4",
                   help="write an H.264 MP4 (plays in a browser) of the top-down view with the cameras, the "
                        "supervisor's mode changes, collisions and the outcome; prints the size written")
    p.add_argument("--fps", type=float, default=25.0, help="video frame rate (default 25)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--can-profile", default=None, metavar="CAR.toml",
                   help="CAN log: the car profile (DBC, latencies; default: the reference car)")
    p.add_argument("--against", default=None, metavar="REC.mcap",
                   help="CAN replay: compare the EKF track with this recording's (default: the .mcap beside "
                        "a log; a recording's own)")
    p.add_argument("--can", action="store_true",
                   help="recording of a drive over CAN: replay its raw frames (/can/frames) as a CAN log is, "
                        "instead of its decoded streams")
    p.add_argument("--model", default=None, metavar="CKPT",
                   help="--check of a policy recording: the checkpoint that drove it; CAN replay of a recording "
                        "(--can): the model's planner plans along from the recorded camera frames and the "
                        "replayed EKF state; reports its plans and their latency")
    p.add_argument("--planning-hz", type=float, default=10.0, help="--model on a CAN replay: planning rate "
                                                                    "(default 10 Hz)")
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
    if is_can_log(args.file) or args.can:
        return run_can_log(args)
    if args.model and not args.check:
        from parkpilot.errors import ConfigError
        raise ConfigError("the model re-runs in a process replay (--check of a policy recording) or plans "
                          "on a CAN replay (--can, a recording of a drive over CAN)", field="--model")
    from parkpilot.recording.replay import check_determinism, play

    out: dict = {"file": args.file}
    rc = 0
    if args.video:                 # checked before any work: the folder must take a new file
        from parkpilot.paths import output_file
        output_file(args.video, field="--video", suffixes=(".mp4", ".m4v", ".mov"))
    if args.check:
        from parkpilot.process_replay import replay
        report = replay(args.file, model=args.model, tolerance=args.tolerance or 0.0)
        out["check"] = report.to_dict()
        rc = 0 if report.ok else 1
    if args.check_sim:
        tol = args.tolerance if args.tolerance is not None else 1e-9
        report = check_determinism(args.file, tolerance_m=tol)
        out["check_sim"] = report.to_dict()
        rc = max(rc, 0 if report.ok else 1)
    if not (args.check or args.check_sim):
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
        print(_process_replay_line(args.file, out["check"]))
    if "check_sim" in out:
        c = out["check_sim"]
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
        print(f"wrote {v['video']} ({v['frames']} frames, {v['size'][0]}x{v['size'][1]} H.264, "
              f"{_size(v['bytes'])}, {v['bytes']:,} bytes)")
    return rc


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def _process_replay_line(file: str, c: dict) -> str:
    head = f"{file}: process replay of the {c['driver']} drive, {c['ticks']} ticks"
    topics = ", ".join(f"{t} {n}" for t, n in c["messages"].items())
    if c["ok"]:
        return f"{head}: 0 differences ({topics})"
    d = c["first_difference"]
    where = ", ".join(f"{t} in {n} ticks" for t, n in c["differing"].items())
    return (f"{head}: {c['differences']} differences ({where}); first at tick {d['tick']} (t={d['t']:.2f} s) "
            f"{d['topic']} {d['field']}: recorded {d['recorded']!r}, recomputed {d['recomputed']!r}")


def run_can_log(args: argparse.Namespace) -> int:
    """A CAN log, or a recording's raw frames (--can): frames -> decoder + integrity checks -> EKF ->
    supervisor (-> planner with --model); decode errors, faults with their times, timeouts, parkpilot's
    autonomy states and the EKF track (compared with the recording beside the log, or the recording's own)."""
    from parkpilot.can_replay import (compare_tracks, is_can_log, recorded_track, recording_beside,
                                      replay_can_log, replay_planner)
    from parkpilot.errors import ConfigError
    if args.check or args.check_sim or args.video:
        raise ConfigError("--check, --check-sim and --video replay a recording's decoded streams, not its CAN "
                          "frames",
                          field="--can" if args.can else "file")
    log = is_can_log(args.file)
    planner = replay_planner(args.file, args.model, planning_hz=args.planning_hz) if args.model else None
    report = replay_can_log(args.file, profile=args.can_profile, on_tick=planner,
                            images=planner is not None and planner.needs_images)
    if planner is not None:
        report.planner = planner.to_dict()
    against = args.against or (recording_beside(args.file) if log else args.file)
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
    if d["planner"]:
        pl = d["planner"]
        print(f"planner {pl['checkpoint']}: {pl['plans']} plans, latency p50 {pl['latency_p50_ms']} ms / "
              f"p99 {pl['latency_p99_ms']} ms, {pl['errors']} errors"
              + (f" (last: {pl['last_error']})" if pl["last_error"] else ""))
    return 0
