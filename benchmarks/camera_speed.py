"""Surround camera rendering speed: all four default-resolution views of the default scene per call.

    .venv/bin/python benchmarks/camera_speed.py [--episodes 3] [--frames 300]

Episodes are sampled at the default occupancy; poses are each episode's start plus a few aisle and gate
poses inside the lot. Also writes a 2x2 mosaic of one episode to benchmarks/results/cameras_example.png.
Last line: JSON with `fps_4_views` (calls of SurroundRenderer.render per second; target >= 100, i.e.
<= 10 ms for all four views).
"""
from __future__ import annotations

import argparse
import math
import platform
import time

import cv2
import numpy as np
from _common import RESULTS, ROOT, emit

from parkpilot.episode import sample_episode
from parkpilot.geometry import Pose2
from parkpilot.scene import load_scene
from parkpilot.sim.cameras import RendererConfig, SurroundRenderer, default_rig, mosaic
from parkpilot.sim.world import World

# Inside the default lot: south/north aisles both ways, east cross aisle, west gate, between rows.
LOT_POSES = [Pose2(20.0, 8.75, 0.0), Pose2(40.0, 8.75, math.pi), Pose2(30.0, 25.25, math.pi),
             Pose2(54.0, 17.0, 0.5 * math.pi), Pose2(4.0, 17.0, -0.5 * math.pi),
             Pose2(25.0, 25.25, 0.3)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--frames", type=int, default=300, help="timed render() calls per episode")
    ap.add_argument("--no-antialias", dest="antialias", action="store_false")
    args = ap.parse_args()
    scene = load_scene(ROOT / "scenes" / "default.toml")
    rig = default_rig()
    config = RendererConfig(antialias=args.antialias)
    times, builds, faces = [], [], []
    for seed in range(args.episodes):
        episode = sample_episode(scene, seed)
        world = World(scene, episode)
        t0 = time.perf_counter()
        renderer = SurroundRenderer(scene, episode, world.obstacles, rig, config)
        builds.append(time.perf_counter() - t0)
        faces.append(renderer.mesh.n_faces)
        poses = [episode.start] + LOT_POSES
        for p in poses:                                   # warm-up: first-call allocations
            renderer.render(p)
        for i in range(args.frames):
            t0 = time.perf_counter()
            renderer.render(poses[i % len(poses)])
            times.append(time.perf_counter() - t0)
        if seed == 0:
            RESULTS.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(RESULTS / "cameras_example.png"), mosaic(renderer.render(episode.start), scale=3))
    t = np.array(times)
    w, h = rig[0].width, rig[0].height
    print(f"{len(t)} calls x 4 views at {w}x{h}: mean {1e3 * t.mean():.2f} ms, "
          f"median {1e3 * np.median(t):.2f} ms, p95 {1e3 * np.percentile(t, 95):.2f} ms, "
          f"max {1e3 * t.max():.2f} ms; per-episode build {1e3 * np.mean(builds):.0f} ms")
    emit("camera_speed", {
        "fps_4_views": round(float(1.0 / t.mean()), 1),
        "ms_per_call_mean": round(float(1e3 * t.mean()), 3),
        "ms_per_call_p95": round(float(1e3 * np.percentile(t, 95)), 3),
        "ms_build_per_episode": round(float(1e3 * np.mean(builds)), 1),
        "faces_per_episode": int(np.mean(faces)),
        "resolution": [w, h],
        "views": len(rig),
        "antialias": bool(args.antialias),
        "calls": int(len(t)),
        "target_fps": 100.0,
        "meets_target": bool(1.0 / t.mean() >= 100.0),
        "machine": f"{platform.machine()} {platform.processor() or platform.system()}, "
                   f"cv2 {cv2.__version__}, cv2 threads {cv2.getNumThreads()}",
    })


if __name__ == "__main__":
    main()
