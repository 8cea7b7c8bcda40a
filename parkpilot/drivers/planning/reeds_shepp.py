"""Reeds-Shepp manoeuvres from rsplan, sampled into Paths.

rsplan's public `path()` returns only the one path it thinks best; for parking we want every family
(the shortest is often the one that clips a parked car), so we ask its solver for all of them and fall
back to `path()` if that internal entry point ever goes away. Sampling is our own (vectorised, exact
arcs), and each sampled candidate is checked to end on the goal, so a formula slip in the library can
never hand the car a path that ends somewhere else.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.drivers.planning.path import MANOEUVRE, Path
from parkpilot.geometry import Pose2, wrap_angle

try:  # all 48 families (internal API of rsplan >= 1.0)
    from rsplan.planner import _solve_path as _rs_all
except ImportError:  # pragma: no cover - depends on the installed rsplan
    _rs_all = None
import rsplan

END_TOL_M = 0.02
END_TOL_RAD = math.radians(0.5)


@dataclass(frozen=True)
class RsSegment:
    kind: str            # "left" | "right" | "straight"
    direction: int       # +1 forward, -1 reverse
    length: float        # m (arc length for turns), > 0


@dataclass(frozen=True)
class RsCandidate:
    segments: tuple[RsSegment, ...]
    radius: float

    @property
    def length(self) -> float:
        return sum(s.length for s in self.segments)

    @property
    def reverse_length(self) -> float:
        return sum(s.length for s in self.segments if s.direction < 0)

    @property
    def n_cusps(self) -> int:
        d = [s.direction for s in self.segments]
        return sum(1 for a, b in zip(d[:-1], d[1:]) if a != b)

    @property
    def first_direction(self) -> int:
        return self.segments[0].direction if self.segments else 1

    @property
    def last_direction(self) -> int:
        return self.segments[-1].direction if self.segments else 1


def candidates(start: Pose2, goal: Pose2, radius: float, min_segment: float = 1e-3) -> list[RsCandidate]:
    """Every Reeds-Shepp path from start to goal with turning radius `radius`, zero-length segments
    dropped, shortest first."""
    s, g = (start.x, start.y, start.yaw), (goal.x, goal.y, goal.yaw)
    if _rs_all is not None:
        raw = _rs_all(s, g, radius, 0.1)
    else:  # pragma: no cover
        raw = [rsplan.path(s, g, radius, 0.0, 0.1)]
    out = []
    seen = set()
    for p in raw:
        segs = tuple(RsSegment(seg.type, int(seg.direction), abs(float(seg.length)))
                     for seg in p.segments if abs(float(seg.length)) > min_segment)
        segs = _merge(segs)
        key = tuple((q.kind, q.direction, round(q.length, 3)) for q in segs)
        if key in seen:
            continue
        seen.add(key)
        out.append(RsCandidate(segs, radius))
    out.sort(key=lambda c: c.length)
    return out


def _merge(segs: tuple[RsSegment, ...]) -> tuple[RsSegment, ...]:
    """Join consecutive segments of the same kind and direction."""
    out: list[RsSegment] = []
    for q in segs:
        if out and out[-1].kind == q.kind and out[-1].direction == q.direction:
            out[-1] = RsSegment(q.kind, q.direction, out[-1].length + q.length)
        else:
            out.append(q)
    return tuple(out)


def sample(start: Pose2, cand: RsCandidate, step: float = 0.1, phase: int = MANOEUVRE) -> Path:
    """Poses every ~`step` m along the candidate (exact arcs), from start."""
    x0, y0, th0 = start.x, start.y, start.yaw
    R = cand.radius
    xs, ys, ths, ds, ks = [np.array([x0])], [np.array([y0])], [np.array([th0])], [], []
    for seg in cand.segments:
        n = max(int(math.ceil(seg.length / step)), 1)
        sig = np.linspace(0.0, seg.length, n + 1)[1:]
        d = seg.direction
        if seg.kind == "straight":
            th = np.full(n, th0)
            x = x0 + d * sig * math.cos(th0)
            y = y0 + d * sig * math.sin(th0)
            k = 0.0
        elif seg.kind == "left":
            th = th0 + d * sig / R
            x = x0 + R * (np.sin(th) - math.sin(th0))
            y = y0 - R * (np.cos(th) - math.cos(th0))
            k = 1.0 / R
        else:
            th = th0 - d * sig / R
            x = x0 - R * (np.sin(th) - math.sin(th0))
            y = y0 + R * (np.cos(th) - math.cos(th0))
            k = -1.0 / R
        xs.append(x)
        ys.append(y)
        ths.append(th)
        ds.append(np.full(n, d, np.int8))
        ks.append(np.full(n, k))
        x0, y0, th0 = float(x[-1]), float(y[-1]), float(th[-1])
    xy = np.column_stack([np.concatenate(xs), np.concatenate(ys)])
    yaw = (np.concatenate(ths) + math.pi) % (2 * math.pi) - math.pi
    dirs = np.concatenate(ds) if ds else np.zeros(0, np.int8)
    # direction[i] is that of the step i -> i+1; the last point repeats the last step's.
    direction = np.concatenate([dirs, dirs[-1:]]) if len(dirs) else np.ones(1, np.int8)
    kk = np.concatenate(ks) if ks else np.zeros(0)
    curvature = np.concatenate([kk[:1], kk]) if len(kk) else np.zeros(1)
    # Curvature at a point is that of the segment leaving it (the steering the car needs from there).
    curvature[:-1] = kk
    return Path(xy, yaw, direction.astype(np.int8), curvature, np.full(len(xy), phase, np.int8))


def ends_at(path: Path, goal: Pose2) -> bool:
    e = path.end_pose()
    return (math.hypot(e.x - goal.x, e.y - goal.y) <= END_TOL_M
            and abs(wrap_angle(e.yaw - goal.yaw)) <= END_TOL_RAD)
