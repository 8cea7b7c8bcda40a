"""The safety supervisor: decides whose command reaches the car, and limits it.

Pure logic: no I/O, no clock, no threads. Time comes in the inputs (`SupervisorInputs.t`, the bundle's
time), so the simulator, the real car and a replay of a recording give the same outputs bit for bit.

How the loop calls it (once per control tick, after every driver has been asked, before write()):

    sup = Supervisor(SupervisorConfig(), vehicle.params)       # one per drive; sup.reset() per episode
    ...
    out = sup.step(SupervisorInputs(
        t=bundle.t, ego=ego,                                   # ego may be None before the EKF's first fix
        driver_command=keyboard_cmd, driver_steer=..., driver_throttle=..., driver_brake=..., driver_gear=...,
        brake_pedal=..., steer_torque=..., throttle_pedal=...,  # raw values on the real car (else None)
        engage_request=tab_is_down,                            # level; the supervisor acts on its rising edge
        auto_command=policy_cmd, plan_t=traj.t0,               # None when no driver/plan is loaded
        plan_points=points_now,                                # (N, 2) plan in the CURRENT ego frame
        mpc_status="ok" | "fallback" | "failed",               # MPC: solved/held -> ok, reused -> fallback,
                                                               #      brake (beyond its fallback) -> failed
        stream_times={"imu": t_last_imu, ...},                 # last sample time per stream
        faults=tuple(can_faults),                              # e.g. "checksum:EPS_STATUS"
        ultrasonic_ranges=latest_ultrasonic.ranges))
    vehicle.write(out.command)
    recorder: /supervisor/mode <- out.mode, /supervisor/events <- [e.to_dict() for e in out.events]

The person's flags mean "touching it this tick" (a key held, the brake switch on); the raw real-car
values go through the supervisor's own on/off hysteresis. `stream_times` holds each stream's latest
sample time (for ultrasonic: the time of the ranges passed; their age is covered by `reaction_s`).

Ask every driver every tick whatever the mode (the supervisor needs the autonomous command and plan to
judge an engage request, and the person's command to hand control back within the tick). A driver that
raised gives None for its command; a late planner shows as an old `plan_t`. Use `reexpress_points` to
bring a plan made at an earlier pose into the current ego frame.

Modes and transitions (E = emergency condition: a collision within the stopping distance along the
current motion, from the ultrasonic echoes, or along the plan while engaged; it wins over everything):

    MANUAL --fresh toggle, all checks pass--> ENGAGED      (refused, with reasons, otherwise)
    ENGAGED --driver brake / gear--> MANUAL                 (the person's command goes through this tick)
    ENGAGED --driver steer / throttle--> OVERRIDING         (the person's command goes through this tick)
    OVERRIDING --input stops, or brake / gear--> MANUAL     (autonomy never resumes by itself)
    ENGAGED --toggle--> MANUAL
    ENGAGED --watchdog (plan stale, MPC failed, EKF uncertain, NaN/inf, sensor silent, fault, ...)--> SOFT_STOP
    SOFT_STOP --standstill held soft_stop_hold_s--> MANUAL
    SOFT_STOP --any driver input or toggle--> MANUAL        (control straight back to the person)
    any mode --E--> EMERGENCY_STOP --standstill and clear (with hysteresis)--> MANUAL

Overriding is its own mode (rather than going straight to manual) so the HUD and the recording show that
the person is fighting the autonomy's last intent; it carries no autonomous actuation at all. In
EMERGENCY_STOP the person cannot release the brake (the person's steering and, at standstill, gear still
pass, so the car can be steered or shifted away from the obstacle); it ends in MANUAL, never in ENGAGED.

Commands leaving the supervisor: the person's (MANUAL, OVERRIDING), the autonomy's (ENGAGED only), a
controlled stop (SOFT_STOP), full brake (EMERGENCY_STOP), or a hold when there is nothing to send. Every
one goes through `limits.limit_command` (steering lock and rate, throttle cap and rise rate, brake rates
for car-generated commands, the speed limit, gear changes only at standstill, finite values only).
"""
from __future__ import annotations

import enum
import math
import operator
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from parkpilot.errors import ConfigError
from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.safety.limits import (SOURCE_AUTONOMY, SOURCE_DRIVER, SOURCE_EMERGENCY, SOURCE_HOLD,
                                     SOURCE_SOFT_STOP, LimitsConfig, _non_negative, _positive, limit_command)
from parkpilot.types import (Command, EgoState, Gear, UltrasonicMount, VehicleParams,  # noqa: F401
                             default_ultrasonic_mounts)


class Mode(str, enum.Enum):
    MANUAL = "manual"
    ENGAGED = "engaged"
    OVERRIDING = "overriding"
    SOFT_STOP = "soft_stop"
    EMERGENCY_STOP = "emergency_stop"


class MpcStatus(str, enum.Enum):
    OK = "ok"                  # tracking on a fresh solve
    FALLBACK = "fallback"      # reusing an earlier solve (within its budget): still fine
    FAILED = "failed"          # beyond its fallback: it is braking on its own


DEFAULT_STREAM_TIMEOUTS = (("imu", 0.1), ("wheel_speed", 0.1), ("steering", 0.1), ("ultrasonic", 0.25))


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds of the supervisor. SI units; pedals as fractions in [0, 1].

    Engagement: `engage_max_speed` (m/s) is the fastest the car may be going when autonomy is engaged.
    Estimator: the EKF's 1-sigma bounds (`max_sigma_xy` over sqrt(var x + var y), yaw, speed); a state with
    no covariance is refused unless `require_covariance` is False.
    Plan: older than `plan_max_age_s` (or stamped more than `plan_future_tolerance_s` in the future) is
    stale. Streams: `stream_timeouts` maps a stream name to the longest silence allowed (s); a stream
    named here but absent from the inputs counts as silent (GNSS is left out by default: it has outages
    the EKF rides through, and its covariance bound covers them).
    Real-car driver inputs: on/off thresholds with hysteresis for EPS driver torque (N m), brake pedal and
    accelerator (fractions); keyboards report booleans instead.
    Soft stop: decelerate at `soft_stop_decel`, hold `hold_brake` at standstill, hand over to manual after
    `soft_stop_hold_s` at standstill.
    Emergency: stopping distance v^2 / (2 emergency_decel) + |v| reaction_s + stop_margin_m along the
    path; the footprint is grown by `footprint_margin_m`; the stop clears once the way is free by
    `clear_hysteresis_m` more; the footprint is swept in steps of `sweep_step_m` out to the stopping
    distance plus `clear_hysteresis_m + sweep_extra_m`, at most `sweep_max_m` (beyond the ultrasonic
    range: a stopping distance longer than that treats every echo on the path as too close). `ultrasonic_mounts` None: the default layout.
    `emergency_in_manual` False confines the emergency brake to the autonomous modes (the issue asks
    for every mode: keep True unless a person really must drive without it)."""

    limits: LimitsConfig = field(default_factory=LimitsConfig)
    engage_max_speed: float = 1.0
    max_sigma_xy: float = 0.5
    max_sigma_yaw: float = math.radians(5.0)
    max_sigma_v: float = 0.5
    require_covariance: bool = True
    plan_max_age_s: float = 0.5
    plan_future_tolerance_s: float = 0.05
    stream_timeouts: tuple[tuple[str, float], ...] = DEFAULT_STREAM_TIMEOUTS
    steer_torque_on: float = 1.0
    steer_torque_off: float = 0.5
    brake_pedal_on: float = 0.05
    brake_pedal_off: float = 0.02
    throttle_pedal_on: float = 0.05
    throttle_pedal_off: float = 0.02
    soft_stop_decel: float = 2.0
    soft_stop_hold_s: float = 1.0
    hold_brake: float = 0.4
    emergency_decel: float = 4.0
    reaction_s: float = 0.2
    stop_margin_m: float = 0.1
    footprint_margin_m: float = 0.05
    clear_hysteresis_m: float = 0.1
    sweep_step_m: float = 0.05
    sweep_extra_m: float = 0.5
    sweep_max_m: float = 12.0
    ultrasonic_mounts: tuple[UltrasonicMount, ...] | None = None
    emergency_in_manual: bool = True

    def __post_init__(self):
        if isinstance(self.stream_timeouts, Mapping):
            object.__setattr__(self, "stream_timeouts", tuple(self.stream_timeouts.items()))
        if not isinstance(self.limits, LimitsConfig):
            raise ConfigError("must be a LimitsConfig", source="SupervisorConfig", field="limits")
        _positive(self, "engage_max_speed", "max_sigma_xy", "max_sigma_yaw", "max_sigma_v", "plan_max_age_s",
                  "steer_torque_on", "brake_pedal_on", "throttle_pedal_on", "soft_stop_decel",
                  "emergency_decel", "sweep_step_m", "sweep_max_m")
        _non_negative(self, "plan_future_tolerance_s", "steer_torque_off", "brake_pedal_off",
                      "throttle_pedal_off", "soft_stop_hold_s", "hold_brake", "reaction_s", "stop_margin_m",
                      "footprint_margin_m", "clear_hysteresis_m", "sweep_extra_m")
        for on, off in (("steer_torque_on", "steer_torque_off"), ("brake_pedal_on", "brake_pedal_off"),
                        ("throttle_pedal_on", "throttle_pedal_off")):
            if not getattr(self, off) < getattr(self, on):
                raise ConfigError(f"must be below {on} (hysteresis)", source="SupervisorConfig", field=off)
        for name in ("brake_pedal_on", "throttle_pedal_on", "hold_brake"):
            if getattr(self, name) > 1.0:
                raise ConfigError("must be in [0, 1]", source="SupervisorConfig", field=name)
        for item in self.stream_timeouts:
            ok = (isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)
                  and isinstance(item[1], (int, float)) and math.isfinite(item[1]) and item[1] > 0)
            if not ok:
                raise ConfigError(f"each entry must be (stream name, positive timeout s), got {item!r}",
                                  source="SupervisorConfig", field="stream_timeouts")
        for m in self.ultrasonic_mounts or ():
            if not (isinstance(m, UltrasonicMount) and all(math.isfinite(v) for v in (m.x, m.y, m.yaw))):
                raise ConfigError(f"each mount must be a finite UltrasonicMount, got {m!r}",
                                  source="SupervisorConfig", field="ultrasonic_mounts")


@dataclass(frozen=True)
class SupervisorInputs:
    """Everything the supervisor judges in one tick. Only `t` is required; every default is the safe
    'nothing known' value (no state, no plan, no streams: autonomy cannot engage)."""

    t: float                                   # time of this tick (the bundle's), s
    ego: EgoState | None = None                # the EKF's state, covariance included
    driver_command: Command | None = None      # the person's command (keyboard), None if none
    driver_brake: bool = False                 # brake key / brake switch this tick
    driver_steer: bool = False                 # steering key this tick
    driver_throttle: bool = False              # throttle key this tick
    driver_gear: bool = False                  # gear key this tick
    brake_pedal: float | None = None           # raw pedal / torque on the real car; hysteresis inside
    steer_torque: float | None = None          # EPS driver torque, N m (sign ignored)
    throttle_pedal: float | None = None
    engage_request: bool = False               # the engage toggle is pressed (level: acts on its rising edge)
    auto_command: Command | None = None        # the autonomous driver's command (MPC output)
    plan_t: float | None = None                # time of the plan the MPC tracks (None: no plan yet)
    plan_points: np.ndarray | None = None      # (N, 2) that plan in the CURRENT ego frame, m
    mpc_status: str = MpcStatus.OK             # MpcStatus (or its value); anything else counts as failed
    stream_times: Mapping[str, float] = field(default_factory=dict)   # last sample time per stream
    faults: tuple[str, ...] = ()               # e.g. from the CAN integrity layer: "counter:EPS_STATUS"
    ultrasonic_ranges: tuple[float, ...] = ()  # latest ranges, one per mount, m; inf where no echo


@dataclass(frozen=True)
class SupervisorEvent:
    """A mode change, a refusal, a takeover or a trigger. `kind` is one of KINDS."""

    t: float
    kind: str
    from_mode: Mode
    to_mode: Mode
    reasons: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "from": self.from_mode.value, "to": self.to_mode.value,
                "reasons": list(self.reasons)}


KINDS = ("engage", "engage_refused", "disengage", "takeover", "override_end", "soft_stop", "soft_stop_done",
         "handback", "emergency_stop", "emergency_clear", "fault")


@dataclass(frozen=True)
class SupervisorOutput:
    mode: Mode                                 # the mode after this tick
    command: Command                           # the one command for vehicle.write(), limited and finite
    source: str                                # driver | autonomy | soft_stop | emergency | hold
    reasons: tuple[str, ...]                   # why the supervisor is in this mode (its entry reasons)
    events: tuple[SupervisorEvent, ...]        # what happened this tick
    collision_distance_m: float = math.inf     # free path ahead along the motion (and plan), m
    stopping_distance_m: float = 0.0           # what the emergency brake compares it with, m


# --- geometry helpers (pure, also used by tests and the HUD) ---------------------------------------

def stopping_distance(speed: float, decel: float, reaction_s: float, margin: float) -> float:
    """Distance travelled before the car stands still when braking at `decel` after `reaction_s`, plus
    `margin`: v^2 / (2 decel) + |v| reaction_s + margin."""
    v = abs(speed)
    return v * v / (2.0 * decel) + v * reaction_s + margin


def echo_points(ranges, mounts) -> np.ndarray:
    """(M, 2) ego-frame points of the echoes along each sensor's boresight; sensors with no echo (inf),
    a non-finite or negative range, or no mount are left out."""
    pts = [(m.x + r * math.cos(m.yaw), m.y + r * math.sin(m.yaw))
           for r, m in zip(ranges, mounts) if math.isfinite(r) and r >= 0.0]
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def arc_poses(wheel_angle: float, direction: int, length: float, step: float,
              wheelbase: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K, 3) of the rear axle, ego frame, along the arc the car drives with its wheels held at
    `wheel_angle`, `direction` +1 forward / -1 reverse, out to `length` m of travel; and their arc
    lengths (K,)."""
    s = np.arange(0.0, length + step, step)
    kappa = math.tan(wheel_angle) / wheelbase
    d = direction * s
    yaw = kappa * d
    poses = np.empty((len(s), 3))                 # filled column by column: np.stack costs more
    if abs(kappa) < 1e-9:
        poses[:, 0], poses[:, 1] = d, 0.0
    else:
        poses[:, 0], poses[:, 1] = np.sin(yaw) / kappa, (1.0 - np.cos(yaw)) / kappa
    poses[:, 2] = yaw
    return poses, s


def path_poses(points: np.ndarray, length: float, step: float, *, min_segment: float = 0.05,
               smooth: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K, 3) and arc lengths (K,) along a path of (N, 2) ego-frame points, starting at the car
    (the origin, yaw 0), resampled every `step` m out to `length` m.

    The car's heading follows the path: points closer than `min_segment` to the last one kept are
    dropped, each segment gives a heading (a segment pointing backwards relative to the heading so far is
    driven in reverse: a cusp keeps the car's heading; the first segment, from the car to the plan, takes
    the car's own heading), and the headings are averaged over `smooth` m of path, weighted by length, so
    that a few centimetres of noise or cross-track offset on closely spaced points (a plan's points are
    often ~0.1 m apart) do not swing a 4.7 m car's nose sideways.

    Runs every tick on a plan of ~60 points of which the sweep (about a metre) needs a handful, so it
    walks the path in plain floats and stops at the last segment an average can reach; each average
    visits only the segments around its own (the middles increase along the path)."""
    xs, ys = [0.0], [0.0]                       # kept points
    dxs: list[float] = []                       # segments (from each kept point to the next) ...
    dys: list[float] = []
    lens: list[float] = []
    starts: list[float] = []                    # ... the arc length where each starts, its heading
    yaws: list[float] = []
    s_end = 0.0                                 # arc length at the last kept point
    cut = math.inf                              # no segment starting beyond this enters any average
    yaw = lx = ly = 0.0
    for px, py in np.asarray(points, dtype=float).reshape(-1, 2).tolist():
        if s_end > cut:
            break
        dx, dy = px - lx, py - ly
        d = math.hypot(dx, dy)
        if d < min_segment:
            continue
        if lens:
            ang = math.atan2(dy, dx)
            car = ang if math.cos(ang - yaw) >= 0.0 else ang + math.pi
            yaw = yaw + wrap_angle(car - yaw)   # unwrapped, continuous along the path
        # the first segment, from the car to the plan, is mostly cross-track offset, and the car's
        # heading there is known (0 in its own frame): yaw is still 0 for it
        yaws.append(yaw)
        dxs.append(dx)
        dys.append(dy)
        lens.append(d)
        starts.append(s_end)
        xs.append(px)
        ys.append(py)
        lx, ly = px, py
        s_end += d
        if s_end >= length and cut == math.inf:
            # the resampling stops within this segment; averages reach 0.5 * smooth past its middle
            cut = s_end + 0.5 * smooth
    mids = [a + 0.5 * d for a, d in zip(starts, lens)]
    weighted = [d * y for d, y in zip(lens, yaws)]
    poses, ss = [0.0, 0.0, 0.0], [0.0]          # poses flat: x, y, heading of each
    half = 0.5 * smooth
    n = len(lens)
    lo = 0                                      # segments before lo lie more than `half` behind
    for j in range(n):
        mj = mids[j]
        while lo < j and mids[lo] - mj < -half:
            lo += 1
        num = den = 0.0
        for k in range(lo, n):                  # from lo on, every middle is at least -half away
            if mids[k] - mj > half:
                break                           # and so are all the later ones
            num += weighted[k]
            den += lens[k]
        heading = num / den
        s0, d, dx, dy, x0, y0 = starts[j], lens[j], dxs[j], dys[j], xs[j], ys[j]
        reach = min(1.0, (length - s0) / d)                 # the part of this segment within `length`
        k = max(int(math.ceil(reach * d / step)), 1)
        for i in range(1, k + 1):
            f = reach * i / k
            poses += (x0 + f * dx, y0 + f * dy, heading)
            ss.append(s0 + f * d)
        if s0 + d >= length:
            break
    return np.array(poses, dtype=float).reshape(-1, 3), np.array(ss, dtype=float)


def first_contact(poses: np.ndarray, s: np.ndarray, obstacles: np.ndarray, params: VehicleParams,
                  margin: float) -> float:
    """Free travel (m) along the poses before the car's footprint, grown by `margin`, first contains an
    obstacle point: the arc length of the last pose before the first contact (0 if the car already
    touches one), inf if no pose does."""
    return _first_contacts([(poses, s)], obstacles, params, margin)[0]


def _first_contacts(sweeps: list[tuple[np.ndarray, np.ndarray]], obstacles: np.ndarray, params: VehicleParams,
                    margin: float) -> list[float]:
    """first_contact for each (poses, s) of `sweeps`, with one footprint test over all their poses: on a
    few dozen poses the cost is numpy's per-call overhead, not the arithmetic (which is per pose, the
    same whichever sweep a pose belongs to)."""
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 2)
    counts = [len(poses) for poses, _ in sweeps]
    if len(obstacles) == 0 or not any(counts):
        return [math.inf] * len(sweeps)
    poses = sweeps[0][0] if len(sweeps) == 1 else np.concatenate([p for p, _ in sweeps])
    yaw = poses[:, 2:3]                                      # (K, 1): broadcasts against (M,)
    c, sn = np.cos(yaw), np.sin(yaw)
    dx = obstacles[:, 0] - poses[:, 0:1]
    dy = obstacles[:, 1] - poses[:, 1:2]
    lx, ly = c * dx + sn * dy, c * dy - sn * dx             # c dy - s dx: the same IEEE result as -s dx + c dy
    front = params.length - params.rear_overhang + margin
    inside = (lx >= -params.rear_overhang - margin) & (lx <= front) & (np.abs(ly) <= 0.5 * params.width + margin)
    hit = inside.any(axis=1).tolist()
    out, start = [], 0
    for (_, s), n in zip(sweeps, counts):
        try:
            k = hit.index(True, start, start + n) - start          # this sweep's first pose in contact
        except ValueError:
            out.append(math.inf)
        else:
            out.append(float(s[k - 1]) if k > 0 else 0.0)
        start += n
    return out


def collision_ahead_m(obstacles: np.ndarray, params: VehicleParams, *, direction: int, wheel_angle: float,
                      length: float, step: float = 0.05, margin: float = 0.05,
                      plan_points: np.ndarray | None = None) -> tuple[float, float]:
    """Free travel before a collision with `obstacles` (ego-frame points): (along the arc of the current
    wheel angle in `direction`, along `plan_points` if given, else inf). `direction` 0 means the car
    cannot move: nothing ahead on the arc."""
    sweeps, which = [], []
    if direction != 0:
        sweeps.append(arc_poses(wheel_angle, direction, length, step, params.wheelbase))
        which.append("arc")
    if plan_points is not None and len(plan_points):
        sweeps.append(path_poses(plan_points, length, step))
        which.append("plan")
    free = dict(zip(which, _first_contacts(sweeps, obstacles, params, margin)))
    return free.get("arc", math.inf), free.get("plan", math.inf)


def reexpress_points(points: np.ndarray, pose_then: Pose2, pose_now: Pose2) -> np.ndarray:
    """(N, 2) points given in the ego frame at `pose_then` (world), expressed in the ego frame at
    `pose_now`: how a plan made at an earlier pose is handed to the supervisor."""
    return pose_now.inverse_transform_points(pose_then.transform_points(points))


# --- the supervisor ---------------------------------------------------------------------------------

_EGO_FIELDS = ("x", "y", "yaw", "v", "yaw_rate", "accel", "steering_wheel_angle", "wheel_angle", "throttle",
               "brake")
_ego_fields = operator.attrgetter(*_EGO_FIELDS)


def _finite(v) -> bool:
    try:
        return math.isfinite(v)
    except TypeError:
        return False


def _all_finite(values) -> bool:
    try:
        return all(map(math.isfinite, values))
    except TypeError:
        return False


def _cmd_finite(c: Command) -> bool:
    return _finite(c.steering_wheel_angle) and _finite(c.throttle) and _finite(c.brake)


class Supervisor:
    """One per drive (call `reset()` when an episode restarts). `step()` once per control tick."""

    def __init__(self, config: SupervisorConfig | None = None, params: VehicleParams | None = None):
        self.config = config if config is not None else SupervisorConfig()
        self.params = params if params is not None else VehicleParams()
        cfg, p = self.config, self.params
        for name in ("emergency_decel", "soft_stop_decel"):
            if getattr(cfg, name) > p.max_decel:
                raise ConfigError(f"exceeds the car's max_decel {p.max_decel}", source="SupervisorConfig",
                                  field=name)
        self.mounts = cfg.ultrasonic_mounts if cfg.ultrasonic_mounts is not None else default_ultrasonic_mounts(p)
        self.reset()

    def reset(self) -> None:
        self.mode = Mode.MANUAL
        self.reasons: tuple[str, ...] = ("initial",)
        self._prev: Command | None = None
        self._prev_t: float | None = None
        self._engage_prev = False
        self._hyst = {"brake": False, "steer": False, "throttle": False}
        self._still_since: float | None = None
        self._faults: frozenset[str] = frozenset()
        self._events: list[SupervisorEvent] = []

    # --- checks --------------------------------------------------------------------------------------

    def _hysteresis(self, name: str, value, on: float, off: float) -> bool:
        if value is None:
            self._hyst[name] = False
        elif _finite(value):
            v = abs(value)
            self._hyst[name] = v >= on if not self._hyst[name] else v >= off
        return self._hyst[name]                # non-finite: keep the last state (and it is a watchdog)

    def _driver_inputs(self, inp: SupervisorInputs) -> dict[str, bool]:
        cfg = self.config
        return {"brake": bool(inp.driver_brake) | self._hysteresis("brake", inp.brake_pedal, cfg.brake_pedal_on,
                                                                   cfg.brake_pedal_off),
                "steer": bool(inp.driver_steer) | self._hysteresis("steer", inp.steer_torque, cfg.steer_torque_on,
                                                                   cfg.steer_torque_off),
                "throttle": bool(inp.driver_throttle) | self._hysteresis("throttle", inp.throttle_pedal,
                                                                         cfg.throttle_pedal_on,
                                                                         cfg.throttle_pedal_off),
                "gear": bool(inp.driver_gear)}

    @staticmethod
    def _non_finite(inp: SupervisorInputs) -> list[str]:
        bad = [] if _finite(inp.t) else ["t"]
        ego = inp.ego
        if ego is not None:
            if not _all_finite(_ego_fields(ego)):        # the common case in one pass; else which ones
                bad += [f"ego.{n}" for n in _EGO_FIELDS if not _finite(getattr(ego, n))]
            if ego.cov is not None and not np.isfinite(np.asarray(ego.cov, dtype=float)).all():
                bad.append("ego.cov")
        for name in ("driver_command", "auto_command"):
            c = getattr(inp, name)
            if c is not None and not _cmd_finite(c):
                bad.append(name)
        for name in ("brake_pedal", "steer_torque", "throttle_pedal", "plan_t"):
            v = getattr(inp, name)
            if v is not None and not _finite(v):
                bad.append(name)
        if inp.plan_points is not None and not np.isfinite(np.asarray(inp.plan_points, dtype=float)).all():
            bad.append("plan_points")
        bad += [f"stream_times.{k}" for k, v in inp.stream_times.items() if not _finite(v)]
        if any(math.isnan(r) or r == -math.inf for r in inp.ultrasonic_ranges):
            bad.append("ultrasonic_ranges")
        return ["non_finite:" + b for b in bad]

    def _ekf_problems(self, ego: EgoState) -> list[str]:
        cfg = self.config
        if ego.cov is None or not ego.cov_labels:
            return ["ekf_no_covariance"] if cfg.require_covariance else []
        cov, labels = np.asarray(ego.cov, dtype=float), ego.cov_labels
        if cov.ndim != 2 or cov.shape[0] < len(labels) or cov.shape[1] < len(labels):
            return ["ekf_covariance_shape"]
        var = dict(zip(labels, cov.diagonal().tolist()))
        out = []
        if "x" in var and "y" in var and not math.sqrt(max(var["x"], 0.0) + max(var["y"], 0.0)) <= cfg.max_sigma_xy:
            out.append("ekf_uncertain:xy")
        if "yaw" in var and not math.sqrt(max(var["yaw"], 0.0)) <= cfg.max_sigma_yaw:
            out.append("ekf_uncertain:yaw")
        if "v" in var and not math.sqrt(max(var["v"], 0.0)) <= cfg.max_sigma_v:
            out.append("ekf_uncertain:v")
        return out

    def _autonomy_problems(self, inp: SupervisorInputs, t: float, non_finite: list[str]) -> list[str]:
        """Everything that forbids autonomy now: refuses an engage request, soft-stops an engaged car."""
        cfg = self.config
        out = [] if inp.ego is not None else ["no_state"]
        if inp.ego is not None:
            out += self._ekf_problems(inp.ego)
        for name, timeout in cfg.stream_timeouts:
            last = inp.stream_times.get(name)
            if last is None or not t - last <= timeout:
                out.append(f"sensor_timeout:{name}")
        out += [f"fault:{f}" for f in inp.faults]
        out += non_finite
        if inp.plan_t is None:
            out.append("no_plan")
        elif not -cfg.plan_future_tolerance_s <= t - inp.plan_t <= cfg.plan_max_age_s:
            out.append("plan_stale")
        if inp.plan_points is not None and not self._plan_shape_ok(inp.plan_points):
            out.append("plan_points_shape")
        if inp.mpc_status not in (MpcStatus.OK, MpcStatus.FALLBACK):
            out.append("mpc_failed")
        if inp.auto_command is None:
            out.append("no_autonomous_command")
        if inp.ultrasonic_ranges and len(inp.ultrasonic_ranges) != len(self.mounts):
            out.append("ultrasonic_count_mismatch")
        return list(dict.fromkeys(out))

    @staticmethod
    def _plan_shape_ok(points) -> bool:
        a = np.asarray(points)
        return a.ndim == 2 and a.shape[1] == 2

    def _gear_to_move_in(self, inp: SupervisorInputs, ego: EgoState, mode: Mode) -> Gear:
        """At standstill the car moves off in the gear about to be sent, not the one reported: a shift is
        reported a tick late, and judging by the reported gear would stop a reversal away from the very
        obstacle the car faces. That is the gear the mode's source asks for, else the one last sent."""
        source = {Mode.ENGAGED: inp.auto_command, Mode.MANUAL: inp.driver_command,
                  Mode.OVERRIDING: inp.driver_command}.get(mode)
        if source is not None and isinstance(source.gear, Gear):
            return source.gear
        return self._prev.gear if self._prev is not None else ego.gear

    def _emergency(self, inp: SupervisorInputs, ego: EgoState | None, mode: Mode,
                   plan_ok: bool) -> tuple[list[str], bool, float, float]:
        """(trigger reasons, clear, free distance, stopping distance). Needs a finite state: without one
        nothing is known about the motion (and autonomy is soft-stopped by its watchdog). `plan_ok`: the
        plan points are given, finite and of shape (N, 2)."""
        cfg, p = self.config, self.params
        if ego is None or not all(_finite(getattr(ego, n)) for n in ("v", "wheel_angle")):
            return [], False, math.inf, 0.0
        stop = stopping_distance(ego.v, cfg.emergency_decel, cfg.reaction_s, cfg.stop_margin_m)
        direction = (self._gear_to_move_in(inp, ego, mode).direction if abs(ego.v) < cfg.limits.standstill_speed
                     else (1 if ego.v > 0 else -1))
        plan = inp.plan_points if mode == Mode.ENGAGED and plan_ok else None
        obstacles = echo_points(inp.ultrasonic_ranges, self.mounts)
        arc, along_plan = collision_ahead_m(obstacles, p, direction=direction, wheel_angle=ego.wheel_angle,
                                            length=min(stop + cfg.clear_hysteresis_m + cfg.sweep_extra_m,
                                                       cfg.sweep_max_m),
                                            step=cfg.sweep_step_m, margin=cfg.footprint_margin_m,
                                            plan_points=plan)
        free = min(arc, along_plan)
        reasons = (["obstacle_ahead"] if arc <= stop else []) + (["plan_collision"] if along_plan <= stop else [])
        if mode in (Mode.MANUAL, Mode.OVERRIDING) and not cfg.emergency_in_manual:
            reasons = []
        return reasons, free > stop + cfg.clear_hysteresis_m, free, stop

    # --- the tick ------------------------------------------------------------------------------------

    def _go(self, t: float, to: Mode, kind: str, reasons) -> None:
        reasons = tuple(reasons)
        self._events.append(SupervisorEvent(t, kind, self.mode, to, reasons))
        if to != self.mode:
            self.mode, self.reasons = to, reasons
            self._still_since = None

    def step(self, inp: SupervisorInputs) -> SupervisorOutput:
        cfg = self.config
        self._events = []
        prev_t = self._prev_t
        t = inp.t if _finite(inp.t) else (prev_t + cfg.limits.nominal_dt if prev_t is not None else 0.0)
        dt = t - prev_t if prev_t is not None else cfg.limits.nominal_dt
        ego = inp.ego
        speed = ego.v if ego is not None and _finite(ego.v) else math.nan
        still = abs(speed) < cfg.limits.standstill_speed          # False when the speed is unknown
        drv = self._driver_inputs(inp)
        touched = [k for k, v in drv.items() if v]
        edge = bool(inp.engage_request) and not self._engage_prev
        self._engage_prev = bool(inp.engage_request)
        non_finite = self._non_finite(inp)
        problems = self._autonomy_problems(inp, t, non_finite)

        faults = frozenset(inp.faults)
        if faults - self._faults:
            self._go(t, self.mode, "fault", sorted(faults - self._faults))
        self._faults = faults

        # 1. Emergency: in every mode, before anything else.
        # The plan's checks were made just above (a failed one is a watchdog reason): not twice.
        plan_ok = (inp.plan_points is not None and "non_finite:plan_points" not in non_finite
                   and "plan_points_shape" not in problems)
        trig, clear, free, stop = self._emergency(inp, ego, self.mode, plan_ok)
        if trig and self.mode != Mode.EMERGENCY_STOP:
            self._go(t, Mode.EMERGENCY_STOP, "emergency_stop", trig)
        elif self.mode == Mode.EMERGENCY_STOP and not trig and clear and still:
            self._go(t, Mode.MANUAL, "emergency_clear", ["standstill", "clear"])

        # 2. The person, the toggle and the watchdogs, by mode.
        if self.mode == Mode.ENGAGED:
            if drv["brake"] or drv["gear"]:
                self._go(t, Mode.MANUAL, "takeover", [f"driver_{k}" for k in touched])
            elif drv["steer"] or drv["throttle"]:
                self._go(t, Mode.OVERRIDING, "takeover", [f"driver_{k}" for k in touched])
            elif edge:
                self._go(t, Mode.MANUAL, "disengage", ["driver_toggle"])
                edge = False
            elif problems:
                self._go(t, Mode.SOFT_STOP, "soft_stop", problems)
        elif self.mode == Mode.OVERRIDING:
            if drv["brake"] or drv["gear"]:
                self._go(t, Mode.MANUAL, "takeover", [f"driver_{k}" for k in touched])
            elif not (drv["steer"] or drv["throttle"]):
                self._go(t, Mode.MANUAL, "override_end", ["driver_input_ended"])
        elif self.mode == Mode.SOFT_STOP:
            if touched or edge:
                self._go(t, Mode.MANUAL, "handback", [f"driver_{k}" for k in touched] + (["driver_toggle"] if edge else []))
                edge = False
            elif still:
                if self._still_since is None:
                    self._still_since = t
                if t - self._still_since >= cfg.soft_stop_hold_s:
                    self._go(t, Mode.MANUAL, "soft_stop_done", ["standstill"])
            else:
                self._still_since = None

        # 3. An engage request (fresh toggle) in any other mode.
        if edge:
            refuse = list(problems)
            if ego is not None and not abs(speed) <= cfg.engage_max_speed:
                refuse.append("speed_too_high")
            refuse += [f"driver_input:{k}" for k in touched]
            if self.mode == Mode.EMERGENCY_STOP:
                refuse.append("emergency_stop")
            if refuse:
                self._go(t, self.mode, "engage_refused", refuse)
            else:
                self._go(t, Mode.ENGAGED, "engage", ["driver_toggle"])

        # 4. The command.
        cmd, source = self._command(inp, drv, still)
        gear_now = ego.gear if ego is not None else (self._prev.gear if self._prev is not None else cmd.gear)
        steer_ref = ego.steering_wheel_angle if ego is not None and _finite(ego.steering_wheel_angle) else None
        out = limit_command(self.params, cmd, speed=speed, current_gear=gear_now, prev=self._prev, dt=dt,
                            source=source, config=cfg.limits, steer_ref=steer_ref)
        self._prev, self._prev_t = out, t
        return SupervisorOutput(self.mode, out, source, self.reasons, tuple(self._events), free, stop)

    def _command(self, inp: SupervisorInputs, drv: dict[str, bool], still: bool) -> tuple[Command, str]:
        cfg, p, ego, prev = self.config, self.params, inp.ego, self._prev
        if ego is not None and _finite(ego.steering_wheel_angle):
            sw_hold = ego.steering_wheel_angle
        else:
            sw_hold = prev.steering_wheel_angle if prev is not None else 0.0
        # Hold the gear last sent, not the reported one: the report lags a shift by a tick, and holding it
        # would undo the shift (and flip the car between D and R every tick while it stands braked).
        gear = prev.gear if prev is not None else (ego.gear if ego is not None else Gear.P)
        hold = Command(sw_hold, 0.0, cfg.hold_brake, gear)
        person = inp.driver_command
        if self.mode in (Mode.MANUAL, Mode.OVERRIDING):
            return (person, SOURCE_DRIVER) if person is not None else (hold, SOURCE_HOLD)
        if self.mode == Mode.ENGAGED:
            # Engaged after this tick's checks means no problem was found: the autonomous command exists
            # and is finite (a missing or non-finite one is a watchdog reason, which soft-stops).
            return inp.auto_command, SOURCE_AUTONOMY
        if self.mode == Mode.SOFT_STOP:
            brake = cfg.hold_brake if still else min((cfg.soft_stop_decel + p.creep_accel) / p.max_decel, 1.0)
            return Command(sw_hold, 0.0, brake, gear), SOURCE_SOFT_STOP
        # EMERGENCY_STOP: full brake; the person may still steer, and shift at standstill.
        sw = person.steering_wheel_angle if person is not None and drv["steer"] else sw_hold
        if person is not None and drv["gear"] and still:
            gear = person.gear
        return Command(sw, 0.0, 1.0, gear), SOURCE_EMERGENCY
