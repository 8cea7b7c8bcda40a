"""The expert's plan from the car's current (estimated) state, as a timed trajectory: what a DART-style
label needs (parkpilot/drivers/perturb.py records it every tick; the dataset's `expert_plan` label source
resamples it to its 30 points at 0.2 s).

The expert's plan is a path with a speed per point (planning/), not a trajectory in time, and the car is
rarely exactly on it (least of all during a perturbation burst). So:

- progress: the path ahead of the nearest point (searched in a window around the last one, as the
  expert does, so a path that passes near itself cannot confuse it), starting where the car projects
  onto it;
- timing: each step at the planned speed, but no faster than the car can reach from its current speed
  (`accel`) and never slower than `v_floor` (the profile is 0 at cusps and at the start), plus a
  `cusp_dwell_s` standstill at each cusp (the tracker stops, shifts gear and pre-steers there);
- recovery: the car's offset from its projection onto the path decays exponentially (`recovery_tau_s`),
  a first-order model of the tracker pulling the car back onto its path. A label therefore starts at
  the car and ends on the expert's path: from a perturbed state it points back to where the expert
  would drive, not along the perturbed motion.

Points are in the ego frame of the estimate the expert acted on (x forward, y left, rear axle), at
t + k * step_s, k = 1..count; past the end of the path the last point repeats (as the other labels pad).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlanLabelConfig:
    step_s: float = 0.1          # recorded finer than the dataset's 0.2 s, so any step resamples well
    count: int = 80              # 8 s: covers the dataset's default 30 x 0.2 s with room
    # Timing, fitted to what the expert really drives (3 clean episodes, seeds 5/6/8, short/long/short:
    # mean L2 to the EKF's own future track over 30 x 0.2 s; accel 1.0 / dwell 1.0 s: 0.28 m, accel
    # 0.5 / dwell 1.5 s: 0.17 m (final point 0.26 m); accel 0.25: 0.29 m; v_floor 0.1-0.3 within 0.01 m).
    # The tracker gets up to the planned speed slower than the profile's 1 m/s^2 plans. Fitted again at
    # the faster speeds of issue 11 (planning/speed.py; the same episodes, L2 to the ground-truth future):
    # accel 0.5 / dwell 1.5 s is still the best, 0.23 m (final 0.37 m), where 0.75 / 1.5 s gave 0.27 m,
    # 1.0 / 1.5 s 0.40 m, 0.35 / 1.5 s 0.32 m, 0.5 / 1.0 s 0.25 m and 0.5 / 2.0 s 0.24 m.
    v_floor: float = 0.15        # m/s: the profile's zeros (start, cusps) would make time infinite
    accel: float = 0.5           # m/s^2: how fast the car gets up to the planned speed
    cusp_dwell_s: float = 1.5    # standing at a cusp (stop, shift, pre-steer)
    recovery_tau_s: float = 1.0  # how fast an offset from the path closes (an MPC-like ~1 s)

    def __post_init__(self):
        for name in ("step_s", "v_floor", "recovery_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                from parkpilot.errors import ConfigError
                raise ConfigError(f"must be finite and > 0, got {v!r}", field=name)
        if int(self.count) < 1:
            from parkpilot.errors import ConfigError
            raise ConfigError(f"must be >= 1, got {self.count!r}", field="count")


class PlanLabeler:
    """Follows one expert's plans: `future(plan, ego)` -> (count, 2) float32 ego-frame points."""

    def __init__(self, config: PlanLabelConfig = PlanLabelConfig()):
        self.config = config
        self._plan = None
        self._idx = 0
        self.to_stop = math.inf          # along the path from the car to its next cusp or its end, m
        self.offset_m = 0.0              # from the car to its nearest point of the path, m

    def future(self, plan, ego) -> np.ndarray:
        path = plan.path
        if plan is not self._plan:                 # a new plan starts where the car is: search it all once
            self._plan, self._idx = plan, path.nearest(ego.x, ego.y, yaw=ego.yaw)
        else:
            lo, hi = max(self._idx - 20, 0), min(self._idx + 200, len(path))
            self._idx = path.nearest(ego.x, ego.y, lo, hi, yaw=ego.yaw)
        s = path.s
        self.offset_m = float(math.hypot(ego.x - path.xy[self._idx, 0], ego.y - path.xy[self._idx, 1]))
        nxt = [int(k) for k in path.cusps if k > self._idx]
        self.to_stop = float(s[nxt[0] if nxt else len(path) - 1] - s[self._idx])
        return timed_future(path.xy, np.asarray(plan.speeds, float), path.cusps, self._idx,
                            (ego.x, ego.y, ego.yaw), abs(float(ego.v)), self.config)


def timed_future(xy: np.ndarray, speeds: np.ndarray, cusps: np.ndarray, i0: int, pose, v0: float,
                 config: PlanLabelConfig = PlanLabelConfig()) -> np.ndarray:
    """The path xy (N, 2) with its signed speeds (N,) and cusp indices, from point i0, timed and pulled
    from the car's pose (x, y, yaw) as the module docstring says: (count, 2) float32, ego frame."""
    x0, y0, yaw0 = (float(v) for v in pose)
    n = len(xy)
    i0 = int(np.clip(i0, 0, n - 1))
    horizon = config.step_s * int(config.count)
    # Only the stretch of path the label's horizon reaches matters, and every quantity at a point depends
    # on the points before it alone (running sums, the cusps passed): a prefix that the timing carries
    # past the horizon gives the very same label as the whole path, at a fraction of the cost on a long
    # route. Grow the prefix until it does (or is the whole path).
    take = _PREFIX_POINTS
    while True:
        points, t_end = _timed(xy, speeds, cusps, i0, min(i0 + take, n), (x0, y0, yaw0), v0, config)
        if i0 + take >= n or t_end > horizon:
            return points
        take *= 4


_PREFIX_POINTS = 512     # a first guess: ~50 m of the planner's 0.1 m points, 8 s at the 20 km/h road limit


def _timed(xy: np.ndarray, speeds: np.ndarray, cusps: np.ndarray, i0: int, i1: int, pose, v0: float,
           c: PlanLabelConfig) -> tuple[np.ndarray, float]:
    """timed_future on the points i0..i1-1: the label, and the time the timing reaches at point i1-1."""
    x0, y0, yaw0 = pose
    ahead = np.asarray(xy[i0:i1], float)
    # where the car projects onto the step out of i0 (never behind i0: the nearest point is ahead enough)
    start = ahead[0]
    if len(ahead) > 1:
        seg = ahead[1] - ahead[0]
        L2 = float(seg @ seg)
        if L2 > 1e-12:
            u = float(np.clip(((x0, y0) - ahead[0]) @ seg / L2, 0.0, 1.0))
            start = ahead[0] + u * seg
            ahead = np.vstack([start, ahead[1:]])
    ds = np.hypot(*np.diff(ahead, axis=0).T) if len(ahead) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    v_plan = np.abs(np.asarray(speeds, float)[i0:i1])
    # the car's own speed limits how soon it gets to the planned one; each cusp restarts from a stop
    cusp_s = [s[k - i0] for k in cusps if i0 < k < i1]
    since = s.copy()
    base_v = np.full(len(s), v0)
    for cs in cusp_s:
        after = s >= cs
        since[after] = s[after] - cs
        base_v[after] = 0.0
    v_reach = np.sqrt(base_v ** 2 + 2.0 * c.accel * since)
    v = np.maximum(np.minimum(v_plan, v_reach), c.v_floor)
    dt = ds / (0.5 * (v[:-1] + v[1:])) if len(ds) else np.zeros(0)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    for cs in cusp_s:                       # a standstill at each cusp: everything after it is later
        t[s > cs + 1e-9] += c.cusp_dwell_s
    q = c.step_s * np.arange(1, int(c.count) + 1)
    if len(t) > 1:
        px = np.interp(q, t, ahead[:, 0])
        py = np.interp(q, t, ahead[:, 1])
    else:
        px, py = np.full(len(q), ahead[0, 0]), np.full(len(q), ahead[0, 1])
    w = np.exp(-q / c.recovery_tau_s)
    px = px + (x0 - start[0]) * w
    py = py + (y0 - start[1]) * w
    cy, sy = math.cos(yaw0), math.sin(yaw0)
    dx, dy = px - x0, py - y0
    return np.stack([cy * dx + sy * dy, -sy * dx + cy * dy], axis=-1).astype(np.float32), float(t[-1])
