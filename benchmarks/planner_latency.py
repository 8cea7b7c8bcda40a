"""Planning-step latency of the ParkingTransformer: one Planner.plan() call with four cameras at the
recorded resolution (160 x 120), batch 1, the streaming memory, the language model's forward pass
included and no text generation; weights are freshly initialised (latency does not depend on them).

    .venv/bin/python benchmarks/planner_latency.py [--frames 1000] [--paper-frames 40]

Figures: `p50_ms`, `p99_ms` over all steps after a short warm-up, and `ratio_1000_vs_10` (median step time
over the last 50 frames divided by that over frames 10-60: the fixed-window memory keeps it ~1). The paper
config (ResNet-50, width 896, a Qwen2 of Qwen2.5-0.5B's shape) is timed over --paper-frames steps beside
it (its ratio over those). Last line: JSON (also benchmarks/results/planner_latency.json).
"""
from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np
import torch
from _common import ROOT, emit

from parkpilot.learning.data import describe
from parkpilot.learning.model.language import train_tokenizer
from parkpilot.learning.model.parking_transformer import ParkingTransformer
from parkpilot.learning.planner import Planner
from parkpilot.learning.run_config import load_run_config
from parkpilot.sim.camera_rig import default_rig
from parkpilot.types import CameraFrame, EgoState, Gear, SensorBundle, Slot, VehicleParams


def time_planner(config_path, frames: int, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    run = load_run_config(config_path)
    tok = train_tokenizer([describe.PROMPT] + describe.example_answers(), run.train.tokenizer_vocab) \
        if run.model.use_language else None
    planner = Planner(ParkingTransformer(run.model, tok), run)
    cams = default_rig()
    planner.reset(cams, VehicleParams())
    rng = np.random.default_rng(seed)
    images = {c.name: rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8) for c in cams}
    goal = Slot(0, "A", 0, 20.0, 5.0, math.pi / 2, 2.5, 5.0)
    times = []
    for i in range(frames):
        t = 0.1 * i
        ego = EgoState(t=t, x=0.5 * t, y=0.0, yaw=0.01 * i, v=1.5, gear=Gear.D)
        bundle = SensorBundle(t=t, cameras={n: CameraFrame(t, n, im) for n, im in images.items()})
        t0 = time.perf_counter()
        planner.plan(ego, bundle, goal)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    steady = ms[min(5, len(ms) - 1):]
    # medians over 50-frame windows just after frame 10 and at the end: single steps are noisy
    w = max(1, min(50, (frames - 10) // 2))
    early = float(np.median(ms[10:10 + w])) if frames > 20 else None
    late = float(np.median(ms[-w:]))
    params = sum(p.numel() for p in planner.model.parameters())
    return {"p50_ms": float(np.percentile(steady, 50)), "p99_ms": float(np.percentile(steady, 99)),
            "ratio": None if early is None else late / early, "frames": frames, "params": int(params)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "configs" / "cpu.toml"))
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--paper-frames", type=int, default=40, help="0 skips the paper config")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cpu = time_planner(args.config, args.frames)
    print(f"cpu config: p50 {cpu['p50_ms']:.1f} ms, p99 {cpu['p99_ms']:.1f} ms, step time after "
          f"{args.frames} frames / after 10: {cpu['ratio']:.3f} ({cpu['params'] / 1e6:.2f} M parameters)")
    figures = {"p50_ms": cpu["p50_ms"], "p99_ms": cpu["p99_ms"], f"ratio_{args.frames}_vs_10": cpu["ratio"],
               "frames": args.frames, "params": cpu["params"], "threads": args.threads,
               "machine": platform.processor() or platform.machine(), "torch": torch.__version__}
    if args.paper_frames:
        paper = time_planner(ROOT / "configs" / "paper.toml", args.paper_frames)
        ratio = "n/a" if paper["ratio"] is None else f"{paper['ratio']:.3f}"
        print(f"paper config: p50 {paper['p50_ms']:.0f} ms, p99 {paper['p99_ms']:.0f} ms, ratio {ratio} over "
              f"{args.paper_frames} frames ({paper['params'] / 1e6:.0f} M parameters)")
        figures.update({"paper_p50_ms": paper["p50_ms"], "paper_p99_ms": paper["p99_ms"],
                        "paper_ratio_last_vs_10": paper["ratio"], "paper_frames": args.paper_frames,
                        "paper_params": paper["params"]})
    emit("planner_latency", figures)


if __name__ == "__main__":
    main()
