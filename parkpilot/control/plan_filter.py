"""A predicted trajectory made drivable: points a car could not reach are replaced before the MPC reads them.

A model's 30 points are a timed trajectory (one every `dt` s from the car at t0), and a car's acceleration
is bounded: between three consecutive points the second difference |P[k-1] - 2 P[k] + P[k+1]| is
a * dt^2, a few cm at dt = 0.2 s for the 1-3 m/s^2 of parking manoeuvres (braking, setting off, the
centripetal v^2 / R of a full-lock turn at 2 m/s). A prediction that jumps back and forth by tens of cm
(the model on states it saw little of) asks for tens of m/s^2. Taken literally, every such jump is a cusp:
stop, shift, and pre-steer at standstill for the curvature of a zigzag, a new one with every plan, and
the car never sets off (eval, long range: 300 s at the start, engaged, wheels swinging from lock to lock).

`limit_acceleration` replaces the point that needs the most acceleration by the mean of its neighbours
until none needs more than `max_accel`: jumps go, a genuine cusp stays (the car slows into it, so the
points bunch up and their second differences are small). The car's position at t0 (the origin) anchors
the first point; the last point, where the car is to stop, has no neighbour after it and is kept as
predicted.
"""
from __future__ import annotations

import numpy as np

DEFAULT_MAX_ACCEL = 4.0        # m/s^2: over twice the most the expert's plans ask for (1.8 m/s^2, 0.2 s steps)


def limit_acceleration(points: np.ndarray, dt: float, max_accel: float = DEFAULT_MAX_ACCEL,
                       max_passes: int = 4) -> np.ndarray:
    """`points` (N, 2), ego frame at t0, point k at t0 + (k + 1) dt. Returns a copy in which no point
    (but the last) needs more than `max_accel` against its neighbours; `max_accel` <= 0 returns them as
    they are. Each point is replaced at most `max_passes` times (the loop always ends)."""
    pts = np.array(points, dtype=float).reshape(-1, 2)
    if max_accel <= 0 or len(pts) < 2:
        return pts
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    p = np.vstack([[0.0, 0.0], pts])           # the car at t0 anchors the first point
    bound = max_accel * dt * dt
    left = np.full(len(p), max_passes)
    for _ in range(max_passes * len(p)):
        second = np.hypot(*(p[:-2] - 2.0 * p[1:-1] + p[2:]).T)      # at interior points 1..N-1
        second[left[1:-1] <= 0] = 0.0
        k = int(np.argmax(second))
        if second[k] <= bound:
            break
        i = k + 1
        p[i] = 0.5 * (p[i - 1] + p[i + 1])
        left[i] -= 1
    return p[1:]


__all__ = ["limit_acceleration", "DEFAULT_MAX_ACCEL"]
