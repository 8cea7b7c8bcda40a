"""MPC speed and tracking quality in closed loop with the simulator's vehicle dynamics.

    .venv/bin/python benchmarks/mpc_speed.py [--plot DIR] [--control-every N]

Three reference paths, each a planner-style world path with signed speeds, tracked by PathTracker from
standstill in P until it reports done:
  s_curve       forward S-curve (smooth curvature up to 1/6 m^-1), 2.5 m/s
  three_point   U-turn in an aisle as a three-point turn (R = 5 m arcs, two cusps), 1.2 m/s
  reverse_slot  forward past a 2.5 m x 5 m slot, cusp, reverse 90 deg (R = 5 m) into it, 1.5 / 1.0 m/s
                (reports whether the car's footprint ends inside the slot)
Dynamics step 20 ms; the controller runs every step (50 Hz; --control-every 5 gives 10 Hz), horizon
30 x 0.1 s. The controller is fed an EgoState built from the true state (no estimator in the loop).

Last line: JSON with p50_ms / p99_ms (wall-clock solve times over all solves; p99_cpu_ms is the solving
thread's CPU time, which leaves out time the OS gave to other processes; tick_p99_ms is the whole
controller step: reference, solve, pedal map), mean_cte_m (mean |cross-track error|
of the rear axle to the segment being tracked, over ticks with the car moving), final_err_m (worst over
the paths of the final rear-axle distance to the path's end). Targets: p99 <= 10 ms, mean cte <= 0.10 m,
final error <= 0.10 m.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _common import emit

from parkpilot.control import MpcConfig, PathTracker, TrackerConfig
from parkpilot.geometry import Pose2, footprint, point_in_polygon, rect_corners
from parkpilot.sim.dynamics import STANDSTILL_SPEED, VehicleDynamics, VehicleState
from parkpilot.types import EgoState, Gear, VehicleParams

SIM_DT = 0.02


def integrate(start: tuple[float, float, float], pieces: list[tuple[int, object, float, float]],
              ds: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Path of the rear axle for pieces (direction, curvature or curvature(s) callable, length, speed).
    Curvature is the car's steering curvature tan(delta)/L; speeds are zero at cusps and at the end."""
    x, y, yaw = start
    pts, spd = [(x, y)], [0.0]
    for i, (d, kappa, length, v) in enumerate(pieces):
        n = max(int(round(length / ds)), 1)
        h = length / n
        for j in range(n):
            s_mid = (j + 0.5) * h
            c = kappa(s_mid) if callable(kappa) else kappa
            yaw_mid = yaw + 0.5 * d * c * h
            x += d * h * math.cos(yaw_mid)
            y += d * h * math.sin(yaw_mid)
            yaw += d * c * h
            pts.append((x, y))
            spd.append(d * v)
        nxt = pieces[i + 1][0] if i + 1 < len(pieces) else 0
        if nxt != d:
            spd[-1] = 0.0                     # stop at a cusp / the end
    return np.array(pts), np.array(spd)


def scenarios() -> dict[str, tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    out = {}
    ls, kmax = 24.0, 1.0 / 6.0
    out["s_curve"] = integrate((0.0, 0.0, 0.0), [
        (1, 0.0, 3.0, 2.5),
        (1, lambda s: kmax * math.sin(2 * math.pi * s / ls), ls, 2.5),
        (1, 0.0, 3.0, 2.5)])
    r = 5.0
    out["three_point"] = integrate((0.0, 0.0, 0.0), [
        (1, 0.0, 1.5, 1.2),
        (1, 1 / r, r * math.radians(80), 1.2),
        (-1, -1 / r, r * math.radians(60), 1.0),
        (1, 1 / r, r * math.radians(40), 1.2),
        (1, 0.0, 2.0, 1.2)])
    out["reverse_slot"] = integrate((0.0, 0.0, 0.0), [
        (1, 0.0, 8.0, 1.5),
        (-1, -1 / r, r * math.pi / 2, 1.0),
        (-1, 0.0, 2.5, 1.0)])
    return {k: (xy, v, (xy[0, 0], xy[0, 1], 0.0)) for k, (xy, v) in out.items()}


def slot_for(xy: np.ndarray, p: VehicleParams) -> np.ndarray:
    """The 2.5 m x 5 m slot of reverse_slot: centred on the car's centre at the end of the path
    (heading +90°, nose out to the aisle)."""
    end = Pose2(xy[-1, 0], xy[-1, 1], math.pi / 2)
    c = end.compose(Pose2(p.center_offset, 0.0, 0.0))
    return rect_corners(c.x, c.y, c.yaw, 5.0, 2.5)


def ego_from(s: VehicleState, t: float, p: VehicleParams) -> EgoState:
    return EgoState(t=t, x=s.x, y=s.y, yaw=s.yaw, v=s.v, yaw_rate=s.v * math.tan(s.wheel_angle) / p.wheelbase,
                    accel=s.accel, steering_wheel_angle=s.wheel_angle * p.steering_ratio,
                    wheel_angle=s.wheel_angle, throttle=s.throttle, brake=s.brake, gear=s.gear)


def run(name: str, xy: np.ndarray, speeds: np.ndarray, start, p: VehicleParams, tracker: PathTracker,
        every: int = 1, max_time: float = 120.0) -> dict:
    dyn = VehicleDynamics(p)
    s = VehicleState(x=start[0], y=start[1], yaw=start[2], gear=Gear.P)
    tracker.reset()
    tracker.set_path(xy, speeds)
    t = 0.0
    solve_ms, cpu_ms, tick_ms, cte, log = [], [], [], [], []
    bad_shifts = 0
    i = 0
    settle = int(1.0 / SIM_DT)          # after `done`, keep the loop going 1 s: the car must stay put
    while t < max_time and settle > 0:
        if tracker.done:
            settle -= 1
        if i % every == 0:               # the controller ticks every `every` dynamics steps
            ego = ego_from(s, t, p)
            t0 = time.perf_counter()
            cmd = tracker.step(ego)
            tick_ms.append((time.perf_counter() - t0) * 1e3)
            if cmd.gear != s.gear and abs(s.v) >= STANDSTILL_SPEED:
                bad_shifts += 1
            if tracker.mpc.solved_this_tick:
                solve_ms.append(tracker.last_solve_ms)
                cpu_ms.append(tracker.mpc.last_solve_cpu_ms)
            if abs(s.v) >= STANDSTILL_SPEED:
                cte.append(abs(tracker.cross_track_error))
            log.append((t, s.x, s.y, s.yaw, s.v, s.wheel_angle, s.gear.value, tracker.last_status,
                        tracker.cross_track_error))
        dyn.step(s, cmd, SIM_DT)
        t += SIM_DT
        i += 1
    final = math.hypot(s.x - xy[-1, 0], s.y - xy[-1, 1])
    body = footprint(Pose2(s.x, s.y, s.yaw), p.length, p.width, p.rear_overhang)
    in_slot = all(point_in_polygon(tuple(q), slot_for(xy, p)) for q in body)
    statuses = {}
    for row in log:
        statuses[row[7]] = statuses.get(row[7], 0) + 1
    return {"name": name, "done": tracker.done, "time_s": round(t, 2), "solve_ms": solve_ms,
            "cpu_ms": cpu_ms, "tick_ms": tick_ms, "cte": cte, "final_err_m": final, "final_speed": abs(s.v), "in_slot": in_slot,
            "bad_shifts": bad_shifts, "statuses": statuses, "log": log}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plot", default=None, help="write one PNG per path into this folder")
    ap.add_argument("--control-every", type=int, default=1,
                    help="controller tick every N dynamics steps of 20 ms (1: 50 Hz, 5: 10 Hz)")
    args = ap.parse_args()
    p = VehicleParams()
    mpc_cfg = MpcConfig(control_period=SIM_DT * args.control_every)
    t_build = time.perf_counter()
    tracker = PathTracker(p, TrackerConfig(), mpc_cfg)
    build_s = time.perf_counter() - t_build
    results = [run(name, xy, v, start, p, tracker, args.control_every)
               for name, (xy, v, start) in scenarios().items()]
    all_ms = np.concatenate([r["solve_ms"] for r in results])
    all_cpu = np.concatenate([r["cpu_ms"] for r in results])
    all_cte = np.concatenate([r["cte"] for r in results])
    per = {}
    for r in results:
        per[r["name"]] = {
            "done": r["done"], "time_s": r["time_s"], "solves": len(r["solve_ms"]),
            "p50_ms": round(float(np.percentile(r["solve_ms"], 50)), 3),
            "p99_ms": round(float(np.percentile(r["solve_ms"], 99)), 3),
            "mean_cte_m": round(float(np.mean(r["cte"])), 4), "max_cte_m": round(float(np.max(r["cte"])), 4),
            "final_err_m": round(r["final_err_m"], 4), "final_speed": r["final_speed"],
            **({"car_inside_slot": r["in_slot"]} if r["name"] == "reverse_slot" else {}),
            "shifts_while_moving": r["bad_shifts"],
            "ticks": r["statuses"]}
        print(f"{r['name']:13s} " + " ".join(f"{k}={v}" for k, v in per[r["name"]].items()))
    if args.plot:
        _plot(args.plot, results, scenarios())
    emit("mpc_speed", {
        "p50_ms": round(float(np.percentile(all_ms, 50)), 3),
        "p99_ms": round(float(np.percentile(all_ms, 99)), 3),
        "max_ms": round(float(np.max(all_ms)), 3),
        "p99_cpu_ms": round(float(np.percentile(all_cpu, 99)), 3),
        "tick_p99_ms": round(float(np.percentile(np.concatenate([r["tick_ms"] for r in results]), 99)), 3),
        "late_or_failed_ticks": sum(r["statuses"].get("reused", 0) + r["statuses"].get("brake", 0)
                                    for r in results),
        "mean_cte_m": round(float(np.mean(all_cte)), 4),
        "max_cte_m": round(float(np.max(all_cte)), 4),
        "final_err_m": round(max(r["final_err_m"] for r in results), 4),
        "all_done": all(r["done"] for r in results),
        "shifts_while_moving": sum(r["bad_shifts"] for r in results),
        "solves": int(len(all_ms)), "solver": tracker.mpc.solver.name, "horizon": mpc_cfg.horizon,
        "mpc_dt": mpc_cfg.dt, "control_hz": round(1.0 / (SIM_DT * args.control_every), 2), "sim_dt": SIM_DT,
        "build_s": round(build_s, 2), "per_path": per})


def _plot(folder: str, results: list[dict], paths: dict) -> None:
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    Path(folder).mkdir(parents=True, exist_ok=True)
    for r in results:
        xy = paths[r["name"]][0]
        log = np.array([row[1:3] for row in r["log"]])
        fig, ax = plt.subplots(figsize=(7, 6))
        ax.plot(xy[:, 0], xy[:, 1], "k--", label="reference")
        ax.plot(log[:, 0], log[:, 1], "r-", label="rear axle")
        ax.set_aspect("equal")
        ax.legend()
        ax.set_title(r["name"])
        fig.savefig(Path(folder) / f"{r['name']}.png", dpi=80)
        plt.close(fig)


if __name__ == "__main__":
    main()
