"""The outcome judge, with the reference definitions (evaluated when the car has stopped, or on collision
or time-out). Accuracy is measured at the vehicle's geometric centre against the slot centre.

- success (target success): centre within 0.6 m of the target slot's centre and heading within 10 deg of
  the slot's (either direction the slot allows);
- target_failure: in the target slot (centre inside its rectangle) but outside those bounds;
- not_target: stopped in another slot;
- collision; timeout; not_parked (stopped outside any slot when the episode was ended).
The stricter bound used to accept a demonstration (0.3 m, 1 deg by default) is a parameter.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from parkpilot.geometry import Pose2, point_in_polygon, vehicle_center, wrap_angle
from parkpilot.scene import Scene
from parkpilot.types import Slot, VehicleParams

_EPS = 1e-9


class Outcome(str, enum.Enum):
    RUNNING = "running"
    SUCCESS = "success"
    TARGET_FAILURE = "target_failure"
    NOT_TARGET = "not_target"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    NOT_PARKED = "not_parked"


@dataclass(frozen=True)
class JudgeConfig:
    success_position_m: float = 0.6
    success_heading_deg: float = 10.0
    accept_position_m: float = 0.3
    accept_heading_deg: float = 1.0
    timeout_s: float = 120.0


@dataclass(frozen=True)
class Judgement:
    outcome: Outcome
    position_error_m: float              # centre to target-slot centre
    heading_error_deg: float             # to the nearest allowed slot direction
    accepted: bool                       # meets the demonstration-acceptance bound (and succeeded)
    slot_id: int | None                  # slot the car's centre is in, if any
    t: float
    detail: str = ""

    def to_dict(self) -> dict:
        return {"outcome": self.outcome.value, "position_error_m": self.position_error_m,
                "heading_error_deg": self.heading_error_deg, "accepted": self.accepted,
                "slot_id": self.slot_id, "t": self.t, "detail": self.detail}


def slot_errors(slot: Slot, rear_axle: Pose2, params: VehicleParams) -> tuple[float, float]:
    """(position error m, heading error deg) of a car against a slot."""
    c = vehicle_center(rear_axle, params.center_offset)
    pos = math.hypot(c.x - slot.x, c.y - slot.y)
    err = abs(wrap_angle(c.yaw - slot.yaw))
    if slot.both_directions:
        err = min(err, abs(wrap_angle(c.yaw - slot.yaw - math.pi)))
    return pos, math.degrees(err)


def slot_containing(scene: Scene, rear_axle: Pose2, params: VehicleParams) -> int | None:
    c = vehicle_center(rear_axle, params.center_offset)
    for s in scene.slots:
        if abs(c.x - s.x) <= s.length and abs(c.y - s.y) <= s.length and point_in_polygon(c.xy, s.corners()):
            return s.id
    return None


def judge(scene: Scene, target: Slot, rear_axle: Pose2, params: VehicleParams, *, t: float,
          stopped: bool, collision: str | None = None, ended: bool = False,
          config: JudgeConfig = JudgeConfig()) -> Judgement:
    """Judge the car's state. While moving (and no collision or time-out) the outcome is RUNNING unless
    the episode was `ended` by the driver."""
    pos, yaw = slot_errors(target, rear_axle, params)
    slot_id = slot_containing(scene, rear_axle, params)
    ok_accept = pos <= config.accept_position_m + _EPS and yaw <= config.accept_heading_deg + _EPS
    if collision:
        return Judgement(Outcome.COLLISION, pos, yaw, False, slot_id, t, collision)
    if not stopped and not ended:
        if t < config.timeout_s:
            return Judgement(Outcome.RUNNING, pos, yaw, False, slot_id, t)
        return Judgement(Outcome.TIMEOUT, pos, yaw, False, slot_id, t,
                         f"still moving after {config.timeout_s:.0f} s")
    if pos <= config.success_position_m + _EPS and yaw <= config.success_heading_deg + _EPS:
        return Judgement(Outcome.SUCCESS, pos, yaw, ok_accept, slot_id, t)
    if slot_id == target.id:
        return Judgement(Outcome.TARGET_FAILURE, pos, yaw, False, slot_id, t,
                         f"in the target slot but {pos:.2f} m / {yaw:.1f} deg off")
    if slot_id is not None:
        s = scene.slots[slot_id]
        return Judgement(Outcome.NOT_TARGET, pos, yaw, False, slot_id, t, f"parked in slot {s.row}{s.index}")
    if t >= config.timeout_s:
        return Judgement(Outcome.TIMEOUT, pos, yaw, False, None, t, f"no result after {config.timeout_s:.0f} s")
    return Judgement(Outcome.NOT_PARKED, pos, yaw, False, None, t, "stopped outside any slot")
