"""Route guidance (navigation.py): the route the policy is shown, followed along a drive, planned again when
the car strays, kept near the slot, and the expert's turn-round rule. Seeded, headless, fast."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from parkpilot.drivers.planning.route import Corridor
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.errors import ConfigError
from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.navigation import GuideConfig, RouteGuide, guide_track
from parkpilot.types import VehicleParams

P = VehicleParams()


def _long(scene, seed):
    return sample_episode(scene, seed, EpisodeConfig(distance_class="long"), P)


def _drive_along(guide, start, steps=400, step_m=0.5):
    """Poses that follow the guide's own route (what a car on it would see), and what it said at each."""
    x, y, yaw = start.x, start.y, start.yaw
    out = []
    for _ in range(steps):
        r = guide.ahead(x, y, yaw)
        out.append((x, y, r))
        if not r.ok or r.left_m < 1.0:
            break
        dx, dy = r.points[0] - (x, y)
        yaw = math.atan2(dy, dx)
        x, y = x + step_m * math.cos(yaw), y + step_m * math.sin(yaw)
    return out


def test_a_long_range_start_is_led_along_the_road_to_its_slot(default_scene):
    ep = _long(default_scene, 3)
    guide = RouteGuide.for_slot(default_scene, ep.target, P)
    first = guide.ahead(ep.start.x, ep.start.y, ep.start.yaw)
    assert first.ok and first.points.shape == (10, 2)
    # 50-300 m away, along roads: the route is longer than the straight line to the slot
    assert first.left_m > math.hypot(ep.target.x - ep.start.x, ep.target.y - ep.start.y) + 5.0
    # the points are spacing_m apart along the route, beginning one spacing from the car's place on it
    gaps = np.hypot(*np.diff(first.points, axis=0).T)
    assert np.all(gaps <= 3.0 + 1e-6) and np.all(gaps > 2.0)
    drive = _drive_along(guide, ep.start)
    lefts = [r.left_m for _, _, r in drive]
    assert all(r.ok for _, _, r in drive)
    assert np.all(np.diff(lefts) < 0.0)                          # progress only forward along the route
    # every point shown lies on the roads and aisles (the drivable area), none across a kerb
    area = Corridor(default_scene, 0.0, 0.0)
    shown = np.concatenate([r.points for _, _, r in drive])
    assert np.mean(area.inside(shown)) > 0.99
    # and the route ends at the slot's access point + the expert's extension along the aisle
    access = default_scene.graph.slot_access(ep.target)
    end = drive[-1][2].points[-1]
    assert math.hypot(end[0] - access.x, end[1] - access.y) < 14.0 + 0.5


def test_a_car_that_strays_gets_a_new_route_from_where_it_is(default_scene):
    ep = _long(default_scene, 3)
    guide = RouteGuide.for_slot(default_scene, ep.target, P)
    r0 = guide.ahead(ep.start.x, ep.start.y, ep.start.yaw)
    # 3 m off (within reroute_m): the same route, the points unchanged
    nx, ny = -math.sin(ep.start.yaw), math.cos(ep.start.yaw)
    r1 = guide.ahead(ep.start.x + 3.0 * nx, ep.start.y + 3.0 * ny, ep.start.yaw)
    assert np.allclose(r1.points, r0.points, atol=0.5)
    # elsewhere on the ring road (another episode's start): planned again from there, as a fresh guide would
    far = next(e.start for e in (_long(default_scene, k) for k in range(4, 40))
               if math.hypot(e.start.x - ep.start.x, e.start.y - ep.start.y) > 50.0)
    r2 = guide.ahead(far.x, far.y, far.yaw)
    fresh = RouteGuide.for_slot(default_scene, ep.target, P).ahead(far.x, far.y, far.yaw)
    assert r2.ok and np.allclose(r2.points, fresh.points) and r2.left_m == pytest.approx(fresh.left_m)
    assert math.hypot(*(r2.points[0] - (far.x, far.y))) < 3.0 + 4.0


def test_near_the_slot_the_route_is_kept_while_the_car_parks(default_scene):
    ep = _long(default_scene, 3)
    guide = RouteGuide.for_slot(default_scene, ep.target, P)
    drive = _drive_along(guide, ep.start)
    x, y, last = drive[-1]
    inside = guide.ahead(ep.target.x, ep.target.y, ep.target.yaw)  # in the slot, off the aisle's centre-line
    assert inside.ok and np.allclose(inside.points[-1], last.points[-1], atol=1e-6)


def test_a_car_facing_away_from_a_much_shorter_way_is_routed_behind_it(default_scene):
    ep = _long(default_scene, 1)      # the expert turns round from this start flipped (test_expert_starts)
    s = ep.start
    flipped = Pose2(s.x, s.y, wrap_angle(s.yaw + math.pi))
    r = RouteGuide.for_slot(default_scene, ep.target, P).ahead(flipped.x, flipped.y, flipped.yaw)
    assert r.ok
    rel = r.points[3] - (flipped.x, flipped.y)
    assert rel @ (math.cos(flipped.yaw), math.sin(flipped.yaw)) < -5.0           # behind the car
    straight = RouteGuide.for_slot(default_scene, ep.target, P).ahead(s.x, s.y, s.yaw)
    assert np.allclose(r.points, straight.points, atol=1.0)                     # the way the expert goes


def test_no_route_gives_the_cars_position_and_says_so(default_scene):
    ep = _long(default_scene, 3)
    guide = RouteGuide(default_scene.graph, None, None, (ep.target.x, ep.target.y))
    r = guide.ahead(1.0, 2.0, 0.0)
    assert not r.ok and r.left_m == 0.0 and np.allclose(r.points, [1.0, 2.0])


def test_guide_track_is_the_guide_called_frame_by_frame(default_scene):
    ep = _long(default_scene, 5)
    guide = RouteGuide.for_slot(default_scene, ep.target, P, GuideConfig(points=4, spacing_m=2.0))
    drive = _drive_along(guide, ep.start, steps=60)
    poses = np.array([(x, y, 0.3) for x, y, _ in drive])
    pts, info = guide_track(guide, poses)
    guide.reset()
    for f, (x, y, yaw) in enumerate(poses):
        r = guide.ahead(x, y, yaw)
        assert np.allclose(pts[f], r.points, atol=1e-4) and info[f, 1] == float(r.ok)
        assert info[f, 0] == pytest.approx(r.left_m, abs=1e-3)


@pytest.mark.parametrize("field,value", [("points", 0), ("spacing_m", 0.0), ("reroute_m", -1.0)])
def test_a_bad_guide_setting_is_refused_naming_it(field, value):
    with pytest.raises(ConfigError, match=field):
        GuideConfig(**{field: value})


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=st.floats(-60.0, 170.0), y=st.floats(-110.0, 130.0), yaw=st.floats(-math.pi, math.pi),
       seed=st.integers(0, 20))
def test_any_pose_gets_finite_evenly_spaced_points(default_scene, x, y, yaw, seed):
    ep = sample_episode(default_scene, seed, EpisodeConfig(distance_class="short"), P)
    r = RouteGuide.for_slot(default_scene, ep.target, P).ahead(x, y, yaw)
    assert r.points.shape == (10, 2) and np.all(np.isfinite(r.points)) and r.left_m >= 0.0
    gaps = np.hypot(*np.diff(r.points, axis=0).T)
    assert np.all(gaps <= 3.0 + 1e-6)
