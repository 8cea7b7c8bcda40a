"""Ego vehicle dynamics: a kinematic bicycle (rear-axle reference) driven by the actuators a real car has.

Steering: steering-wheel angle / ratio -> road-wheel target, first-order lag, rate limit, lock limit.
Longitudinal: throttle -> drive acceleration (lagged powertrain, idle creep in D/R), brake -> deceleration,
rolling resistance and drag; brakes and resistance never reverse the direction of travel. Gear changes
take effect only at standstill. Pure Python float arithmetic: bit-for-bit deterministic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from parkpilot.types import Command, Gear, VehicleParams

STANDSTILL_SPEED = 0.05   # m/s: below this the car counts as stopped (gear changes allowed)


@dataclass
class VehicleState:
    """Mutable integration state (the simulator's truth)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    v: float = 0.0
    accel: float = 0.0
    wheel_angle: float = 0.0
    drive_accel: float = 0.0            # lagged powertrain output, signed
    gear: Gear = Gear.P
    steering_wheel_cmd: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    def copy(self) -> "VehicleState":
        return VehicleState(self.x, self.y, self.yaw, self.v, self.accel, self.wheel_angle,
                            self.drive_accel, self.gear, self.steering_wheel_cmd, self.throttle, self.brake)

    @property
    def yaw_rate_factor(self) -> float:
        return math.tan(self.wheel_angle)


def drive_acceleration(p: VehicleParams, throttle: float, v: float, gear: Gear) -> float:
    """Steady-state powertrain acceleration (signed along the car's x) for a throttle, speed and gear.
    Idle creep fades out as the car approaches `creep_speed` in the gear's direction."""
    d = gear.direction
    if d == 0:
        return 0.0
    creep = p.creep_accel * min(max(1.0 - d * v / p.creep_speed, 0.0), 1.0)
    vmax = p.max_speed_forward if d > 0 else p.max_speed_reverse
    fade = min(max(1.0 - d * v / vmax, 0.0), 1.0)   # no more drive at the gear's top speed
    return d * (throttle * p.max_accel * fade + creep)


def resistive_deceleration(p: VehicleParams, brake: float, v: float) -> float:
    """Magnitude of all forces opposing motion (brake, rolling resistance, drag), m/s^2."""
    return brake * p.max_decel + p.rolling_resistance + p.drag_coeff * v * v


class VehicleDynamics:
    def __init__(self, params: VehicleParams | None = None):
        self.p = params or VehicleParams()

    def step(self, s: VehicleState, cmd: Command, dt: float) -> VehicleState:
        """Advance `s` in place by dt under `cmd`; returns s."""
        p = self.p
        throttle = min(max(cmd.throttle, 0.0), 1.0)
        brake = min(max(cmd.brake, 0.0), 1.0)
        if cmd.gear != s.gear and abs(s.v) < STANDSTILL_SPEED:
            s.gear = cmd.gear
            s.drive_accel = 0.0
        s.steering_wheel_cmd = cmd.steering_wheel_angle
        s.throttle, s.brake = throttle, brake

        # Steering actuator: lag towards the target, limited in rate and lock.
        target = min(max(cmd.steering_wheel_angle / p.steering_ratio, -p.max_wheel_angle), p.max_wheel_angle)
        rate = (target - s.wheel_angle) / max(p.steer_tau, dt)
        rate = min(max(rate, -p.max_wheel_rate), p.max_wheel_rate)
        wheel = s.wheel_angle + rate * dt
        wheel = min(max(wheel, -p.max_wheel_angle), p.max_wheel_angle)

        # Longitudinal: lagged drive, then opposing forces that can stop the car but not reverse it.
        v0 = s.v
        target_drive = drive_acceleration(p, throttle, v0, s.gear)
        alpha = 1.0 - math.exp(-dt / p.throttle_tau)
        s.drive_accel += (target_drive - s.drive_accel) * alpha
        if s.gear is Gear.P:
            v1 = 0.0
        else:
            v1 = v0 + s.drive_accel * dt
            resist = resistive_deceleration(p, brake, v0) * dt
            if v1 > resist:
                v1 -= resist
            elif v1 < -resist:
                v1 += resist
            else:
                v1 = 0.0
        v1 = min(max(v1, -p.max_speed_reverse), p.max_speed_forward)

        # Kinematic bicycle, integrated exactly along the arc at the mean speed and wheel angle.
        vm = 0.5 * (v0 + v1)
        dm = 0.5 * (s.wheel_angle + wheel)
        w = vm * math.tan(dm) / p.wheelbase
        yaw0 = s.yaw
        if abs(w) > 1e-9:
            yaw1 = yaw0 + w * dt
            r = vm / w
            s.x += r * (math.sin(yaw1) - math.sin(yaw0))
            s.y -= r * (math.cos(yaw1) - math.cos(yaw0))
        else:
            yaw1 = yaw0
            s.x += vm * dt * math.cos(yaw0)
            s.y += vm * dt * math.sin(yaw0)
        s.yaw = (yaw1 + math.pi) % (2.0 * math.pi) - math.pi
        s.accel = (v1 - v0) / dt
        s.v = v1
        s.wheel_angle = wheel
        return s

    def yaw_rate(self, s: VehicleState) -> float:
        return s.v * math.tan(s.wheel_angle) / self.p.wheelbase
