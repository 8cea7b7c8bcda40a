"""Command limits: every command that reaches the car is clamped to what the car can do, and gear
changes are refused unless the car stands still."""
from __future__ import annotations

import math
from dataclasses import dataclass

from parkpilot.types import Command, VehicleParams


@dataclass(frozen=True)
class LimitsConfig:
    standstill_speed: float = 0.05       # m/s; gear changes only below this


def clamp_command(params: VehicleParams, cmd: Command, speed: float, current_gear,
                  config: LimitsConfig = LimitsConfig()) -> Command:
    """Clamp steering to the lock, pedals to [0, 1]; a non-finite value means full brake. A gear change
    requested while moving is replaced by the current gear and full brake (the driver wants the car to
    stop to shift)."""
    sw, th, br = cmd.steering_wheel_angle, cmd.throttle, cmd.brake
    if not (math.isfinite(sw) and math.isfinite(th) and math.isfinite(br)):
        return Command(0.0, 0.0, 1.0, current_gear)
    lim = params.max_steering_wheel_angle
    sw = min(max(sw, -lim), lim)
    th = min(max(th, 0.0), 1.0)
    br = min(max(br, 0.0), 1.0)
    gear = cmd.gear
    if gear != current_gear and abs(speed) >= config.standstill_speed:
        gear, th, br = current_gear, 0.0, max(br, 0.5)
    if br > 0.0 and th > 0.0:
        th = 0.0                          # brake wins over throttle, as in a real car's brake override
    return Command(sw, th, br, gear)
