"""Speed profile along a planned path: signed target speeds (m/s) per point.

Limits, each applied where it binds:
- by phase: <= 20 km/h on roads, <= 10 km/h in the lot, a slower manoeuvring speed, <= 5 km/h reversing,
  a creeping speed on the final straight into the slot (issue 11: what a good driver drives in a car
  park; at 15 / 8 / 5 km/h and 0.6 m/s the expert took 26 s short range and 80 s long range on the
  default scene, seeds 0-9 and 0-3, against 25 s and 69 s now, at the same accuracy);
- lateral acceleration on curves (v <= sqrt(a_lat / |kappa|));
- steering rate: where the curvature jumps (the joints of Reeds-Shepp arcs) the wheel needs time to
  turn, so the car slows until the jump takes at most `steer_transition_m` of travel;
- zero at the start (unless already moving), at every cusp and at the end, with acceleration and
  deceleration limits between (forward and backward passes over v^2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.drivers.planning.path import CRUISE_LOT, CRUISE_ROAD, FINAL, MANOEUVRE, Path
from parkpilot.types import VehicleParams

KMH = 1.0 / 3.6


@dataclass(frozen=True)
class SpeedConfig:
    v_road: float = 20.0 * KMH
    v_lot: float = 10.0 * KMH
    v_manoeuvre: float = 6.0 * KMH       # forward parts of the parking manoeuvre
    v_reverse: float = 5.0 * KMH
    v_final: float = 0.8                 # the straight into the slot
    a_lat: float = 1.5                   # m/s^2
    accel: float = 1.0                   # m/s^2
    decel: float = 1.0                   # m/s^2, to a cusp or the end
    decel_final: float = 0.5             # m/s^2, the last stop in the slot
    steer_transition_m: float = 0.5      # travel allowed while the wheel swings across a curvature jump
    steer_rate_fraction: float = 0.8     # of VehicleParams.max_wheel_rate usable for planning
    steer_window_m: float = 0.3          # how far either side of a point a jump slows it (the ramps to
                                         # and from that speed come from the accel/decel passes)
    v_min: float = 0.25                  # floor for the curvature/steering limits (not for stops)


def tracker_limits(config: SpeedConfig = SpeedConfig()):
    """The MPC's speed bounds for plans made with these speeds: the expert's tracker and the policy's MPC
    (which tracks the model's copy of the expert's plans) share them. A lower cap than the plan's road
    speed makes the car lag every timed plan: the policy's MPC had the default 3 m/s against 15 km/h,
    and with the expert's own plan in the model's place (eval --oracle) the car fell 1.5 m behind the
    plan's 6 s point on long-range cruises."""
    from parkpilot.control import SpeedLimits
    return SpeedLimits(max_forward=max(config.v_road, config.v_lot), max_reverse=config.v_reverse)


def speed_profile(path: Path, params: VehicleParams, config: SpeedConfig = SpeedConfig(),
                  v_start: float = 0.0) -> np.ndarray:
    """(N,) signed speeds: + forward, - reverse; 0 at cusps and at the end."""
    n = len(path)
    if n == 0:
        return np.zeros(0)
    if n == 1:
        return np.zeros(1)
    c = config
    ds = path.step_lengths
    s = path.s
    phase = path.phase
    direction = path.direction.astype(float)
    vmax = np.select([phase == CRUISE_ROAD, phase == CRUISE_LOT, phase == MANOEUVRE, phase == FINAL],
                     [c.v_road, c.v_lot, c.v_manoeuvre, c.v_final], c.v_lot).astype(float)
    vmax = np.where(direction < 0, np.minimum(vmax, c.v_reverse), vmax)
    # The step into a point and the one out of it both count (a point before a reverse piece, too).
    prev_dir = np.concatenate([direction[:1], direction[:-1]])
    vmax = np.where(prev_dir < 0, np.minimum(vmax, c.v_reverse), vmax)
    kappa = np.abs(path.curvature)
    with np.errstate(divide="ignore"):
        v_curve = np.where(kappa > 1e-6, np.sqrt(c.a_lat / np.maximum(kappa, 1e-9)), np.inf)
    vmax = np.minimum(vmax, np.maximum(v_curve, c.v_min))
    # Steering rate across curvature jumps.
    delta = np.arctan(params.wheelbase * path.curvature)
    rate = c.steer_rate_fraction * params.max_wheel_rate
    # A jump at a cusp is made standing still (the tracker pre-steers there), so only jumps within a
    # piece between cusps count.
    jump = np.zeros(n)
    bounds = [0, *[int(k) for k in path.cusps], n - 1]
    for a, b in zip(bounds[:-1], bounds[1:]):
        # The cusp points themselves are stops (speed 0 whatever the limit): leave them out of both.
        lo_ = a + 1 if a > 0 else a
        hi_ = b + 1 if b == n - 1 else b
        if hi_ > lo_:
            jump[lo_:hi_] = _window_range(s[lo_:hi_], delta[lo_:hi_], c.steer_window_m)
    with np.errstate(divide="ignore"):
        v_steer = np.where(jump > 1e-3, c.steer_transition_m * rate / np.maximum(jump, 1e-9), np.inf)
    vmax = np.minimum(vmax, np.maximum(v_steer, c.v_min))
    # Stops.
    v = vmax.copy()
    v[0] = min(abs(v_start), v[0])
    stops = np.zeros(n, bool)
    stops[path.cusps] = True
    stops[-1] = True
    v[stops] = 0.0
    # Forward pass (acceleration), backward pass (deceleration; gentler for the final stop).
    for i in range(n - 1):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2.0 * c.accel * ds[i]))
    final_from = s[-1] - 3.0
    for i in range(n - 2, -1, -1):
        dec = c.decel_final if s[i] >= final_from and phase[i] == FINAL else c.decel
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * dec * ds[i]))
    v[stops] = 0.0
    return v * np.where(direction < 0, -1.0, 1.0)


def _window_range(s: np.ndarray, x: np.ndarray, w: float) -> np.ndarray:
    """For each i, max |x_j - x_i| over points with |s_j - s_i| <= w."""
    n = len(s)
    lo = np.searchsorted(s, s - w, side="left")
    hi = np.searchsorted(s, s + w, side="right")
    out = np.zeros(n)
    # Sliding max/min via a sparse table would be O(N log N); paths here are short enough for this.
    for i in range(n):
        seg = x[lo[i]:hi[i]]
        out[i] = max(seg.max() - x[i], x[i] - seg.min())
    return out


def check_profile(path: Path, speeds: np.ndarray, config: SpeedConfig = SpeedConfig(), tol: float = 1e-6
                  ) -> list[str]:
    """Violations of the profile's own limits (for tests): phase caps, zero at cusps/end, accel."""
    problems = []
    v = np.abs(speeds)
    caps = {CRUISE_ROAD: config.v_road, CRUISE_LOT: config.v_lot, MANOEUVRE: config.v_manoeuvre,
            FINAL: config.v_final}
    for ph, cap in caps.items():
        m = path.phase == ph
        if np.any(v[m] > cap + tol):
            problems.append(f"phase {ph}: {v[m].max():.3f} > {cap:.3f}")
    rev = path.direction < 0
    if np.any(v[rev] > config.v_reverse + tol):
        problems.append(f"reverse: {v[rev].max():.3f} > {config.v_reverse:.3f}")
    for i in list(path.cusps) + [len(path) - 1]:
        if v[i] > tol:
            problems.append(f"not stopped at {i}")
    sgn = np.sign(speeds[:-1])
    if np.any((sgn != 0) & (sgn != path.direction[:-1])):
        problems.append("speed sign differs from direction")
    ds = path.step_lengths
    dv2 = np.diff(v ** 2)
    if np.any(dv2 > 2 * config.accel * ds + 1e-6):
        problems.append("acceleration limit exceeded")
    if np.any(-dv2 > 2 * max(config.decel, config.decel_final) * ds + 1e-6):
        problems.append("deceleration limit exceeded")
    return problems
