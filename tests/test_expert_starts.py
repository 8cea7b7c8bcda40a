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
