"""The expert from awkward starts (issue 11): at a junction facing along one of its legs, at a dead end,
by a wall, and a forward leg that drifts in heading. Planner-level and single-tick checks, seeded, fast."""
import math

import numpy as np

from parkpilot.drivers.expert import ExpertDriver
from parkpilot.drivers.planning import ParkingPlanner
from parkpilot.drivers.planning.route import Corridor, directed_route, locate_along
from parkpilot.episode import EpisodeConfig, route_distance, sample_episode
from parkpilot.geometry import Pose2
from parkpilot.types import Command, EgoState, Gear, SensorBundle, VehicleParams

P = VehicleParams()


def test_a_start_at_a_road_corner_is_located_on_the_leg_it_faces(default_scene):
    # eval --expert --range long, seed 1000058 (a planning failure before): the start sits on the
    # corner (160, -100) of west_road facing north; the corner's two legs are equally near and the
    # east-west one was taken, so the car "faced away" from its route and every path looked blocked.
    loc = locate_along(default_scene.graph, Pose2(160.2, -100.0, math.radians(92.0)))
    assert abs(math.cos(loc.yaw)) < 0.1                  # the north-south leg
    # At the T (160, 17) facing west: east_road, not the north-south road it crosses.
    loc = locate_along(default_scene.graph, Pose2(160.0, 16.6, math.radians(-173.0)))
    assert abs(math.sin(loc.yaw)) < 0.1


def test_a_start_facing_along_its_route_from_a_corner_gets_a_forward_route(default_scene):
    ep = sample_episode(default_scene, 1000058, EpisodeConfig(distance_class="long"), P)
    assert math.hypot(ep.start.x - 160.0, ep.start.y + 100.0) < 1.0      # the corner start
    corridor = Corridor(default_scene, 0.5 * P.width, 0.3)
    found = directed_route(default_scene.graph, ep.start, default_scene.graph.slot_access(ep.target), 14.0,
                           corridor.inside)
    assert found is not None
    pts, s_access = found
    # It sets off the way the car faces (north), and the route is about as long as the sampler said.
    d = pts[min(5, len(pts) - 1)] - pts[0]
    assert d @ np.array([math.cos(ep.start.yaw), math.sin(ep.start.yaw)]) > 0
    assert abs(s_access - ep.route_distance_m) < 15.0


def test_a_start_sampled_at_a_dead_end_faces_away_from_it(compact_scene):
    g = compact_scene.graph
    dead = [n for n in g.g.nodes if g.g.degree(n) == 1 and g.g.edges[n, next(iter(g.g.neighbors(n)))]["kind"] == "road"]
    assert dead
    n = dead[0]
    m = next(iter(g.g.neighbors(n)))
    length = g.g.edges[n, m]["length"]
    target = compact_scene.slots[0]
    access = g.slot_access(target)
    corridor = Corridor(compact_scene, 0.5 * P.width, 0.3)
    for u, v, s in ((m, n, length), (n, m, 0.0)):        # the dead end as either end of the edge
        loc = g._location(u, v, s)
        _, yaw = route_distance(compact_scene, loc, target)
        pose = Pose2(loc.x, loc.y, yaw)
        # Facing away from the dead end, i.e. along a route that exists.
        assert directed_route(g, pose, access, 14.0, corridor.inside) is not None, (u, v, s)


def test_a_start_0_1_m_from_a_wall_still_plans(default_scene):
    ep = sample_episode(default_scene, 4, EpisodeConfig(distance_class="short"), P)
    planner = ParkingPlanner(default_scene, ep.parked, P)
    # The west aisle, heading north, the car's left side 0.1 m from the lot's west wall (x = 0, 0.1 thick).
    start = Pose2(0.1 + 0.1 + 0.5 * P.width, 14.0, math.pi / 2)
    clear = float(planner.checker.clearance(np.array([[start.x, start.y, start.yaw]]))[0])
    assert 0.05 < clear < 0.15
    plan = planner.plan(start, ep.target)
    assert plan.info["margin_level"] == 0                 # the wall does not eat the margins elsewhere
    # The path itself never touches anything, and leaves the wall.
    assert planner.checker.free(plan.path.poses, 0.0)
    far = plan.path.poses[plan.path.s > 3.0]
    assert planner.checker.clearance(far[:5]).min() > clear


class _StubTracker:
    """Follows nothing; reports a small cross-track error (the drifting leg's 0.07 m)."""

    def __init__(self):
        self.paths = 0
        self.done = False
        self.cross_track_error = 0.07

    def set_path(self, xy, speeds, directions=None):
        self.paths += 1

    def step(self, ego):
        return Command(0.0, 0.3, 0.0, ego.gear)


def _drift(scene, dyaw_deg):
    ep = sample_episode(scene, 2)
    stub = _StubTracker()
    ex = ExpertDriver.for_episode(scene, ep, P, tracker=stub)
    s = ep.start
    ex.act(EgoState(t=2.0, x=s.x, y=s.y, yaw=s.yaw, v=0.0, gear=Gear.D), SensorBundle(t=2.0))
    assert stub.paths == 1
    path = ex.plan.path
    i = path.index_at(3.0)                                # 3 m into the forward leg
    x, y, yaw = path.poses[i]
    ex.act(EgoState(t=3.0, x=float(x), y=float(y), yaw=float(yaw) + math.radians(dyaw_deg), v=1.0,
                    gear=Gear.D), SensorBundle(t=3.0))
    return ex, stub


def test_a_forward_leg_drifting_in_heading_is_replanned(default_scene):
    ex, stub = _drift(default_scene, 8.0)
    assert stub.paths == 2 and ex.replans == 1
    assert any("deg off" in e for _, e in ex.events)


def test_a_forward_leg_within_the_heading_limit_is_not_replanned(default_scene):
    ex, stub = _drift(default_scene, 2.0)
    assert stub.paths == 1 and ex.replans == 0


# --- a start facing away from its route: a turn on the spot -------------------------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from parkpilot.drivers.planning.turn_round import DONE_RAD, multi_point_turn  # noqa: E402
from parkpilot.geometry import wrap_angle  # noqa: E402


def _flipped_long(scene, seed):
    ep = sample_episode(scene, seed, EpisodeConfig(distance_class="long"), P)
    s = ep.start
    return ep, Pose2(s.x, s.y, wrap_angle(s.yaw + math.pi))


def test_a_start_facing_away_from_its_route_turns_round_on_the_spot(default_scene):
    ep, start = _flipped_long(default_scene, 1)
    planner = ParkingPlanner(default_scene, ep.parked, P)
    plan = planner.plan(start, ep.target)
    assert plan.info["turned_round"]
    path = plan.path
    # a multi-point turn within the first few metres (the 7 m road is too narrow for a U-turn), then the
    # route the other way: a third of the way the car faces, which goes round the lot
    early = [int(c) for c in path.cusps if path.s[c] < 20.0]
    assert len(early) >= 2
    assert np.all(np.abs(path.curvature[:early[-1]]) <= 1.0 / P.min_turn_radius + 1e-9)
    assert abs(wrap_angle(float(path.yaw[early[-1]]) - start.yaw)) > math.radians(90.0)
    away = path.xy[path.index_at(20.0)] - (start.x, start.y)           # and off the way it came from
    assert away @ (math.cos(start.yaw), math.sin(start.yaw)) < -5.0
    ahead, _ = planner._cruise(start, default_scene.graph.slot_access(ep.target))
    assert path.length < 0.5 * ahead.length
    assert planner.checker.free(path.poses, 0.0)
    end = path.end_pose()
    assert math.hypot(end.x - plan.goal.x, end.y - plan.goal.y) < 0.05


def test_a_start_facing_its_route_does_not_turn_round(default_scene):
    ep = sample_episode(default_scene, 1, EpisodeConfig(distance_class="long"), P)
    plan = ParkingPlanner(default_scene, ep.parked, P).plan(ep.start, ep.target)
    assert not plan.info["turned_round"]
    assert not any(plan.path.s[c] < 20.0 for c in plan.path.cusps)


def _road(width):
    """hits() of a straight road along x, `width` m between its kerbs, for the car's footprint."""
    from parkpilot.drivers.planning.collision import footprint_corners

    def hits(poses):
        corners = footprint_corners(np.asarray(poses), P, 0.0)          # (K, 4, 2)
        return np.abs(corners[..., 1]).max(axis=1) > 0.5 * width
    return hits


def test_a_turn_in_open_space_is_one_move():
    turn = multi_point_turn(Pose2(0.0, 0.0, 0.0), math.pi, 5.0, lambda p: np.zeros(len(p), bool), 1)
    assert turn is not None and len(turn.cusps) == 0
    assert abs(wrap_angle(float(turn.yaw[-1]) - math.pi)) <= DONE_RAD + 1e-9


def test_a_road_narrower_than_the_car_is_long_cannot_be_turned_in():
    assert multi_point_turn(Pose2(0.0, 0.0, 0.0), math.pi, 4.3, _road(4.0), 1) is None


@settings(max_examples=40, deadline=None)
@given(width=st.floats(6.0, 12.0), side=st.sampled_from([1, -1]), yaw0=st.floats(-0.2, 0.2))
def test_a_turn_in_a_road_stays_on_it_and_ends_facing_the_other_way(width, side, yaw0):
    hits = _road(width)
    turn = multi_point_turn(Pose2(0.0, 0.0, yaw0), math.pi, 1.08 * P.min_turn_radius, hits, side)
    if turn is None:                       # the narrowest roads need more moves than a turn may take
        assert width < 7.0
        return
    assert not hits(turn.poses).any()
    assert abs(wrap_angle(float(turn.yaw[-1]) - math.pi)) <= DONE_RAD + 1e-9
    # moves alternate forward and reverse, every one turning the car the same way
    d = turn.direction[:-1]
    assert np.all(d[np.r_[0, turn.cusps]] == np.where(np.arange(len(turn.cusps) + 1) % 2 == 0, 1, -1))
    assert np.all(np.sign(np.diff(np.unwrap(turn.yaw))) * side >= 0)
