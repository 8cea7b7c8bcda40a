"""Command limits: every command that reaches the car is clamped to what the car can do, and gear
changes are refused unless the car stands still.

Two layers:

- `clamp_command` is static (one command, no history): steering to the lock, pedals to [0, 1], non-finite
  values to full brake, gear changes only at standstill, brake wins over throttle. The drive loop calls it
  today; the supervisor calls it as the first step of `limit_command`.
- `limit_command` adds what needs the previous command and the time step: steering-wheel rate (the
  actuator's), a throttle cap (acceleration) and throttle rise rate (jerk), brake rise/release rates for
  commands the car generates itself (autonomy, soft stop: jerk), and the speed limit in the lot.

  A person's brake and the emergency brake are never rate-limited on the way up (braking harder is never
  made slower), and cutting the throttle is never delayed: the rate limits only slow what adds energy or
  what the car does on its own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from parkpilot.errors import ConfigError
from parkpilot.types import Command, Gear, VehicleParams

# Who produced the command being limited (decides which rate limits apply).
SOURCE_DRIVER = "driver"          # the person (keyboard, or pedals/wheel on the real car)
SOURCE_AUTONOMY = "autonomy"      # the policy / expert through the MPC
SOURCE_SOFT_STOP = "soft_stop"    # the supervisor's controlled stop
SOURCE_EMERGENCY = "emergency"    # the supervisor's emergency brake
SOURCE_HOLD = "hold"              # the supervisor's hold (no command available)
SOURCES = (SOURCE_DRIVER, SOURCE_AUTONOMY, SOURCE_SOFT_STOP, SOURCE_EMERGENCY, SOURCE_HOLD)
_BRAKE_RATE_LIMITED = (SOURCE_AUTONOMY, SOURCE_SOFT_STOP)


@dataclass(frozen=True)
class LimitsConfig:
    """Limits applied to every command. Pedals are fractions in [0, 1]; rates are per second.

    With VehicleParams' defaults (max_accel 3 m/s^2, max_decel 8 m/s^2): throttle 0.6 is ~1.8 m/s^2 from
    standstill; a throttle rise of 2/s is a jerk of ~6 m/s^3; a brake rate of 3/s is ~24 m/s^3 (loose: it
    exists to stop step commands from the autonomy, not to shape the MPC's own smooth profile)."""

    standstill_speed: float = 0.05       # m/s; gear changes only below this
    max_steer_rate: float | None = None  # steering-wheel rad/s; None: params.max_wheel_rate * steering_ratio
    max_throttle: float = 0.6            # throttle cap (acceleration limit), every source
    throttle_rise_rate: float = 2.0      # throttle increase per second (jerk), every source
    brake_rise_rate: float = 3.0         # brake increase per second, autonomy and soft stop only
    brake_release_rate: float = 3.0      # brake decrease per second, autonomy and soft stop only
    max_speed_forward: float = 6.0       # m/s (21.6 km/h): in the lot; above it the throttle is cut
    max_speed_reverse: float = 2.5       # m/s
    overspeed_margin: float = 0.5        # m/s beyond the limit at which the brake is applied ...
    overspeed_brake: float = 0.15        # ... at least this much
    max_dt: float = 0.1                  # s: a stall never turns into a jump of the wheel or the pedals
    nominal_dt: float = 0.02             # s: the step assumed when the time step is unknown

    def __post_init__(self):
        _positive(self, "standstill_speed", "max_throttle", "throttle_rise_rate", "brake_rise_rate",
                  "brake_release_rate", "max_speed_forward", "max_speed_reverse", "max_dt", "nominal_dt")
        _non_negative(self, "overspeed_margin", "overspeed_brake")
        if self.max_steer_rate is not None:
            _positive(self, "max_steer_rate")
        for name in ("max_throttle", "overspeed_brake"):
            if getattr(self, name) > 1.0:
                raise ConfigError("must be in [0, 1]", source="LimitsConfig", field=name)

    def steer_rate(self, params: VehicleParams) -> float:
        """Steering-wheel rate limit, rad/s."""
        if self.max_steer_rate is not None:
            return self.max_steer_rate
        return params.max_wheel_rate * params.steering_ratio


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive(obj, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (_finite_number(v) and v > 0):
            raise ConfigError(f"must be a positive finite number, got {v!r}", source=type(obj).__name__,
                              field=name)


def _non_negative(obj, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (_finite_number(v) and v >= 0):
            raise ConfigError(f"must be a non-negative finite number, got {v!r}", source=type(obj).__name__,
                              field=name)


def clamp_command(params: VehicleParams, cmd: Command, speed: float, current_gear,
                  config: LimitsConfig = LimitsConfig()) -> Command:
    """Clamp steering to the lock, pedals to [0, 1]; a non-finite value means full brake. A gear change
    requested while moving is replaced by the current gear and full brake (the driver wants the car to
    stop to shift). A non-finite speed counts as moving."""
    sw, th, br = cmd.steering_wheel_angle, cmd.throttle, cmd.brake
    if not (math.isfinite(sw) and math.isfinite(th) and math.isfinite(br)):
        return Command(0.0, 0.0, 1.0, current_gear)
    lim = params.max_steering_wheel_angle
    sw = min(max(sw, -lim), lim)
    th = min(max(th, 0.0), 1.0)
    br = min(max(br, 0.0), 1.0)
    gear = cmd.gear
    if gear != current_gear and not abs(speed) < config.standstill_speed:
        gear, th, br = current_gear, 0.0, max(br, 0.5)
    if br > 0.0 and th > 0.0:
        th = 0.0                          # brake wins over throttle, as in a real car's brake override
    return Command(sw, th, br, gear)


def limit_command(params: VehicleParams, cmd: Command, *, speed: float, current_gear: Gear,
                  prev: Command | None, dt: float, source: str,
                  config: LimitsConfig = LimitsConfig(), steer_ref: float | None = None) -> Command:
    """`clamp_command`, then the speed limit, the throttle cap and the rate limits against `prev` (the
    command sent one step `dt` ago; None on the first tick, when `steer_ref`, e.g. the measured steering
    wheel, anchors the steering rate if given). `speed` is the signed speed (non-finite: unknown, counts
    as moving). The result is always finite and within every limit of `config`."""
    if source not in SOURCES:
        raise ValueError(f"unknown command source {source!r}")
    c = clamp_command(params, cmd, speed, current_gear, config)
    sw, th, br, gear = c.steering_wheel_angle, c.throttle, c.brake, c.gear
    if not (math.isfinite(dt) and dt >= 0.0):
        dt = config.nominal_dt
    dt = min(dt, config.max_dt)
    th = min(th, config.max_throttle)
    if math.isfinite(speed):
        limit = config.max_speed_forward if speed >= 0.0 else config.max_speed_reverse
        if abs(speed) >= limit:
            th = 0.0
        if abs(speed) >= limit + config.overspeed_margin:
            br = max(br, config.overspeed_brake)
    ref = prev.steering_wheel_angle if prev is not None else steer_ref
    if ref is not None and math.isfinite(ref):
        step = config.steer_rate(params) * dt
        sw = min(max(sw, ref - step), ref + step)
    if prev is not None:
        th = min(th, prev.throttle + config.throttle_rise_rate * dt)
        if source in _BRAKE_RATE_LIMITED:
            br = min(max(br, prev.brake - config.brake_release_rate * dt), prev.brake + config.brake_rise_rate * dt)
    if br > 0.0 and th > 0.0:
        th = 0.0
    lim = params.max_steering_wheel_angle
    sw = min(max(sw, -lim), lim)
    return Command(sw, max(th, 0.0), min(max(br, 0.0), 1.0), gear)
