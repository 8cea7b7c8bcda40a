"""Closed-loop tick times of the autonomous drive: the simulated car (cameras on), the EKF, the keyboard
and the PolicyDriver (the ParkingTransformer at 10 Hz, the MPC every tick), the safety supervisor, in
the DriveLoop at 50 Hz, engaged after its checks pass, in both planner modes:

- lockstep (headless, what `parkpilot eval` runs): the planner inline, its measured latency modelled;
- threaded (the window app): the planner in a background thread, the loop paced to real time (each tick
  sleeps to its 20 ms slot); a tick "waited" when its hand-off to the planner took over 2 ms.

    .venv/bin/python benchmarks/control_loop.py [--model CKPT | --config configs/cpu.toml] [--seconds 20]

Without --model the weights of --config are freshly initialised (latency does not depend on them).
Figures per mode: planner p50/p99 (ms, wall time of one plan), MPC p50/p99 (ms per tick), supervisor
p99 (ms), tick p50/p99 (ms, the whole loop.step), ticks that waited on the planner (threaded: must be 0),
ticks that overran 20 ms. Last line: JSON (also benchmarks/results/control_loop.json).
"""
from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from _common import ROOT, emit

from parkpilot.drivers.keyboard import KeyboardDriver
from parkpilot.drivers.policy import PolicyConfig, PolicyDriver, load_planner
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.estimation import Ekf
from parkpilot.loop import DriveLoop
from parkpilot.safety.supervisor import Supervisor
from parkpilot.scene import load_scene
from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
from parkpilot.types import VehicleParams

PERIOD = 0.02


def make_planner(args):
    if args.model:
        return load_planner(args.model)
    import torch

    from parkpilot.learning.data import describe
    from parkpilot.learning.model.language import train_tokenizer
    from parkpilot.learning.model.parking_transformer import ParkingTransformer
    from parkpilot.learning.planner import Planner
    from parkpilot.learning.run_config import load_run_config
    torch.manual_seed(0)
    run = load_run_config(args.config)
    tok = train_tokenizer([describe.PROMPT] + describe.example_answers(), run.train.tokenizer_vocab) \
        if run.model.use_language else None
    return Planner(ParkingTransformer(run.model, tok), run)


def pct(values, q):
    return round(float(np.percentile(values, q)), 3) if len(values) else None


def run_mode(planner, threaded: bool, seconds: float, seed: int) -> dict:
    scene = load_scene(ROOT / "scenes" / "default.toml")
    p = VehicleParams()
    ep = sample_episode(scene, seed, EpisodeConfig(distance_class="short"), p)
    veh = SimVehicle(scene, ep, p, SimVehicleConfig(render_cameras=True))
    cfg = PolicyConfig(threaded=threaded, mpc_time_budget_ms=15.0 if threaded else float("inf"))
    pol = PolicyDriver(planner, ep.target, veh.cameras, p, cfg)
    loop = DriveLoop(veh, Ekf(p), KeyboardDriver(p), pol, supervisor=Supervisor(params=p), auto_engage=True)
    tick_ms, sup_ms, overruns, engaged = [], [], 0, 0
    n = int(seconds / PERIOD)
    t_start = time.perf_counter()
    try:
        for k in range(n):
            t0 = time.perf_counter()
            tick = loop.step()
            dt = time.perf_counter() - t0
            tick_ms.append(dt * 1e3)
            sup_ms.append(tick.timings_ms.get("supervisor", 0.0))
            overruns += dt > PERIOD
            engaged += tick.mode == "engaged"
            if threaded:                         # real time: wait for this tick's 20 ms slot to end
                slack = t_start + (k + 1) * PERIOD - time.perf_counter()
                if slack > 0:
                    time.sleep(slack)
    finally:
        pol.close()
    s = pol.summary()
    return {"planner_p50_ms": s["planner_p50_ms"], "planner_p99_ms": s["planner_p99_ms"],
            "mpc_p50_ms": s["mpc_p50_ms"], "mpc_p99_ms": s["mpc_p99_ms"],
            "supervisor_p99_ms": pct(sup_ms, 99), "tick_p50_ms": pct(tick_ms, 50), "tick_p99_ms": pct(tick_ms, 99),
            "ticks": n, "ticks_waited": s["ticks_waited"], "ticks_over_20ms": int(overruns), "plans": s["plans"],
            "engaged_s": round(engaged * PERIOD, 2), "handoff_p99_ms": pct(pol.stats.handoff_ms, 99)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="checkpoint folder (default: fresh weights of --config)")
    ap.add_argument("--config", default=str(ROOT / "configs" / "cpu.toml"))
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per mode")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--warmup-seconds", type=float, default=2.0,
                    help="an untimed lockstep run first (the first plans pay torch's one-time set-up)")
    args = ap.parse_args()
    planner = make_planner(args)
    if args.warmup_seconds > 0:
        run_mode(planner, False, args.warmup_seconds, args.seed)
    figures = {"model": args.model or f"fresh {args.config}", "seconds": args.seconds,
               "machine": platform.processor() or platform.machine()}
    for mode, threaded in (("lockstep", False), ("threaded", True)):
        r = run_mode(planner, threaded, args.seconds, args.seed)
        print(f"{mode:9s}: planner p50/p99 {r['planner_p50_ms']}/{r['planner_p99_ms']} ms, MPC p50/p99 "
              f"{r['mpc_p50_ms']}/{r['mpc_p99_ms']} ms, supervisor p99 {r['supervisor_p99_ms']} ms, tick p50/p99 "
              f"{r['tick_p50_ms']}/{r['tick_p99_ms']} ms, ticks waited {r['ticks_waited']}/{r['ticks']}, "
              f"over 20 ms {r['ticks_over_20ms']}, {r['plans']} plans, engaged {r['engaged_s']} s")
        figures[mode] = r
    figures["threaded_ticks_waited"] = figures["threaded"]["ticks_waited"]
    emit("control_loop", figures)


if __name__ == "__main__":
    main()
