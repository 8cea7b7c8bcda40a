"""EKF accuracy on seeded, scripted 60 s drives with default sensor noise.

Each drive starts at a sampled "long" episode start on the default scene (ring road / aisles, no parked
cars), stands still in P for a moment, then follows a seeded open-loop script: cruising with weaving
steering, stops, reversing with steering, K-turns, gear changes at standstill. The script's speed hold
reads the simulator's true speed (it is the test harness, not a driver); the EKF sees only sensors.
Odd-numbered drives get a scheduled 10 s GNSS outage (validity time 30-40 s) on top of the random
dropouts and short outages of the default GNSS model.

Metrics (truth = rear-axle pose):
  pos_rmse_m        horizontal position RMSE over all steps after initialisation, outside the scheduled
                    outages (random dropouts included)
  yaw_rmse_deg      same steps, heading
  gnss_rmse_m       horizontal RMSE of the raw GNSS fixes at their validity time
  outage_pos_err_m  worst horizontal error during a scheduled 10 s outage, up to the first fix after it
  pos_rmse_settled_m  as pos_rmse_m, from 20 s on: the cold start (first fix 0.45 m off, correlated
                    error) dominates the 60 s figure; this one shows the steady state
  nees_in_band      fraction of steps whose NEES on (x, y, yaw) lies in the two-sided 95 % chi-square
                    band for 3 degrees of freedom (a consistent filter scores ~0.95)

    .venv/bin/python benchmarks/ekf_accuracy.py [--drives 20] [--jobs 2]

The last line printed is the JSON written to benchmarks/results/ekf_accuracy.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from parkpilot.episode import EpisodeConfig, sample_episode  # noqa: E402
from parkpilot.estimation import Ekf, EkfConfig  # noqa: E402
from parkpilot.scene import DEFAULT_SCENE, load_scene  # noqa: E402
from parkpilot.sim.sensors import GnssConfig, SensorSuite, SensorSuiteConfig  # noqa: E402
from parkpilot.sim.world import SimConfig, World  # noqa: E402
from parkpilot.types import Command, Gear, VehicleParams  # noqa: E402

DURATION_S = 60.0
OUTAGE = (30.0, 40.0)
SETTLED_S = 20.0          # pos_rmse_settled_m: steps from this time on (after the cold-start transient)
RESULTS = Path(__file__).resolve().parent / "results" / "ekf_accuracy.json"


# --- scripted drives ---------------------------------------------------------------------------------

def make_script(seed: int, params: VehicleParams) -> list[tuple]:
    """Segments (t_end, gear, target_speed >= 0, steer(t) -> steering-wheel angle). A change of gear is
    always preceded by a stop segment, because the car only shifts at standstill."""
    rng = np.random.default_rng([seed, 0x5C21])
    max_sw = params.max_steering_wheel_angle
    segs: list[tuple] = []
    t = float(rng.uniform(1.5, 2.5))
    segs.append((t, Gear.P, 0.0, lambda _t: 0.0))

    def add(dur, gear, speed, steer):
        nonlocal t
        t += dur
        segs.append((t, gear, speed, steer))

    def weave(amp, period, phase):
        return lambda tt: amp * math.sin(2 * math.pi * tt / period + phase)

    while t < DURATION_S:
        kind = rng.choice(["cruise", "cruise", "reverse", "kturn", "stop"], p=[0.3, 0.2, 0.2, 0.15, 0.15])
        if kind == "cruise":
            add(float(rng.uniform(5, 10)), Gear.D, float(rng.uniform(2.0, 5.0)),
                weave(math.radians(float(rng.uniform(40, 200))), float(rng.uniform(3, 8)),
                      float(rng.uniform(0, 2 * math.pi))))
            add(float(rng.uniform(1.0, 2.5)), Gear.D, 0.0, lambda _t: 0.0)
        elif kind == "stop":
            add(float(rng.uniform(1.5, 4.0)), Gear.D, 0.0, lambda _t: 0.0)
        elif kind == "reverse":
            sw = float(rng.uniform(-0.6, 0.6)) * max_sw
            add(float(rng.uniform(3, 6)), Gear.R, float(rng.uniform(0.8, 2.0)), lambda _t, sw=sw: sw)
            add(1.5, Gear.R, 0.0, lambda _t: 0.0)
        else:   # K-turn: forward at full lock, back at opposite lock, forward again
            side = 1.0 if rng.random() < 0.5 else -1.0
            add(3.0, Gear.D, 1.2, lambda _t, s=side: s * max_sw)
            add(1.5, Gear.D, 0.0, lambda _t, s=side: -s * max_sw)
            add(3.0, Gear.R, 1.0, lambda _t, s=side: -s * max_sw)
            add(1.5, Gear.R, 0.0, lambda _t, s=side: s * max_sw)
            add(3.0, Gear.D, 1.2, lambda _t, s=side: s * max_sw)
            add(1.5, Gear.D, 0.0, lambda _t: 0.0)
    return segs


class ScriptDriver:
    def __init__(self, segs):
        self.segs, self.i, self.t0 = segs, 0, 0.0

    def command(self, t: float, v_true: float) -> Command:
        while self.i < len(self.segs) - 1 and t >= self.segs[self.i][0]:
            self.t0 = self.segs[self.i][0]
            self.i += 1
        _, gear, target, steer = self.segs[self.i]
        sw = float(steer(t - self.t0))
        speed = abs(v_true)
        if target <= 0.0:
            return Command(sw, 0.0, 0.6, gear)
        err = target - speed
        throttle = min(max(0.15 * err + 0.05, 0.0), 1.0) if err > 0 else 0.0
        brake = min(max(-0.3 * err, 0.0), 1.0) if err < -0.1 else 0.0
        return Command(sw, throttle, brake, gear)


# --- one drive ---------------------------------------------------------------------------------------

def run_drive(seed: int, outage: bool, gnss_model: tuple = (), ekf_matched: bool = True) -> dict:
    """gnss_model: (field, value) overrides of the GNSS error model (white_sigma, gm_sigma, gm_tau_s);
    with ekf_matched the EKF's model of the receiver gets the same values (a calibrated system)."""
    scene = load_scene(DEFAULT_SCENE)
    ep = sample_episode(scene, seed, EpisodeConfig(occupancy=0.0, distance_class="long"))
    world = World(scene, ep, config=SimConfig(stop_on_collision=False))
    over = dict(gnss_model)
    gnss_cfg = replace(GnssConfig(), outages=(OUTAGE,) if outage else (), **over)
    suite = SensorSuite(world, ep, replace(SensorSuiteConfig(), gnss=gnss_cfg))
    ekf_cfg = EkfConfig()
    if ekf_matched and over:
        ekf_cfg = replace(ekf_cfg, **{"gnss_" + k: v for k, v in over.items()})
    ekf = Ekf(world.params, ekf_cfg)
    driver = ScriptDriver(make_script(seed, world.params))
    n = int(round(DURATION_S / world.config.dt))
    truth = [world.truth()]
    pos_err, yaw_err, nees, in_outage, ts = [], [], [], [], []
    gnss_err = []
    t_ekf = 0.0
    for _ in range(n):
        tr = truth[-1]
        world.step(driver.command(tr.t, tr.v))
        tr = world.truth()
        truth.append(tr)
        b = suite.collect(world)
        for g in b.gnss:
            tg = truth[int(round(g.t / world.config.dt))]
            gnss_err.append(math.hypot(g.x - tg.x, g.y - tg.y))
        t0 = time.perf_counter()
        est = ekf.process(b)
        t_ekf += time.perf_counter() - t0
        if est is None:
            continue
        e = np.array([est.x - tr.x, est.y - tr.y, math.remainder(est.yaw - tr.yaw, 2 * math.pi)])
        P = est.cov[:3, :3]
        ts.append(tr.t)
        pos_err.append(math.hypot(e[0], e[1]))
        yaw_err.append(e[2])
        nees.append(float(e @ np.linalg.solve(P, e)))
        in_outage.append(outage and OUTAGE[0] <= tr.t < OUTAGE[1] + GnssConfig().latency_s + 0.1)
    pos_err, yaw_err, nees, in_outage, ts = map(np.asarray, (pos_err, yaw_err, nees, in_outage, ts))
    return {"seed": seed, "outage": outage, "t": ts, "pos_err": pos_err, "yaw_err": yaw_err, "nees": nees,
            "in_outage": in_outage, "gnss_err": np.asarray(gnss_err), "stats": dict(ekf.stats),
            "ekf_s": t_ekf, "distance_m": float(sum(abs(a.v) for a in truth) * world.config.dt)}


def _run(args):
    return run_drive(*args)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--gnss-white-sigma", type=float, help="sensitivity study: GNSS white error, m")
    ap.add_argument("--gnss-gm-sigma", type=float, help="sensitivity study: GNSS Gauss-Markov error, m")
    ap.add_argument("--gnss-gm-tau", type=float, help="sensitivity study: its correlation time, s")
    ap.add_argument("--ekf-unmatched", action="store_true",
                    help="leave the EKF's GNSS model at its defaults when the sensor's is changed")
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    model = tuple((k, v) for k, v in (("white_sigma", a.gnss_white_sigma), ("gm_sigma", a.gnss_gm_sigma),
                                      ("gm_tau_s", a.gnss_gm_tau)) if v is not None)
    jobs = [(seed, seed % 2 == 1, model, not a.ekf_unmatched) for seed in range(a.drives)]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            runs = list(ex.map(_run, jobs))
    else:
        runs = [_run(j) for j in jobs]
    normal = [(r["pos_err"][~r["in_outage"]], r["yaw_err"][~r["in_outage"]]) for r in runs]
    pos = np.concatenate([p for p, _ in normal])
    settled = np.concatenate([r["pos_err"][~r["in_outage"] & (r["t"] >= SETTLED_S)] for r in runs])
    yaw = np.concatenate([y for _, y in normal])
    nees = np.concatenate([r["nees"] for r in runs])
    lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
    gnss = np.concatenate([r["gnss_err"] for r in runs])
    outage_err = [float(r["pos_err"][r["in_outage"]].max()) for r in runs if r["outage"]]
    per_drive = [{"seed": r["seed"], "outage": r["outage"], "distance_m": round(r["distance_m"], 1),
                  "pos_rmse_m": round(float(np.sqrt(np.mean(p ** 2))), 4),
                  "yaw_rmse_deg": round(math.degrees(float(np.sqrt(np.mean(y ** 2)))), 4),
                  "nees_in_band": round(float(np.mean((r["nees"] >= lo) & (r["nees"] <= hi))), 4),
                  "outage_pos_err_m": round(float(r["pos_err"][r["in_outage"]].max()), 4) if r["outage"] else None,
                  "stats": r["stats"]} for r, (p, y) in zip(runs, normal)]
    stats_total = {k: int(sum(r["stats"][k] for r in runs)) for k in runs[0]["stats"]}
    pos_rmse = float(np.sqrt(np.mean(pos ** 2)))
    gnss_rmse = float(np.sqrt(np.mean(gnss ** 2)))
    steps = sum(len(r["nees"]) for r in runs)
    result = {
        "pos_rmse_m": round(pos_rmse, 4),
        "yaw_rmse_deg": round(math.degrees(float(np.sqrt(np.mean(yaw ** 2)))), 4),
        "gnss_rmse_m": round(gnss_rmse, 4),
        "gnss_over_ekf": round(gnss_rmse / pos_rmse, 2),
        "outage_pos_err_m": round(max(outage_err), 4) if outage_err else None,
        "outage_pos_err_mean_m": round(float(np.mean(outage_err)), 4) if outage_err else None,
        "nees_in_band": round(float(np.mean((nees >= lo) & (nees <= hi))), 4),
        "nees_below_band": round(float(np.mean(nees < lo)), 4),
        "nees_above_band": round(float(np.mean(nees > hi)), 4),
        "nees_mean": round(float(np.mean(nees)), 3),
        "nees_states": "x,y,yaw (3 dof), band [%.3f, %.3f]" % (lo, hi),
        "pos_p95_m": round(float(np.percentile(pos, 95)), 4),
        "pos_rmse_settled_m": round(float(np.sqrt(np.mean(settled ** 2))), 4),
        "settled_after_s": SETTLED_S,
        "drives": a.drives, "duration_s": DURATION_S, "outage_window_s": list(OUTAGE),
        "ekf_us_per_step": round(1e6 * sum(r["ekf_s"] for r in runs) / max(steps, 1), 1),
        "wall_s": round(time.perf_counter() - t_start, 1),
        "stats": stats_total,
        "per_drive": per_drive,
        "gnss_model_override": dict(model), "ekf_matched": not a.ekf_unmatched,
        "config": {"sensors": SensorSuiteConfig().to_dict(), "ekf": EkfConfig().to_dict()},
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2, default=str))
    for d in per_drive:
        print(json.dumps({k: v for k, v in d.items() if k != "stats"}))
    summary = {k: v for k, v in result.items() if k not in ("per_drive", "config")}
    print(json.dumps(summary))
    return result


if __name__ == "__main__":
    main()
