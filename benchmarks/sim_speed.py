"""Headless simulation speed: physics + actuators + collision detection, no rendering, no sensors.

    .venv/bin/python benchmarks/sim_speed.py [--episodes 10] [--seconds 60]

Last line: JSON with `realtime_factor` (simulated seconds per wall second; target >= 200).
"""
from __future__ import annotations

import argparse
import math
import time

from _common import ROOT, emit

from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.scene import load_scene
from parkpilot.sim.world import SimConfig, World
from parkpilot.types import Command, Gear


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    scene = load_scene(ROOT / "scenes" / "default.toml")
    sim_s = wall = 0.0
    steps = 0
    for seed in range(args.episodes):
        world = World(scene, sample_episode(scene, seed, EpisodeConfig(distance_class="long")),
                      config=SimConfig(stop_on_collision=False))
        n = int(args.seconds / world.config.dt)
        cmds = [Command(4.0 * math.sin(i * 0.01), 0.15 if (i // 500) % 2 == 0 else 0.0,
                        0.0 if (i // 500) % 2 == 0 else 0.3, Gear.D) for i in range(n)]
        t0 = time.perf_counter()
        for c in cmds:
            world.step(c)
        wall += time.perf_counter() - t0
        sim_s += world.t
        steps += n
    emit("sim_speed", {"realtime_factor": round(sim_s / wall, 1), "step_us": round(wall / steps * 1e6, 2),
                       "sim_seconds": round(sim_s, 1), "wall_seconds": round(wall, 3), "dt": 0.02})


if __name__ == "__main__":
    main()
