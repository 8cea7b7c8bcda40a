"""Direction of travel along a polyline, and the cusps where it reverses.

A parking manoeuvre (Reeds-Shepp, three-point turn, the model's 30 points) is a polyline whose direction
of travel flips at cusps: the car stops, shifts between D and R, and drives back out at an angle. In the
points alone a cusp shows as two consecutive segments pointing more than `max_turn` apart (default 90°,
i.e. a negative dot product). A forward-driven smooth path can't do that between closely spaced points:
at the car's minimum radius (4 m) a 90° heading change needs 6 m of travel.

Segments shorter than `min_step` carry no direction (a stopped car, duplicated points, the model's jitter
around a standstill); they take the direction of the segment before them, so noise at a standstill can't
create phantom cusps.
"""
from __future__ import annotations

import math

import numpy as np

DEFAULT_MIN_STEP = 1e-3     # m: shorter segments have no direction of their own
DEFAULT_MAX_TURN = math.pi / 2


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (M, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    return pts


def detect_cusps(points: np.ndarray, min_step: float = DEFAULT_MIN_STEP,
                 max_turn: float = DEFAULT_MAX_TURN) -> np.ndarray:
    """Indices of the vertices where the direction of travel reverses.

    A cusp is reported at vertex i when the last segment with a direction that ends at or before i and
    the first one starting at or after i turn by more than `max_turn`. Indices are strictly increasing
    and lie in 1..M-2 (the ends of a path are never cusps).
    """
    pts = _as_points(points)
    if len(pts) < 3:
        return np.zeros(0, dtype=int)
    d = np.diff(pts, axis=0)                              # (M-1, 2)
    lengths = np.hypot(d[:, 0], d[:, 1])
    valid = np.flatnonzero(lengths > min_step)
    if len(valid) < 2:
        return np.zeros(0, dtype=int)
    u = d[valid] / lengths[valid, None]
    cos_turn = np.sum(u[1:] * u[:-1], axis=1)
    # Compare with a tiny tolerance so that an exact 90° corner is not a cusp under round-off.
    rev = np.flatnonzero(cos_turn < math.cos(max_turn) - 1e-12)
    # The cusp sits at the end of the earlier segment: where the car stops. (Zero-length segments in
    # between all lie within min_step of that point.)
    return valid[rev] + 1


def segment_directions(points: np.ndarray, first: int = 1, min_step: float = DEFAULT_MIN_STEP,
                       max_turn: float = DEFAULT_MAX_TURN) -> np.ndarray:
    """Direction of travel (+1 forward, -1 reverse) of each of the M-1 segments.

    `first` is the direction of the first segment (e.g. from the sign of its projection on the car's
    heading); it flips at every cusp.
    """
    pts = _as_points(points)
    if first not in (1, -1):
        raise ValueError(f"first must be +1 or -1, got {first}")
    n = max(len(pts) - 1, 0)
    dirs = np.full(n, first, dtype=int)
    for c in detect_cusps(pts, min_step, max_turn):
        dirs[c:] *= -1
    return dirs


def split_at_cusps(n_points: int, cusps: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive vertex ranges (start, end) of the pieces between cusps; neighbours share the cusp."""
    bounds = [0, *[int(c) for c in cusps], n_points - 1]
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def first_direction(points: np.ndarray, heading: float, min_step: float = DEFAULT_MIN_STEP) -> int:
    """Direction of the first segment with a length: forward if it points along `heading` (the car's
    yaw in the points' frame), reverse otherwise. Forward when no segment has a length."""
    pts = _as_points(points)
    d = np.diff(pts, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1]) if len(d) else np.zeros(0)
    idx = np.flatnonzero(lengths > min_step)
    if len(idx) == 0:
        return 1
    v = d[idx[0]]
    return 1 if v[0] * math.cos(heading) + v[1] * math.sin(heading) >= 0.0 else -1
