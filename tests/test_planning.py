"""The expert's planner: collision checks, Reeds-Shepp sampling, route smoothing, manoeuvre search,
speed profiles, and planning failures for blocked starts."""
import math

import numpy as np
import pytest

from parkpilot.drivers.planning import (CollisionChecker, FINAL, MANOEUVRE, ParkingPlanner, PlannerConfig,
                                        SpeedConfig, goal_pose, speed_profile)
from parkpilot.drivers.planning import reeds_shepp as rs
from parkpilot.drivers.planning.path import CRUISE_LOT, CRUISE_ROAD, concat, straight
from parkpilot.drivers.planning.planner import final_approach
from parkpilot.drivers.planning.route import Corridor, cruise_path
from parkpilot.drivers.planning.speed import check_profile
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.errors import PlanningError
from parkpilot.geometry import Pose2, vehicle_center, wrap_angle
from parkpilot.types import VehicleParams

P = VehicleParams()


def _rear_axle_for_center(x, y, yaw):
    off = P.center_offset
    return Pose2(x - off * math.cos(yaw), y - off * math.sin(yaw), yaw)


# --- collision checking -----------------------------------------------------------------------------

def test_pose_on_a_parked_car_collides_and_one_in_the_aisle_is_free(default_scene):
    ep = sample_episode(default_scene, 3)
    checker = CollisionChecker.for_episode(default_scene, ep, P)
    car = ep.parked[0]
    on_car = _rear_axle_for_center(car.x, car.y, car.yaw)
    aisle = Pose2(30.0, 8.75, 0.0)                    # middle of the south aisle, along it
    hits = checker.colliding(np.array([on_car.as_array(), aisle.as_array()]), 0.2)
    assert hits.tolist() == [True, False]
    hit = checker.first_hit(on_car.as_array(), 0.0)
    assert hit is not None and hit.kind == "parked_car"


def test_a_path_through_a_parked_car_is_rejected(default_scene):
    ep = sample_episode(default_scene, 3)
    checker = CollisionChecker.for_episode(default_scene, ep, P)
    car = ep.parked[0]
    slot = default_scene.slots[car.slot_id]
    # Drive straight from the aisle into the occupied slot.
    start = _rear_axle_for_center(slot.x - 6.0 * math.cos(slot.yaw), slot.y - 6.0 * math.sin(slot.yaw), slot.yaw)
    path = straight(start, 6.0, 1, 0.1, MANOEUVRE)
    assert not checker.free(path.poses, 0.2)
    # The same path into the (empty) target slot is free.
    t = ep.target
    start = _rear_axle_for_center(t.x - 6.0 * math.cos(t.yaw), t.y - 6.0 * math.sin(t.yaw), t.yaw)
    assert checker.free(straight(start, 6.0, 1, 0.1, MANOEUVRE).poses, 0.1)


def test_walls_pillars_and_margins(default_scene):
    checker = CollisionChecker(default_scene, (), P)
    # Facing the south wall with the front bumper 0.3 m from it (wall half-thickness 0.1).
    front = P.length - P.rear_overhang
    pose = Pose2(30.0, 0.1 + 0.3 + front, -math.pi / 2)
    assert checker.free(pose.as_array(), 0.15)
    assert not checker.free(pose.as_array(), 0.35)
    pillar = default_scene.pillars[0]
    on_pillar = _rear_axle_for_center(pillar.center[0], pillar.center[1], 0.0)
    assert checker.first_hit(on_pillar.as_array(), 0.0).kind == "pillar"


# --- Reeds-Shepp --------------------------------------------------------------------------------------

def test_every_reeds_shepp_candidate_ends_on_the_goal():
    rng = np.random.default_rng(1)
    for _ in range(40):
        s = Pose2(*rng.uniform(-8, 8, 2), rng.uniform(-3, 3))
        g = Pose2(*rng.uniform(-8, 8, 2), rng.uniform(-3, 3))
        cands = rs.candidates(s, g, 4.8)
        assert cands, "Reeds-Shepp always has a solution"
        assert [c.length for c in cands] == sorted(c.length for c in cands)
        for c in cands:
            p = rs.sample(s, c, 0.1)
            assert rs.ends_at(p, g)
            assert np.all(np.abs(p.curvature) <= 1 / 4.8 + 1e-9)
            assert len(p.cusps) == c.n_cusps


# --- route smoothing ------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 2, 8, 21])
def test_long_route_is_smooth_drivable_and_free(default_scene, seed):
    ep = sample_episode(default_scene, seed, EpisodeConfig(distance_class="long"))
    planner = ParkingPlanner(default_scene, ep.parked, P)
    cruise, s_access = planner._cruise(ep.start, default_scene.graph.slot_access(ep.target))
    assert cruise is not None
    fwd = cruise.direction[:-1] > 0
    # Corners no tighter than the car can take with a margin (a reversing start-up piece is straight).
    assert np.max(np.abs(cruise.curvature[:-1][fwd])) <= 1.0 / (P.min_turn_radius * 1.1) + 1e-6
    assert planner.checker.free(cruise.poses[cruise.s <= s_access], 0.12)
    assert math.hypot(*(cruise.xy[0] - ep.start.xy)) < 1e-4
    assert abs(wrap_angle(cruise.yaw[0] - ep.start.yaw)) < math.radians(1.0)
    assert set(np.unique(cruise.phase)) <= {CRUISE_ROAD, CRUISE_LOT}


def test_route_stays_in_the_corridors(default_scene):
    ep = sample_episode(default_scene, 5, EpisodeConfig(distance_class="long"))
    corridor = Corridor(default_scene, 0.5 * P.width, 0.3)
    route = cruise_path(default_scene, ep.start, default_scene.graph.slot_access(ep.target), corridor)
    inside = corridor.area.buffer(0.05)
    from shapely.geometry import Point
    assert all(inside.contains(Point(p)) for p in route.path.xy[::4])


# --- the manoeuvre and the whole plan --------------------------------------------------------------------

def test_goal_pose_puts_the_centre_on_the_slot_centre(default_scene):
    slot = default_scene.slots[20]
    for mode, yaw in (("reverse", wrap_angle(slot.yaw + math.pi)), ("forward", slot.yaw)):
        g = goal_pose(slot, P, mode)
        c = vehicle_center(g, P.center_offset)
        assert math.hypot(c.x - slot.x, c.y - slot.y) < 1e-9
        assert abs(wrap_angle(g.yaw - yaw)) < 1e-9


@pytest.mark.parametrize("scene_name,seed", [("default", 0), ("default", 7), ("compact", 3), ("compact", 11)])
def test_plan_is_collision_free_and_ends_in_the_slot(default_scene, compact_scene, scene_name, seed):
    scene = default_scene if scene_name == "default" else compact_scene
    ep = sample_episode(scene, seed)
    planner = ParkingPlanner(scene, ep.parked, P)
    plan = planner.plan(ep.start, ep.target)
    path = plan.path
    assert math.hypot(*(path.xy[0] - ep.start.xy)) < 1e-4
    end = path.end_pose()
    c = vehicle_center(end, P.center_offset)
    assert math.hypot(c.x - ep.target.x, c.y - ep.target.y) < 0.02
    assert abs(wrap_angle(end.yaw - ep.target.yaw - math.pi)) < math.radians(0.5)     # reversed in
    m = plan.margin
    man = path.phase == MANOEUVRE
    assert planner.checker.free(path.poses[man], m.manoeuvre - 1e-6)
    assert planner._free_final(path.poses[path.phase == FINAL], m)
    # The last metres are a straight runway driven in reverse.
    fin = path.phase == FINAL
    assert fin.sum() > 5 and np.all(path.direction[fin] < 0) and np.allclose(path.curvature[fin], 0.0)
    assert not check_profile(path, plan.speeds, planner.config.speed)


def test_forward_in_option(default_scene):
    ep = sample_episode(default_scene, 4)
    plan = ParkingPlanner(default_scene, ep.parked, P, PlannerConfig(park="forward")).plan(ep.start, ep.target)
    end = plan.path.end_pose()
    assert abs(wrap_angle(end.yaw - ep.target.yaw)) < math.radians(0.5)
    assert plan.path.direction[plan.path.phase == FINAL][0] > 0


def _blocked_scene(compact_scene):
    """The compact lot with a row of pillars across its aisle at x = 13 (no gap a car fits through)."""
    from parkpilot.scene import parse_scene
    text = compact_scene.text
    for i, y in enumerate((5.95, 7.25, 8.55, 9.85)):
        text += f'\n[[lot.pillars]]\nname = "block{i}"\ncenter = [13.0, {y}]\nsize = [1.3, 1.3]\n'
    # Tables after [[roads]] would belong to it: move the pillars before the roads section.
    head, roads = compact_scene.text.split("[[roads]]", 1)
    extra = text[len(compact_scene.text):]
    # A lot no car could use is what this test needs, so the drivability check is skipped on purpose.
    return parse_scene(head + extra + "\n[[roads]]" + roads, "blocked.toml", check_drivable=False)


def test_blocked_access_is_a_planning_failure(compact_scene):
    scene = _blocked_scene(compact_scene)
    target = next(s for s in scene.slots if s.row == "A" and s.x > 16.0)
    for seed in range(60):
        ep = sample_episode(scene, seed, EpisodeConfig(target_slot=target.id))
        if ep.start.x < 10.0:
            break
    else:
        pytest.fail("no start west of the blockade")
    planner = ParkingPlanner(scene, ep.parked, P)
    with pytest.raises(PlanningError, match="no collision-free path"):
        planner.plan(ep.start, ep.target)


def test_boxed_in_start_is_a_planning_failure(default_scene):
    ep = sample_episode(default_scene, 1)
    s = ep.start
    box = []
    c, sn = math.cos(s.yaw), math.sin(s.yaw)
    for dx, dy, L, W in ((5.2, 0.0, 0.6, 4.0), (-1.8, 0.0, 0.6, 4.0), (1.4, 1.7, 8.0, 0.6), (1.4, -1.7, 8.0, 0.6)):
        from parkpilot.geometry import rect_corners
        box.append(rect_corners(s.x + dx * c - dy * sn, s.y + dx * sn + dy * c, s.yaw, L, W))
    planner = ParkingPlanner(default_scene, ep.parked, P, extra_obstacles=box)
    with pytest.raises(PlanningError):
        planner.plan(ep.start, ep.target)


# --- speed profile ---------------------------------------------------------------------------------------

def _test_path():
    a = straight(Pose2(0, 0, 0), 30.0, 1, 0.25, CRUISE_ROAD)
    b = straight(a.end_pose(), 10.0, 1, 0.25, CRUISE_LOT)
    c = rs.sample(b.end_pose(), rs.RsCandidate((rs.RsSegment("left", 1, 4.0), rs.RsSegment("right", -1, 5.0)), 5.0),
                  0.1, MANOEUVRE)
    d = straight(c.end_pose(), 3.0, -1, 0.1, FINAL)
    return concat([a, b, c, d])


def test_speed_profile_limits():
    path = _test_path()
    cfg = SpeedConfig()
    v = speed_profile(path, P, cfg)
    assert not check_profile(path, v, cfg)
    kmh = 3.6
    assert np.max(np.abs(v[path.phase == CRUISE_ROAD])) <= 20.0 / kmh + 1e-9
    assert np.max(np.abs(v[path.phase == CRUISE_LOT])) <= 10.0 / kmh + 1e-9
    assert np.max(np.abs(v[path.direction < 0])) <= 5.0 / kmh + 1e-9
    assert np.max(np.abs(v[path.phase == CRUISE_ROAD])) > 15.0 / kmh  # it does get up to road speed
    for i in path.cusps:
        assert v[i] == 0.0
    assert v[0] == 0.0 and v[-1] == 0.0
    assert np.all(np.sign(v[:-1][v[:-1] != 0]) == path.direction[:-1][v[:-1] != 0])
    # Accel / decel limits between consecutive points.
    dv2 = np.diff(v ** 2)
    ds = path.step_lengths
    assert np.all(dv2 <= 2 * cfg.accel * ds + 1e-9)
    assert np.all(-dv2 <= 2 * cfg.decel * ds + 1e-9)


def test_speed_profile_slows_for_curvature_jumps_and_starts_at_the_current_speed():
    path = _test_path()
    v = np.abs(speed_profile(path, P, SpeedConfig(), v_start=2.0))
    assert v[0] == pytest.approx(2.0)
    # The manoeuvre's first arc starts with a jump from straight to 1/5 m: slow there.
    i = int(np.flatnonzero(path.phase == MANOEUVRE)[0])
    assert v[i] < 0.6


def test_final_approach_reanchors_onto_the_axis():
    goal = Pose2(10.0, 5.0, math.pi / 2)
    car = goal.compose(Pose2(2.5, 0.08, math.radians(2.0)))
    p = final_approach(car, goal, -1)
    assert math.hypot(*(p.xy[0] - car.xy)) < 1e-9
    assert abs(wrap_angle(p.yaw[0] - car.yaw)) < math.radians(0.2)
    end = p.end_pose()
    assert math.hypot(end.x - goal.x, end.y - goal.y) < 1e-9 and abs(wrap_angle(end.yaw - goal.yaw)) < 1e-6
    assert np.all(p.direction < 0) and np.max(np.abs(p.curvature)) < 0.2
    assert final_approach(goal, goal, -1) is None
