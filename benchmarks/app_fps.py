"""Drive-app speed and recording size.

1. Frame rate: the real `parkpilot drive` loop (headless, SDL dummy video driver, real-time pacing at the
   simulator's fixed 50 Hz control rate, cameras rendered at 10 Hz, recording on) for N frames, with a
   scripted key sequence (throttle, steering both ways, braking; a new episode after a collision).
2. Size: one episode of one simulated minute (driving back and forth along the aisle) recorded in
   lockstep (same recorder, same streams), in MB.

Prints figures; the last line is JSON (also written to benchmarks/results/app_fps.json).

    .venv/bin/python benchmarks/app_fps.py [--frames 900] [--fps-cap 60] [--minutes 1.0]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from parkpilot.app.keyscript import post_key  # noqa: E402
from parkpilot.app.session import DriveOptions, DriveSession  # noqa: E402
from parkpilot.app.window import AppConfig, DriveApp  # noqa: E402

# one cycle of the scripted drive, in frames: (start, length, key)
CYCLE = [(0, 40, "w"), (40, 50, "a"), (100, 50, "d"), (160, 20, "s"), (185, 30, "w"), (215, 40, "d"),
         (260, 40, "a"), (300, 25, "space")]
CYCLE_LEN = 330


class ScriptedDrive:
    """Posts the CYCLE key sequence, repeated; saves and starts over when an episode ends."""

    def __init__(self):
        self.held: set[str] = set()

    def __call__(self, app, frame: int) -> None:
        f = frame % CYCLE_LEN
        want = {k for s, n, k in CYCLE if s <= f < s + n}
        for k in sorted(self.held - want):
            post_key(k, False)
        for k in sorted(want - self.held):
            post_key(k, True)
        self.held = want
        if app.session.state == "ended":
            post_key("n", True)
            post_key("n", False)


def measure_fps(frames: int, fps_cap: int, out: Path, seed: int) -> dict:
    session = DriveSession(DriveOptions(seed=seed, out=str(out)))
    app = DriveApp(session, AppConfig(headless=True, fps_cap=fps_cap))
    frame_ms: list[float] = []
    last = [time.perf_counter(), None, 0]          # wall time, (episode, state), ticks at the last frame
    driving = {"wall": 0.0, "ticks": 0}

    def script(app_, f):
        now = time.perf_counter()
        key = (app_.session.index, app_.session.state)
        if f:
            frame_ms.append((now - last[0]) * 1000.0)
            if last[1] == key and key[1] == "driving" and not app_.paused:   # a frame spent driving
                driving["wall"] += now - last[0]
                driving["ticks"] += app_.total_ticks - last[2]
        last[0], last[1], last[2] = now, key, app_.total_ticks
        ScriptedDrive.__call__(drive, app_, f)

    drive = ScriptedDrive()
    r = app.run(max_frames=frames, script=script)
    frame_ms.sort()
    return {"fps": r["fps"], "loop_hz": r["loop_hz"],
            "loop_hz_driving": driving["ticks"] / driving["wall"] if driving["wall"] else 0.0, "frames": r["frames"], "ticks": r["ticks"],
            "wall_s": r["wall_s"], "frame_ms_p50": frame_ms[len(frame_ms) // 2],
            "frame_ms_p99": frame_ms[int(len(frame_ms) * 0.99)], "episodes_saved": len(r["saved"])}


class ShuttleDrive:
    """Forwards and backwards along the aisle, no steering: a long episode without a collision, with the
    camera views changing all the time (for the size measurement)."""

    PHASES = [(0, 60, "w"), (60, 35, "s"), (97, 1, "g"), (100, 60, "w"), (160, 35, "s"), (197, 1, "g")]
    LENGTH = 200

    def __init__(self):
        self.held: set[str] = set()

    def __call__(self, app, frame: int) -> None:
        f = frame % self.LENGTH
        want = {k for s, n, k in self.PHASES if s <= f < s + n}
        for k in sorted(self.held - want):
            post_key(k, False)
        for k in sorted(want - self.held):
            post_key(k, True)
        self.held = want


def measure_size(minutes: float, out: Path, seed: int) -> dict:
    """One episode of `minutes` simulated minutes, recorded (lockstep: 2 ticks per frame)."""
    session = DriveSession(DriveOptions(seed=seed, out=str(out)))
    app = DriveApp(session, AppConfig(headless=True, lockstep=True, ticks_per_frame=2))
    frames = int(round(minutes * 60.0 / (2 * 0.02))) + 1
    t0 = time.perf_counter()
    r = app.run(max_frames=frames, script=ShuttleDrive())
    wall = time.perf_counter() - t0
    from parkpilot.recording import EpisodeReader
    if len(r["saved"]) != 1:
        raise RuntimeError(f"expected one episode, got {len(r['saved'])} (a collision? try another --size-seed)")
    path = Path(r["saved"][0])
    rd = EpisodeReader(path)
    rec_s = rd.outcome["episode_s"]
    if rd.outcome["outcome"] == "collision":
        raise RuntimeError("the one-minute drive collided; try another --size-seed")
    mb = path.stat().st_size / 1e6
    cams = {t: n for t, n in rd.topics().items() if t.startswith("/camera/")}
    return {"recorded_s": rec_s, "recorded_mb": mb, "mb_per_minute": mb / (rec_s / 60.0),
            "camera_frames": sum(cams.values()), "size_outcome": rd.outcome["outcome"],
            "size_phase_wall_s": wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--fps-cap", type=int, default=60)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=7, help="seed of the frame-rate drive")
    ap.add_argument("--size-seed", type=int, default=12, help="seed of the one-minute episode")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "app_fps.json"))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="parkpilot_app_fps_") as tmp:
        fps = measure_fps(args.frames, args.fps_cap, Path(tmp) / "fps", args.seed)
        print(f"app loop: {fps['fps']:.1f} fps (cap {args.fps_cap}), simulation {fps['loop_hz_driving']:.1f} Hz "
              f"while driving (target 50; {fps['loop_hz']:.1f} Hz over all frames, incl. saves and "
              f"episode changes), frame time p50 {fps['frame_ms_p50']:.1f} ms / p99 {fps['frame_ms_p99']:.1f} ms, "
              f"{fps['frames']} frames in {fps['wall_s']:.1f} s")
        size = measure_size(args.minutes, Path(tmp) / "size", args.size_seed)
        print(f"recording: {size['recorded_mb']:.2f} MB for {size['recorded_s']:.1f} s of driving -> "
              f"{size['mb_per_minute']:.2f} MB per minute ({size['camera_frames']} camera frames, 4 cameras at 10 Hz)")
    result = {"benchmark": "app_fps", **fps, **size, "fps_cap": args.fps_cap, "camera_hz": 10.0,
              "control_hz": 50.0, "machine": platform.processor() or platform.machine(),
              "cpus": os.cpu_count(), "python": platform.python_version(),
              "ok_fps": fps["fps"] >= 30.0, "ok_size": (size["mb_per_minute"] or 0) <= 20.0}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
