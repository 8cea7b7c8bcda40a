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

`drop_short_moves` removes moves too short to be meant: a piece of the trajectory between cusps (or from
the car to the first cusp) shorter than `min_move_m` (the policy: 0.3 m; the expert's shortest move is
0.4 m, a multi-point turn's) is jitter around a standstill, and taken literally it is a stop, a shift and
a pre-steer for a few centimetres. A plan that began 9 cm backwards before going 10 m forwards kept a car
engaged at its start for the whole 150 s of a long-range episode, the gear flipping between D and R as
successive plans began one way or the other. At the start, the points within `min_move_m` of the car
are put on the straight line, evenly in time, from the car to the first point beyond (the way the plan
sets off is where it gets to, not which way its first centimetres turn); later, a short move's points go
on the line from where it began to the first point after it (the car goes on the way it was going), and a
short last move becomes a stop where it began.
"""
from __future__ import annotations

import numpy as np

from parkpilot.control.cusps import detect_cusps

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


def drop_short_moves(points: np.ndarray, min_move_m: float) -> np.ndarray:
    """`points` (N, 2), ego frame at t0 (the car at the origin). Returns a copy without moves shorter than
    `min_move_m` (module docstring); `min_move_m` <= 0 returns them as they are. Each pass removes one
    move and so one cusp at least: the loop ends within N passes."""
    pts = np.array(points, dtype=float).reshape(-1, 2)
    if min_move_m <= 0 or len(pts) < 2:
        return pts
    p = np.vstack([[0.0, 0.0], pts])           # the car at t0 begins the first move
    # The start: the points within min_move_m of the car say nothing of the way it sets off (which way
    # round a few centimetres of jitter turn decides nothing); the first point beyond does.
    far = np.flatnonzero(np.hypot(*p.T) >= min_move_m)
    if len(far) and far[0] > 1:
        j = int(far[0])
        p[1:j] = (np.arange(1, j)[:, None] / j) * p[j]
    for _ in range(len(p)):
        cusps = detect_cusps(p)
        if not len(cusps):
            break
        bounds = [0, *[int(c) for c in cusps], len(p) - 1]
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
        short = next(((a, b) for a, b in zip(bounds[:-1], bounds[1:]) if cum[b] - cum[a] < min_move_m), None)
        if short is None:
            break
        a, b = short
        if b == len(p) - 1:                    # the last move: stop where it began
            p[a + 1:] = p[a]
            continue
        end = b + 1                            # the first point after the move
        k = np.arange(1, end - a)[:, None] / (end - a)
        p[a + 1:end] = p[a] + k * (p[end] - p[a])
    return p[1:]


__all__ = ["limit_acceleration", "drop_short_moves", "DEFAULT_MAX_ACCEL"]
