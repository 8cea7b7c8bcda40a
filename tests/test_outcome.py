import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from parkpilot.evaluation.outcome import JudgeConfig, Outcome, judge, slot_errors
from parkpilot.geometry import Pose2
from parkpilot.types import VehicleParams

P = VehicleParams()


def _car_at(slot, dlon=0.0, dlat=0.0, dyaw_deg=0.0, reverse_in=True):
    """Rear-axle pose of a car whose centre is offset (dlon, dlat) from the slot centre in the slot frame."""
    yaw = slot.yaw + (math.pi if reverse_in else 0.0) + math.radians(dyaw_deg)
    cx = slot.x + dlon * math.cos(slot.yaw) - dlat * math.sin(slot.yaw)
    cy = slot.y + dlon * math.sin(slot.yaw) + dlat * math.cos(slot.yaw)
    return Pose2(cx - P.center_offset * math.cos(yaw), cy - P.center_offset * math.sin(yaw), yaw)


def _judge(scene, slot, pose, **kw):
    kw.setdefault("stopped", True)
    return judge(scene, slot, pose, P, t=10.0, **kw)


@pytest.mark.parametrize("reverse_in", [True, False])
def test_perfect_park_is_accepted_success(default_scene, reverse_in):
    slot = default_scene.slots[10]
    j = _judge(default_scene, slot, _car_at(slot, reverse_in=reverse_in))
    assert j.outcome is Outcome.SUCCESS and j.accepted and j.slot_id == slot.id
    assert j.position_error_m == pytest.approx(0.0, abs=1e-9)


def test_position_boundary_0_6_m(default_scene):
    slot = default_scene.slots[10]
    assert _judge(default_scene, slot, _car_at(slot, dlon=0.5999)).outcome is Outcome.SUCCESS
    j = _judge(default_scene, slot, _car_at(slot, dlon=0.6001))
    assert j.outcome is Outcome.TARGET_FAILURE and j.slot_id == slot.id


def test_heading_boundary_10_deg(default_scene):
    slot = default_scene.slots[10]
    assert _judge(default_scene, slot, _car_at(slot, dyaw_deg=9.99)).outcome is Outcome.SUCCESS
    assert _judge(default_scene, slot, _car_at(slot, dyaw_deg=-10.01)).outcome is Outcome.TARGET_FAILURE


def test_acceptance_bound_is_stricter(default_scene):
    slot = default_scene.slots[10]
    j = _judge(default_scene, slot, _car_at(slot, dlat=0.2, dyaw_deg=0.9))
    assert j.outcome is Outcome.SUCCESS and j.accepted
    j = _judge(default_scene, slot, _car_at(slot, dlat=0.35))
    assert j.outcome is Outcome.SUCCESS and not j.accepted
    j = _judge(default_scene, slot, _car_at(slot, dyaw_deg=1.5))
    assert j.outcome is Outcome.SUCCESS and not j.accepted
    strict = JudgeConfig(accept_position_m=0.1, accept_heading_deg=0.5)
    j = judge(default_scene, slot, _car_at(slot, dlat=0.2), P, t=1.0, stopped=True, config=strict)
    assert not j.accepted


def test_wrong_slot_collision_timeout_running(default_scene):
    target, other = default_scene.slots[10], default_scene.slots[11]
    assert _judge(default_scene, target, _car_at(other)).outcome is Outcome.NOT_TARGET
    assert _judge(default_scene, target, _car_at(target), collision="wall").outcome is Outcome.COLLISION
    aisle = Pose2(30.0, 8.75, 0.0)
    assert _judge(default_scene, target, aisle, stopped=False).outcome is Outcome.RUNNING
    assert _judge(default_scene, target, aisle).outcome is Outcome.NOT_PARKED
    j = judge(default_scene, target, aisle, P, t=500.0, stopped=False)
    assert j.outcome is Outcome.TIMEOUT


@given(st.floats(-0.55, 0.55), st.floats(-0.2, 0.2), st.floats(-9.5, 9.5), st.booleans())
def test_slot_errors_match_offsets(default_scene, dlon, dlat, dyaw, rev):
    slot = default_scene.slots[20]
    pos, yaw = slot_errors(slot, _car_at(slot, dlon, dlat, dyaw, rev), P)
    assert pos == pytest.approx(math.hypot(dlon, dlat), abs=1e-9)
    assert yaw == pytest.approx(abs(dyaw), abs=1e-6)
