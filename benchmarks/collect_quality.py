"""Expert collection quality and speed (issue 11): what `parkpilot collect --expert --keep-all` achieves on
each scene.

    .venv/bin/python benchmarks/collect_quality.py [--episodes 200] [--scenes default,compact,mixed,garage]
                                                   [--workers 2] [--seed 0] [--no-cameras] [--keep DIR]

Runs, as `parkpilot collect --expert --episodes N --seed S --workers W --keep-all` would, with cameras
rendered at 10 Hz and recorded (unless --no-cameras), into a temporary folder removed afterwards (unless
--keep):
    default   scenes/default.toml, --range mixed
    compact   scenes/compact.toml, --range mixed
    mixed     scenes/mixed.toml,   --range short
    garage    scenes/garage.toml,  --range short
Targets, per scene: TSR >= 99.5 %, 0 collisions, 0 planning failures; on the default scene also
acceptance (0.3 m / 1 deg) >= 95 % and mean episode time <= 25 s short range, <= 80 s long range. Speed:
>= 10x real time per worker (simulated seconds per wall second of one worker, cameras on), over all
scenes. Each scene reports its mean time standing still per episode.

Last line: JSON with the figures; also written to benchmarks/results/collect_quality.json.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, emit, machine_probe

from parkpilot.collection import CollectConfig, collect, summarize

SCENES = {"default": ("default.toml", "mixed"), "compact": ("compact.toml", "mixed"),
          "mixed": ("mixed.toml", "short"), "garage": ("garage.toml", "short")}
KEYS = ("episodes", "tsr", "accept_rate", "collisions", "planning_failures", "timeouts", "outcomes", "mean_time_s",
        "mean_still_s", "mean_position_error_m", "mean_heading_error_deg", "max_position_error_m",
        "max_heading_error_deg", "frames", "bytes", "wall_s", "episodes_per_min", "realtime_factor", "mean_plan_s",
        "by_range", "not_accepted", "rejections")


def run(name: str, episodes: int, seed: int, workers: int, cameras: bool, out: Path) -> dict:
    scene, rng = SCENES[name]
    cfg = CollectConfig(scene=str(ROOT / "scenes" / scene), episodes=episodes, range=rng, seed=seed,
                        workers=workers, out=str(out), keep_all=True, cameras=cameras)
    results, wall = collect(cfg)
    s = summarize(results, wall, workers)
    figs = {k: s.get(k) for k in KEYS}
    figs.update(range=rng, targets={"tsr>=0.995": s["tsr"] >= 0.995, "no_collisions": s["collisions"] == 0,
                                    "no_planning_failures": s["planning_failures"] == 0})
    if name == "default":
        short, long_ = (s["by_range"].get(r, {}).get("mean_time_s") for r in ("short", "long"))
        figs["targets"].update({"accept>=0.95": s["accept_rate"] >= 0.95,
                                "short_mean_time<=25s": short is not None and short <= 25.0,
                                "long_mean_time<=80s": long_ is not None and long_ <= 80.0})
    return figs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=200, help="per scene")
    ap.add_argument("--scenes", default=",".join(SCENES), help=f"comma-separated, of {', '.join(SCENES)}")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cameras", action="store_true")
    ap.add_argument("--keep", default=None, help="keep the recordings in this folder")
    args = ap.parse_args()
    names = [n for n in args.scenes.split(",") if n]
    unknown = [n for n in names if n not in SCENES]
    if unknown or not names:
        sys.exit(f"collect_quality: --scenes: expected names among {', '.join(SCENES)}, got {args.scenes!r}")
    cameras = not args.no_cameras
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="collect_quality_"))
    probe = [machine_probe()]
    t0 = time.perf_counter()
    per_scene = {}
    try:
        for name in names:
            per_scene[name] = run(name, args.episodes, args.seed, args.workers, cameras, base / name)
            f = per_scene[name]
            print(f"{name} ({f['range']}): tsr {f['tsr']:.3f} accept {f['accept_rate']:.3f} collisions "
                  f"{f['collisions']} planning failures {f['planning_failures']} mean {f['mean_time_s']:.1f} s "
                  f"(still {f['mean_still_s']:.1f} s), {f['realtime_factor']}x ({f['episodes']} episodes)",
                  file=sys.stderr)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    probe.append(machine_probe())
    # real time per worker over all scenes: simulated seconds over the wall seconds one worker spent
    sim = sum(f["mean_time_s"] * f["episodes"] for f in per_scene.values())
    wall_worker = sum(f["mean_time_s"] * f["episodes"] / f["realtime_factor"]
                      for f in per_scene.values() if f["realtime_factor"])
    rtf = round(sim / wall_worker, 2) if wall_worker > 0 else 0.0
    default = per_scene.get("default", {})
    figures = {
        **{f"{n}_{k}": f[k] for n, f in per_scene.items()
           for k in ("episodes", "tsr", "accept_rate", "collisions", "planning_failures", "mean_time_s",
                     "mean_still_s")},
        "default_short_mean_time_s": default.get("by_range", {}).get("short", {}).get("mean_time_s"),
        "default_long_mean_time_s": default.get("by_range", {}).get("long", {}).get("mean_time_s"),
        "default_short_mean_still_s": default.get("by_range", {}).get("short", {}).get("mean_still_s"),
        "default_long_mean_still_s": default.get("by_range", {}).get("long", {}).get("mean_still_s"),
        "realtime_factor": rtf, "cameras": cameras, "workers": args.workers, "seed": args.seed,
        "targets": {**{f"{n}_{k}": v for n, f in per_scene.items() for k, v in f["targets"].items()},
                    "realtime>=10x": rtf >= 10.0},
        "wall_s": round(time.perf_counter() - t0, 1),
        "machine_probe_s": probe,        # before and after the run: how fast the machine was (_common.py)
        **per_scene,
    }
    print(f"{rtf}x real time per worker over {', '.join(names)} (machine probe {probe[0]} s before, "
          f"{probe[1]} s after)", file=sys.stderr)
    emit("collect_quality", figures)


if __name__ == "__main__":
    main()
