"""Expert collection quality and speed: what `parkpilot collect --expert` achieves on both scenes.

    .venv/bin/python benchmarks/collect_quality.py [--episodes 200] [--compact-episodes 100] [--workers 2]
                                                   [--seed 0] [--no-cameras] [--keep DIR]

Runs, as `parkpilot collect --expert --keep-all` would:
  default scene, --range mixed, N episodes    targets: tsr >= 0.99, accept_rate >= 0.90, 0 collisions
  compact scene, --range short, M episodes    targets: tsr >= 0.95, 0 collisions
with cameras rendered at 10 Hz and recorded (unless --no-cameras), into a temporary folder that is
removed afterwards (unless --keep). Speed target: >= 10x real time per worker (simulated seconds per
wall second of one worker, cameras on).

Last line: JSON with the figures; also written to benchmarks/results/collect_quality.json.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, emit

from parkpilot.collection import CollectConfig, collect, summarize


def run(scene: str, episodes: int, rng: str, seed: int, workers: int, cameras: bool, out: Path) -> dict:
    cfg = CollectConfig(scene=str(ROOT / "scenes" / scene), episodes=episodes, range=rng, seed=seed,
                        workers=workers, out=str(out), keep_all=True, cameras=cameras)
    results, wall = collect(cfg)
    s = summarize(results, wall, workers)
    keys = ("episodes", "tsr", "accept_rate", "collisions", "planning_failures", "timeouts", "outcomes",
            "mean_time_s", "mean_still_s", "mean_position_error_m", "mean_heading_error_deg", "max_position_error_m",
            "max_heading_error_deg", "frames", "bytes", "wall_s", "episodes_per_min", "realtime_factor",
            "mean_plan_s", "by_range", "not_accepted")
    return {k: s[k] for k in keys}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200, help="default scene, mixed range")
    ap.add_argument("--compact-episodes", type=int, default=100, help="compact scene, short range")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cameras", action="store_true")
    ap.add_argument("--keep", default=None, help="keep the recordings in this folder")
    args = ap.parse_args()
    cameras = not args.no_cameras
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="collect_quality_"))
    t0 = time.perf_counter()
    try:
        d = run("default.toml", args.episodes, "mixed", args.seed, args.workers, cameras, base / "default")
        c = run("compact.toml", args.compact_episodes, "short", args.seed, args.workers, cameras, base / "compact")
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    sim_d = d["mean_time_s"] * d["episodes"]
    sim_c = c["mean_time_s"] * c["episodes"]
    wall_worker = (sim_d / d["realtime_factor"] if d["realtime_factor"] else 0.0) + \
                  (sim_c / c["realtime_factor"] if c["realtime_factor"] else 0.0)
    rtf = round((sim_d + sim_c) / wall_worker, 2) if wall_worker > 0 else 0.0
    figures = {
        "default_episodes": d["episodes"], "default_tsr": d["tsr"], "default_accept_rate": d["accept_rate"],
        "default_collisions": d["collisions"], "default_planning_failures": d["planning_failures"],
        "compact_episodes": c["episodes"], "compact_tsr": c["tsr"], "compact_accept_rate": c["accept_rate"],
        "compact_collisions": c["collisions"], "compact_planning_failures": c["planning_failures"],
        # Issue 11: the default scene's mean episode time per range (targets <= 25 s short, <= 80 s long)
        # and the time standing still in it.
        "default_short_mean_time_s": d["by_range"].get("short", {}).get("mean_time_s"),
        "default_long_mean_time_s": d["by_range"].get("long", {}).get("mean_time_s"),
        "default_short_mean_still_s": d["by_range"].get("short", {}).get("mean_still_s"),
        "default_long_mean_still_s": d["by_range"].get("long", {}).get("mean_still_s"),
        "compact_mean_still_s": c["mean_still_s"],
        "realtime_factor": rtf, "cameras": cameras, "workers": args.workers, "seed": args.seed,
        "targets": {
            "default_tsr>=0.99": d["tsr"] >= 0.99, "default_accept>=0.90": d["accept_rate"] >= 0.90,
            "default_no_collisions": d["collisions"] == 0, "compact_tsr>=0.95": c["tsr"] >= 0.95,
            "compact_no_collisions": c["collisions"] == 0, "realtime>=10x": rtf >= 10.0,
        },
        "wall_s": round(time.perf_counter() - t0, 1),
        "default": d, "compact": c,
    }
    print(f"default: tsr {d['tsr']:.3f} accept {d['accept_rate']:.3f} collisions {d['collisions']} "
          f"planning failures {d['planning_failures']} ({d['episodes']} episodes)", file=sys.stderr)
    print(f"compact: tsr {c['tsr']:.3f} accept {c['accept_rate']:.3f} collisions {c['collisions']} "
          f"({c['episodes']} episodes); {rtf}x real time per worker", file=sys.stderr)
    emit("collect_quality", figures)


if __name__ == "__main__":
    main()
