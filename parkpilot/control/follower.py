"""Segment-by-segment progress along a path with cusps: the part of path tracking that is logic, not
optimisation. Each tick it says what the car should do now (a Directive); the MPC controller turns that
into a Command.

    track    follow the current segment (with the reference window for the MPC)
    stop     brake to a standstill (end of a segment reached, or the wrong gear is engaged)
    shift    at standstill: engage the segment's gear, hold the brake, turn the wheels for it
    presteer at standstill, setting off into a segment: hold the brake while the wheels turn to the
             curvature ahead (driving off into an arc with straight wheels costs cross-track error)
    done     stopped at the end of the path: hold

Gears change only at standstill (|v| < standstill_speed, the simulator's and the car's rule), so a
direction change is always stop -> shift -> (presteer) -> track.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from parkpilot.control.cusps import DEFAULT_MIN_STEP, segment_directions
from parkpilot.control.longitudinal import STANDSTILL_SPEED
from parkpilot.control.reference import Segment, SpeedLimits, Window, build_segments, make_window
from parkpilot.types import EgoState, Gear, VehicleParams


@dataclass(frozen=True)
class TrackerConfig:
    goal_tolerance: float = 0.05        # m: stop at the end of the path within this distance
    cusp_tolerance: float = 0.10        # m: a cusp counts as reached within this distance
    standstill_speed: float = STANDSTILL_SPEED
    stop_decel: float = 2.0             # m/s^2: stopping for a shift; floor of the end-point braking
    stop_margin: float = 0.02           # m: brake for the point when this close (or at stopping distance)
    presteer_tolerance: float = 0.05    # rad road wheel: turn the wheels at standstill beyond this
    presteer_lookahead: float = 0.4     # m of path whose curvature the wheels are set for
    # s: pre-steering gives way to tracking after this long at standstill, across new paths (inf: never).
    # A model's fresh plan every 0.1 s can ask for another angle each time (lock to lock, for a zigzag
    # it predicted), and waiting for the wheels to get there would hold the car at the start for good.
    presteer_max_s: float = math.inf
    search_back: float = 0.5            # m: projection window behind the last progress ...
    search_ahead: float = 3.0           # ... and ahead of it (plus 1 s of travel)
    min_step: float = DEFAULT_MIN_STEP
    # > 0: headings from the chord over this much path around each vertex instead of its two neighbours
    # (reference.build_segments): a model's points a few cm apart near a stop jitter by a cm or two
    # across, which neighbouring chords turn into heading references several degrees off
    tangent_span_m: float = 0.0
    park_when_done: bool = False        # shift to P once stopped at the end
    speeds: SpeedLimits = field(default_factory=SpeedLimits)


@dataclass(frozen=True)
class Directive:
    kind: str                           # track | stop | shift | presteer | done | hold
    gear: Gear                          # gear to command
    window: Window | None = None        # track: the MPC's reference
    wheel_angle: float | None = None    # shift / presteer: road-wheel angle to set
    decel: float = 0.0                  # stop: deceleration magnitude wanted, m/s^2


class Follower:
    def __init__(self, params: VehicleParams, config: TrackerConfig, horizon: int, dt: float):
        self.p, self.cfg, self.horizon, self.dt = params, config, horizon, dt
        self.segments: list[Segment] = []
        self.stop_at_end = True
        self.index = 0
        self.s = 0.0
        self.remaining = 0.0                # m to the end of the current segment (< 0: past it)
        self.cross_track_error = 0.0
        self.done = False
        self._fresh = True                  # search the whole segment for the first projection
        self._presteered = -1               # index of the segment whose start was pre-steered
        self._last_kind = ""                # kind of the previous directive (kept across set_path)
        self._presteer_t0: float | None = None      # when the current run of presteer directives began

    # --- the path ----------------------------------------------------------------------------------

    def set_path(self, xy: np.ndarray, speeds: np.ndarray, directions: np.ndarray | None = None,
                 stop_at_end: bool = True) -> None:
        """xy (M, 2) world frame; speeds (M,) signed m/s; directions (M-1,) +-1 overrides the signs."""
        xy = np.asarray(xy, dtype=float)
        speeds = np.asarray(speeds, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError(f"path must have shape (M, 2) with M >= 2, got {xy.shape}")
        if speeds.shape != (len(xy),):
            raise ValueError(f"speeds must have shape ({len(xy)},), got {speeds.shape}")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(speeds))):
            raise ValueError("path and speeds must be finite")
        if directions is None:
            directions = directions_from_speeds(xy, speeds, self.cfg.min_step)
        self.segments = build_segments(xy, speeds, np.asarray(directions), self.cfg.min_step,
                                       self.cfg.tangent_span_m)
        self.stop_at_end = stop_at_end
        self.index, self.s, self.remaining, self.cross_track_error = 0, 0.0, 0.0, 0.0
        self.done = not self.segments
        self._fresh = True
        self._presteered = -1

    @property
    def total_length(self) -> float:
        return float(sum(seg.length for seg in self.segments))

    @property
    def progress(self) -> float:
        """Fraction of the path's length covered, 0..1."""
        total = self.total_length
        if total <= 0.0:
            return 1.0 if self.done else 0.0
        if self.done:
            return 1.0
        covered = sum(seg.length for seg in self.segments[:self.index]) + self.s
        return min(max(covered / total, 0.0), 1.0)

    # --- one tick ----------------------------------------------------------------------------------

    def tick(self, ego: EgoState) -> Directive:
        d = self._tick(ego)
        self._last_kind = d.kind
        if d.kind != "presteer":
            self._presteer_t0 = None
        elif self._presteer_t0 is None or ego.t < self._presteer_t0:     # (a clock gone back: a new run)
            self._presteer_t0 = ego.t
        return d

    def _tick(self, ego: EgoState) -> Directive:
        cfg = self.cfg
        stopped = abs(ego.v) < cfg.standstill_speed
        if self.done or not self.segments:
            self.done = True
            park = cfg.park_when_done and stopped
            return Directive("done", Gear.P if park else ego.gear)
        while True:
            seg = self.segments[self.index]
            self._project(seg, ego)
            last = self.index == len(self.segments) - 1
            ends = self.stop_at_end or not last
            tol = cfg.goal_tolerance if last else cfg.cusp_tolerance
            if ends and stopped and self.remaining <= tol:
                if last:
                    self.done = True
                    return Directive("done", ego.gear)
                self.index += 1                 # cusp reached: on to the next segment
                self.s, self._fresh = 0.0, False
                continue
            break
        want = Gear.D if seg.direction > 0 else Gear.R
        if ego.gear != want:
            if stopped:
                return Directive("shift", want, wheel_angle=self._presteer_angle(seg))
            return Directive("stop", ego.gear, decel=cfg.stop_decel)
        if ends and not stopped:
            # Brake for the point once the remaining distance is what a firm stop needs (or less): the
            # MPC brings the car in slowly, this lands it.
            brake_dist = ego.v * ego.v / (2.0 * cfg.stop_decel)
            if self.remaining <= max(cfg.stop_margin, brake_dist):
                need = ego.v * ego.v / (2.0 * max(self.remaining, 0.005))
                return Directive("stop", ego.gear, decel=max(need, cfg.stop_decel))
        if stopped and self._presteered != self.index and self._last_kind != "track":
            # Only when setting off (from a shift, a hold, the start): once the MPC is tracking, a stop
            # is its to handle. It may want another angle, e.g. to take out a lateral offset, and the
            # two must not fight (a model's fresh trajectory every tick would re-trigger this).
            delta = self._presteer_angle(seg)
            waited = 0.0 if self._presteer_t0 is None else ego.t - self._presteer_t0
            if abs(ego.wheel_angle - delta) > cfg.presteer_tolerance and waited < cfg.presteer_max_s:
                return Directive("presteer", ego.gear, wheel_angle=delta)
            self._presteered = self.index
        window = make_window(seg, self.s, ego.v, self.horizon, self.dt, ends, cfg.speeds)
        return Directive("track", ego.gear, window=window)

    def _project(self, seg: Segment, ego: EgoState) -> None:
        if self._fresh:
            lo, hi = -math.inf, math.inf
            self._fresh = False
        else:
            lo = self.s - self.cfg.search_back
            hi = self.s + self.cfg.search_ahead + abs(ego.v)
        s, lat, s_ext = seg.project((ego.x, ego.y), lo, hi)
        self.s, self.cross_track_error = s, lat
        self.remaining = seg.length - s_ext

    def _presteer_angle(self, seg: Segment) -> float:
        d = seg.wheel_angle_at(self.s, self.cfg.presteer_lookahead, self.p.wheelbase)
        return min(max(d, -self.p.max_wheel_angle), self.p.max_wheel_angle)


def directions_from_speeds(xy: np.ndarray, speeds: np.ndarray,
                           min_step: float = DEFAULT_MIN_STEP) -> np.ndarray:
    """Direction (+-1) of each of the M-1 segments of a path with signed speeds per point.

    Signed speeds decide (a segment's direction is the sign of the speeds at its ends); where both are
    zero the geometry decides (a cusp there flips the direction of the segment before). Speeds with no
    negative value at all are read as magnitudes: the path starts forward and flips at every cusp of its
    geometry (a car can't reverse its direction of travel without one, or pass one without reversing).
    """
    speeds = np.asarray(speeds, dtype=float)
    if not np.any(speeds < 0.0):
        return segment_directions(xy, 1, min_step)
    sign = np.sign(speeds[:-1] + speeds[1:]).astype(int)
    first_known = next((int(s) for s in sign if s != 0), 1)
    geo = segment_directions(xy, first_known, min_step)
    out = sign.copy()
    for i in range(len(out)):
        if out[i] == 0:
            if i == 0:
                out[i] = geo[0]
            else:
                out[i] = -out[i - 1] if geo[i] != geo[i - 1] else out[i - 1]
    return out
