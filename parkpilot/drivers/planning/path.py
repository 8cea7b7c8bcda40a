"""A planned path for the rear-axle centre: densely sampled poses with the direction of travel, curvature
and a phase label per point, plus helpers to build, join and query such paths.

Phases tell the speed profile which limit applies: CRUISE_ROAD (off the lot), CRUISE_LOT (aisles),
MANOEUVRE (the Reeds-Shepp part into the slot), FINAL (the straight runway that ends in the slot).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from parkpilot.geometry import Pose2, wrap_angles

CRUISE_ROAD, CRUISE_LOT, MANOEUVRE, FINAL = 0, 1, 2, 3
PHASE_NAMES = {CRUISE_ROAD: "road", CRUISE_LOT: "lot", MANOEUVRE: "manoeuvre", FINAL: "final"}


@dataclass(frozen=True)
class Path:
    """(N,) arrays along the path. `direction[i]` is the direction of travel (+1 forward, -1 reverse) from
    point i to point i+1 (the last point repeats the one before); a cusp is a point where it flips.
    `curvature` is signed (+ left) in the car's frame, i.e. of the rear-axle path, 1/m."""

    xy: np.ndarray            # (N, 2)
    yaw: np.ndarray           # (N,) heading of the car (not of the motion: reversing, they differ by pi)
    direction: np.ndarray     # (N,) int8 in {-1, +1}
    curvature: np.ndarray     # (N,)
    phase: np.ndarray         # (N,) int8, one of the phase constants

    def __post_init__(self):
        n = len(self.xy)
        for name in ("yaw", "direction", "curvature", "phase"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Path.{name} has {len(getattr(self, name))} entries, expected {n}")

    def __len__(self) -> int:
        return len(self.xy)

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) x, y, yaw."""
        return np.column_stack([self.xy, self.yaw])

    # A path is never changed once made, and the followers ask for these every tick: computed once, and
    # read-only so that no caller can change the shared copy.
    @cached_property
    def step_lengths(self) -> np.ndarray:
        """(N-1,) distances between consecutive points."""
        return _frozen(np.hypot(*np.diff(self.xy, axis=0).T) if len(self.xy) > 1 else np.zeros(0))

    @cached_property
    def s(self) -> np.ndarray:
        """(N,) distance travelled from the first point (unsigned)."""
        return _frozen(np.concatenate([[0.0], np.cumsum(self.step_lengths)]))

    @property
    def length(self) -> float:
        return float(self.step_lengths.sum())

    @cached_property
    def cusps(self) -> np.ndarray:
        """Indices where the direction of travel flips (the car stops there)."""
        d = self.direction
        return _frozen(np.flatnonzero(d[1:-1] != d[:-2]) + 1 if len(d) > 2 else np.zeros(0, dtype=int))

    def reverse_length(self) -> float:
        return float(self.step_lengths[self.direction[:-1] < 0].sum())

    def start_pose(self) -> Pose2:
        return Pose2(float(self.xy[0, 0]), float(self.xy[0, 1]), float(self.yaw[0]))

    def end_pose(self) -> Pose2:
        return Pose2(float(self.xy[-1, 0]), float(self.xy[-1, 1]), float(self.yaw[-1]))

    def slice(self, i0: int, i1: int) -> "Path":
        """Points i0..i1 inclusive."""
        sl = slice(i0, i1 + 1)
        d = self.direction[sl].copy()
        if len(d) > 1:
            d[-1] = d[-2]
        return Path(self.xy[sl], self.yaw[sl], d, self.curvature[sl], self.phase[sl])

    def with_phase(self, phase: int) -> "Path":
        return Path(self.xy, self.yaw, self.direction, self.curvature, np.full(len(self), phase, np.int8))

    def index_at(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, len(self) - 1))

    def nearest(self, x: float, y: float, lo: int = 0, hi: int | None = None, yaw: float | None = None) -> int:
        """Index of the nearest point within [lo, hi). Given the car's `yaw`, of the points the car could be
        at, heading within 90 deg of it (all of them if none is): where a path doubles back over the same
        ground (a turn on the spot, then the route back past the start), the nearest point may be one the
        car passes facing the other way."""
        hi = len(self) if hi is None else hi
        d = np.hypot(self.xy[lo:hi, 0] - x, self.xy[lo:hi, 1] - y)
        if yaw is not None:
            facing = np.cos(self.yaw[lo:hi] - yaw) > 0.0
            if facing.any() and not facing.all():
                d = np.where(facing, d, np.inf)
        return lo + int(np.argmin(d))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def concat(paths: list[Path]) -> Path:
    """Join paths end to start; a point shared by two pieces (within 1 cm) is kept once. Where the
    direction of travel changes between pieces the shared point becomes a cusp."""
    paths = [p for p in paths if len(p)]
    if not paths:
        raise ValueError("nothing to join")
    xs, yaws, ds, ks, ph = [], [], [], [], []
    for k, p in enumerate(paths):
        start = 0
        if xs and np.hypot(*(p.xy[0] - xs[-1][-1])) < 0.01:
            start = 1
        if k and len(ds[-1]):
            # The last point of the previous piece now leads into this one.
            ds[-1] = ds[-1].copy()
            ds[-1][-1] = p.direction[0]
        xs.append(p.xy[start:])
        yaws.append(p.yaw[start:])
        ds.append(p.direction[start:])
        ks.append(p.curvature[start:])
        ph.append(p.phase[start:])
    return Path(np.vstack(xs), np.concatenate(yaws), np.concatenate(ds).astype(np.int8), np.concatenate(ks),
                np.concatenate(ph).astype(np.int8))


def straight(start: Pose2, length: float, direction: int, step: float, phase: int) -> Path:
    """A straight piece of `length` m driven in `direction` from `start` (heading unchanged)."""
    n = max(int(math.ceil(abs(length) / step)), 1)
    t = np.linspace(0.0, abs(length), n + 1) * direction
    c, s = math.cos(start.yaw), math.sin(start.yaw)
    xy = np.column_stack([start.x + t * c, start.y + t * s])
    m = len(xy)
    return Path(xy, np.full(m, start.yaw), np.full(m, direction, np.int8), np.zeros(m),
                np.full(m, phase, np.int8))


def from_polyline(xy: np.ndarray, phase: np.ndarray | int, direction: int = 1) -> Path:
    """A forward (or reverse) path through smooth points: heading from the tangent, curvature from
    the turning of the tangent."""
    xy = np.asarray(xy, dtype=float)
    d = np.gradient(xy, axis=0)
    tang = np.arctan2(d[:, 1], d[:, 0])
    yaw = tang if direction > 0 else wrap_angles(tang + math.pi)
    curv = polyline_curvature(xy) * direction
    ph = np.full(len(xy), phase, np.int8) if np.isscalar(phase) else np.asarray(phase, np.int8)
    return Path(xy, yaw, np.full(len(xy), direction, np.int8), curv, ph)


def polyline_curvature(xy: np.ndarray) -> np.ndarray:
    """Signed curvature at each vertex from the circle through it and its neighbours (0 at the ends)."""
    xy = np.asarray(xy, dtype=float)
    k = np.zeros(len(xy))
    if len(xy) < 3:
        return k
    a, b, c = xy[:-2], xy[1:-1], xy[2:]
    ab, bc, ac = b - a, c - b, c - a
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    den = np.hypot(*ab.T) * np.hypot(*bc.T) * np.hypot(*ac.T)
    with np.errstate(invalid="ignore", divide="ignore"):
        k[1:-1] = np.where(den > 1e-12, 2.0 * cross / den, 0.0)
    k[0], k[-1] = k[1], k[-2]
    return k


def resample_polyline(xy: np.ndarray, step: float) -> np.ndarray:
    """Points every `step` m along a polyline (the last point kept exactly)."""
    xy = np.asarray(xy, dtype=float)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    xy = xy[keep]
    seg = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return xy[:1].copy()
    n = max(int(round(s[-1] / step)), 1)
    t = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])])
