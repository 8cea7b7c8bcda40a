"""Reference paths for the MPC: one-direction segments, projection of the car onto them, and the
horizon-long reference window (positions, headings, speeds at the MPC's time steps).

The reference is re-timed from where the car actually is every tick (project, then integrate a speed
profile forward from there) rather than indexed by the planner's clock, so a car that fell behind is
not dragged to catch up with a point that ran ahead of it, and a stop at the end of a segment is a
position the car reaches, not a time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.control.cusps import DEFAULT_MIN_STEP


@dataclass(frozen=True)
class Segment:
    """A piece of path driven in one direction. World frame; `yaw` is the car's heading at each vertex
    (path tangent, plus pi when reversing), unwrapped along the segment."""

    xy: np.ndarray          # (K, 2), K >= 2, consecutive points at least min_step apart
    s: np.ndarray           # (K,) arc length from the first vertex
    yaw: np.ndarray         # (K,)
    speed: np.ndarray       # (K,) reference speed magnitude, m/s
    direction: int          # +1 forward, -1 reverse

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def tangent_yaw(self) -> np.ndarray:
        """Direction of travel along the path at the vertices."""
        return self.yaw if self.direction > 0 else self.yaw - math.pi

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions and car headings at arc lengths s; beyond the ends the path goes on straight."""
        s = np.asarray(s, dtype=float)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        yaw = np.interp(s, self.s, self.yaw)
        for end, sgn in ((self.length, 1.0), (0.0, -1.0)):
            over = sgn * (s - end)
            m = over > 0
            if np.any(m):
                t = self.tangent_yaw[-1] if sgn > 0 else self.tangent_yaw[0]
                x = np.where(m, x + sgn * over * math.cos(t), x)
                y = np.where(m, y + sgn * over * math.sin(t), y)
        return x, y, yaw

    def speed_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.speed)

    def project(self, p: tuple[float, float], s_lo: float = -math.inf,
                s_hi: float = math.inf) -> tuple[float, float, float]:
        """Closest point to p among the chords that overlap [s_lo, s_hi].

        Returns (s, lateral, s_ext): s in [0, length]; lateral error of p, + left of the direction of
        travel; s_ext = s extended past the ends along the end tangents (negative before the start,
        > length past the end), which is what "distance left" is measured with.
        """
        j0 = max(int(np.searchsorted(self.s, s_lo, side="right")) - 1, 0)
        j1 = min(int(np.searchsorted(self.s, s_hi, side="left")), len(self.s) - 1)
        j1 = max(j1, j0 + 1)
        a = self.xy[j0:j1]
        d = self.xy[j0 + 1:j1 + 1] - a
        seg_len2 = np.sum(d * d, axis=1)
        q = np.asarray(p, dtype=float) - a
        t = np.clip(np.sum(q * d, axis=1) / seg_len2, 0.0, 1.0)
        r = q - t[:, None] * d
        k = int(np.argmin(np.sum(r * r, axis=1)))
        j = j0 + k
        seg_len = math.sqrt(seg_len2[k])
        ux, uy = d[k] / seg_len
        qx, qy = q[k]
        along = qx * ux + qy * uy
        lateral = ux * qy - uy * qx          # path direction is the polyline's (= travel direction)
        s = float(self.s[j] + t[k] * seg_len)
        s_ext = s
        if j == len(self.s) - 2 and t[k] >= 1.0:
            s_ext = float(self.s[j] + along)
        elif j == 0 and t[k] <= 0.0:
            s_ext = float(along)
        return s, float(lateral), s_ext

    def wheel_angle_at(self, s: float, lookahead: float, wheelbase: float) -> float:
        """Road-wheel angle that drives the curvature of the path just after s (for pre-steering)."""
        s1 = min(s + lookahead, self.length)
        if s1 - s < 1e-3:
            return 0.0
        _, _, yaw = self.sample(np.array([s, s1]))
        kappa = (yaw[1] - yaw[0]) / (s1 - s)
        # Forward: dyaw/ds = tan(delta)/L. Reversing, s grows while the car moves backwards: the sign flips.
        return math.atan(self.direction * wheelbase * kappa)


def build_segments(xy: np.ndarray, speeds: np.ndarray, directions: np.ndarray,
                   min_step: float = DEFAULT_MIN_STEP, tangent_span_m: float = 0.0) -> list[Segment]:
    """Cut a polyline into one-direction segments. `directions` (M-1,) gives each piece's direction.
    Headings: see _make_segment."""
    xy = np.asarray(xy, dtype=float)
    speeds = np.abs(np.asarray(speeds, dtype=float))
    directions = np.asarray(directions, dtype=int)
    if len(xy) < 2:
        return []
    bounds = [0, *[i for i in range(1, len(directions)) if directions[i] != directions[i - 1]], len(xy) - 1]
    pieces: list[tuple[np.ndarray, np.ndarray, int]] = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        keep = [a]
        for i in range(a + 1, b + 1):
            if np.hypot(*(xy[i] - xy[keep[-1]])) > min_step:
                keep.append(i)
            elif i == b and len(keep) > 1:
                keep[-1] = b        # keep the true end (the cusp) rather than a near-duplicate
        if len(keep) < 2:
            continue                # no length: a standstill, not a segment
        d = int(directions[a])
        if pieces and pieces[-1][2] == d:   # a dropped zero-length piece joined two of one direction
            px, ps, _ = pieces[-1]
            pieces[-1] = (np.vstack([px, xy[keep[1:]]]), np.concatenate([ps, speeds[keep[1:]]]), d)
        else:
            pieces.append((xy[keep], speeds[keep], d))
    return [_make_segment(p, v, d, tangent_span_m) for p, v, d in pieces]


def _make_segment(pts: np.ndarray, speed: np.ndarray, direction: int, span: float = 0.0) -> Segment:
    d = np.diff(pts, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    u = d / lengths[:, None]
    # Vertex tangents: the mean of the chords either side, so heading varies smoothly through a vertex.
    t = np.vstack([u[:1], u[:-1] + u[1:], u[-1:]])
    if span > 0.0:
        # The chord from span/2 behind to span/2 ahead along the path, cut at the segment's ends (a
        # segment shorter than span: its end-to-end chord). Symmetric on a circle, so still the tangent.
        lo, hi = np.clip(s - 0.5 * span, 0.0, s[-1]), np.clip(s + 0.5 * span, 0.0, s[-1])
        t = np.column_stack([np.interp(hi, s, pts[:, 0]) - np.interp(lo, s, pts[:, 0]),
                             np.interp(hi, s, pts[:, 1]) - np.interp(lo, s, pts[:, 1])])
    tangent = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
    yaw = tangent if direction > 0 else tangent + math.pi
    return Segment(pts, s, yaw, speed, direction)


@dataclass(frozen=True)
class SpeedLimits:
    """How the reference speed is shaped inside the horizon."""

    max_forward: float = 3.0        # m/s
    max_reverse: float = 1.5
    accel: float = 0.8              # m/s^2: ramp from the current speed up to the path's speed
    approach_decel: float = 0.6     # m/s^2: v = sqrt(2 a d) towards a stop
    min_speed: float = 0.25         # m/s: floor while moving, so a stop is reached in finite time


@dataclass(frozen=True)
class Window:
    """Reference at the MPC's N+1 time steps (world frame; v signed)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    s: np.ndarray
    direction: int
    stop: bool              # the reference stops at the end of the segment inside this horizon


def make_window(seg: Segment, s0: float, v0: float, horizon: int, dt: float, stop: bool,
                limits: SpeedLimits) -> Window:
    """Integrate the speed profile forward from arc length s0 and the car's current speed |v0|."""
    vmax = limits.max_forward if seg.direction > 0 else limits.max_reverse
    s = np.empty(horizon + 1)
    v = np.empty(horizon + 1)
    s[0] = min(max(s0, 0.0), seg.length) if stop else max(s0, 0.0)
    speed0 = abs(v0)
    for k in range(horizon + 1):
        vk = min(max(float(seg.speed_at(s[k])), limits.min_speed), vmax)
        vk = min(vk, speed0 + limits.accel * k * dt)
        if stop:
            left = seg.length - s[k]
            vk = 0.0 if left <= 1e-4 else min(vk, math.sqrt(2.0 * limits.approach_decel * left))
        v[k] = vk
        if k < horizon:
            s[k + 1] = min(s[k] + vk * dt, seg.length) if stop else s[k] + vk * dt
    x, y, yaw = seg.sample(s)
    return Window(x, y, yaw, seg.direction * v, s, seg.direction, stop)
