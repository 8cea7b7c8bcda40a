import math

import pytest

from parkpilot.episode import EpisodeConfig, ParkedCar, sample_episode
from parkpilot.geometry import Pose2
from parkpilot.sim.dynamics import VehicleDynamics, VehicleState
from parkpilot.sim.world import World
from parkpilot.types import Command, Gear, VehicleParams


def _script(n):
    """A command sequence: shift to D, accelerate, steer, brake, shift to R, reverse."""
    cmds = []
    for i in range(n):
        if i < 50:
            cmds.append(Command(0.0, 0.0, 1.0, Gear.D))
        elif i < 200:
            cmds.append(Command(3.0 * math.sin(i / 30.0), 0.3, 0.0, Gear.D))
        elif i < 300:
            cmds.append(Command(-2.0, 0.0, 0.6, Gear.D))
        else:
            cmds.append(Command(1.0, 0.1, 0.0, Gear.R))
    return cmds


def _run(scene, seed, cmds):
    e = sample_episode(scene, seed, EpisodeConfig(occupancy=0.0, distance_class="long"))
    w = World(scene, e)
    out = []
    for c in cmds:
        w.step(c)
        out.append(w.truth())
    return out


def test_same_seed_same_commands_bit_identical(default_scene):
    cmds = _script(500)
    a, b = _run(default_scene, 7, cmds), _run(default_scene, 7, cmds)
    assert a == b                          # dataclass equality: every float bit-identical
    assert a[-1].gear is Gear.R and a[-1].v < 0


def test_different_seed_different_start(default_scene):
    cmds = _script(10)
    assert _run(default_scene, 1, cmds)[0] != _run(default_scene, 2, cmds)[0]


def _head_on(default_scene, gap):
    """Ego in the south aisle facing east, a parked car `gap` metres ahead of its front bumper."""
    import dataclasses
    p = VehicleParams()
    e = sample_episode(default_scene, 0, EpisodeConfig(occupancy=0.0))
    start = Pose2(20.0, 8.75, 0.0)
    front = start.x + p.length - p.rear_overhang
    obstacle = ParkedCar(slot_id=3, x=front + gap + 2.3, y=8.75, yaw=0.0, length=4.6, width=1.8,
                         height=1.5, color=(0, 0, 200))
    e = dataclasses.replace(e, start=start, parked=(obstacle,))
    return World(default_scene, e), front + gap


def test_driving_into_a_parked_car_reports_it_within_one_step(default_scene):
    w, contact_x = _head_on(default_scene, gap=3.0)
    p = w.params
    contact_step = None
    while not w.collisions and w.steps < 2000:
        w.step(Command(0.0, 0.4, 0.0, Gear.D))
        front = w.state.x + (p.length - p.rear_overhang) * math.cos(w.state.yaw)
        if contact_step is None and front >= contact_x:
            contact_step = w.steps
    assert w.collisions, "no collision reported"
    c = w.collisions[0]
    assert c.kind == "parked_car" and c.name == "car in slot A3"
    assert contact_step is not None and w.steps - contact_step <= 1
    assert math.isclose(c.t, w.t)
    for _ in range(20):                    # a crash stops the car
        w.step(Command(0.0, 1.0, 0.0, Gear.D))
    assert w.state.v == 0.0 and len(w.collisions) == 1


def test_no_collision_when_stopping_short(default_scene):
    w, _ = _head_on(default_scene, gap=6.0)
    for i in range(600):
        w.step(Command(0.0, 0.2, 0.0, Gear.D) if i < 60 else Command(0.0, 0.0, 1.0, Gear.D))
    assert not w.collisions and w.stopped


def test_gear_changes_only_at_standstill():
    d = VehicleDynamics()
    s = VehicleState(gear=Gear.D)
    for _ in range(100):
        d.step(s, Command(0.0, 0.5, 0.0, Gear.D), 0.02)
    assert s.v > 1.0
    d.step(s, Command(0.0, 0.0, 0.0, Gear.R), 0.02)
    assert s.gear is Gear.D
    for _ in range(200):
        d.step(s, Command(0.0, 0.0, 1.0, Gear.R), 0.02)
    assert s.gear is Gear.R and s.v == 0.0


def test_steering_is_rate_limited_and_lagged():
    p = VehicleParams()
    d = VehicleDynamics(p)
    s = VehicleState(gear=Gear.D)
    d.step(s, Command(10.0, 0.0, 1.0, Gear.D), 0.02)
    assert s.wheel_angle == pytest.approx(p.max_wheel_rate * 0.02)
    for _ in range(200):
        d.step(s, Command(10.0, 0.0, 1.0, Gear.D), 0.02)
    assert s.wheel_angle == pytest.approx(p.max_wheel_angle)


def test_creep_and_brake_hold():
    p = VehicleParams()
    d = VehicleDynamics(p)
    s = VehicleState(gear=Gear.D)
    for _ in range(500):
        d.step(s, Command(0.0, 0.0, 0.0, Gear.D), 0.02)
    assert 0.5 * p.creep_speed < s.v < p.creep_speed        # idle creep
    for _ in range(200):
        d.step(s, Command(0.0, 0.0, 0.2, Gear.D), 0.02)
    assert s.v == 0.0                                        # a light brake holds the car


def test_turning_circle_matches_bicycle_model():
    p = VehicleParams()
    d = VehicleDynamics(p)
    s = VehicleState(gear=Gear.D)
    xs, ys = [], []
    for i in range(3000):
        d.step(s, Command(p.max_steering_wheel_angle, 0.0, 0.0, Gear.D), 0.02)
        if i > 500:
            xs.append(s.x)
            ys.append(s.y)
    import numpy as np
    cx, cy = np.mean(xs), np.mean(ys)
    r = np.hypot(np.array(xs) - cx, np.array(ys) - cy)
    assert r.mean() == pytest.approx(p.min_turn_radius, rel=0.02)


def test_start_inside_an_obstacle_is_a_collision(default_scene):
    import dataclasses
    e = sample_episode(default_scene, 0, EpisodeConfig(occupancy=0.0))
    e = dataclasses.replace(e, start=Pose2(8.0, 17.0, 0.0))      # on pillar P1
    w = World(default_scene, e)
    assert w.collisions and w.collisions[0].kind == "pillar"


def test_raycast_hits_the_wall(default_scene):
    e = sample_episode(default_scene, 0, EpisodeConfig(occupancy=0.0))
    w = World(default_scene, e)
    d = w.raycast(20.0, 20.0, math.pi / 2, 20.0)                  # north wall at y = 34 (radius 0.1)
    assert d == pytest.approx(34.0 - 0.1 - 20.0, abs=1e-3)
    assert w.raycast(20.0, 20.0, math.pi / 2, 5.0) == math.inf


def test_start_collision_is_reported_by_the_first_step(default_scene):
    import dataclasses
    e = sample_episode(default_scene, 0, EpisodeConfig(occupancy=0.0))
    w = World(default_scene, dataclasses.replace(e, start=Pose2(8.0, 17.0, 0.0)))
    first = w.step(Command(0.0, 0.0, 1.0, Gear.P))
    assert [c.kind for c in first] == ["pillar"]
    assert w.step(Command(0.0, 0.0, 1.0, Gear.P)) == []
