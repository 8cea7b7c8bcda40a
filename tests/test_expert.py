"""The expert driver end to end: SimVehicle + Ekf + ExpertDriver in the DriveLoop, cameras off."""
import math

import pytest

from parkpilot.collection import CollectConfig, run_episode
from parkpilot.drivers.expert import ExpertDriver
from parkpilot.episode import sample_episode
from parkpilot.errors import PlanningError
from parkpilot.types import Command, EgoState, Gear, SensorBundle, VehicleParams

P = VehicleParams()


def test_short_episode_parks_within_the_acceptance_bound(tmp_path):
    cfg = CollectConfig(episodes=1, range="short", seed=5, out=str(tmp_path), cameras=False, record=False)
    r = run_episode(cfg, 0)
    assert r.outcome == "success", r.detail
    assert r.accepted
    assert r.position_error_m <= 0.3 and r.heading_error_deg <= 1.0
    assert r.collision is None
    assert r.sim_s < 120.0


def test_expert_waits_for_a_state_then_plans_from_it(default_scene):
    ep = sample_episode(default_scene, 2)
    ex = ExpertDriver.for_episode(default_scene, ep, P)
    assert ex.name == "expert"
    cmd = ex.act(None, SensorBundle(t=0.0))
    assert cmd.brake == 1.0 and cmd.throttle == 0.0 and not ex.done
    s = ep.start
    ego = EgoState(t=2.0, x=s.x, y=s.y, yaw=s.yaw, v=0.0, gear=Gear.P)
    cmd = ex.act(ego, SensorBundle(t=2.0))
    assert isinstance(cmd, Command)
    assert ex.plan is not None and len(ex.path_world) > 10
    assert math.hypot(*(ex.path_world[0] - s.xy)) < 1e-3


def test_blocked_start_ends_as_a_planning_failure(default_scene):
    ep = sample_episode(default_scene, 1)
    s = ep.start
    from parkpilot.geometry import rect_corners
    c, sn = math.cos(s.yaw), math.sin(s.yaw)
    box = [rect_corners(s.x + dx * c - dy * sn, s.y + dx * sn + dy * c, s.yaw, L, W)
           for dx, dy, L, W in ((5.2, 0.0, 0.6, 4.0), (-1.8, 0.0, 0.6, 4.0), (1.4, 1.7, 8.0, 0.6),
                                (1.4, -1.7, 8.0, 0.6))]
    ex = ExpertDriver.for_episode(default_scene, ep, P, extra_obstacles=box)
    ego = EgoState(t=2.0, x=s.x, y=s.y, yaw=s.yaw, v=0.0, gear=Gear.P)
    with pytest.raises(PlanningError):
        ex.act(ego, SensorBundle(t=2.0))
    assert ex.done and ex.failure is not None
    # Afterwards it just holds the brake.
    assert ex.act(ego, SensorBundle(t=2.1)).brake == 1.0


def test_blocked_scene_episode_is_recorded_as_planning_failure(tmp_path, compact_scene, monkeypatch):
    from tests.test_planning import _blocked_scene
    scene = _blocked_scene(compact_scene)
    # A lot no car could use is what this test needs: collect loads the file itself, so the
    # drivability check is switched off explicitly for this test only.
    monkeypatch.setattr("parkpilot.drivability.check_drivable", lambda scene, vehicle=None: None)
    path = tmp_path / "blocked.toml"
    path.write_text(scene.text)
    # The runner samples its own episode; find a seed whose own target is behind the blockade.
    seed = next(k for k in range(200) if _behind(scene, k))
    cfg = CollectConfig(scene=str(path), episodes=1, range="short", seed=seed, out=str(tmp_path / "rec"),
                        cameras=False, keep_all=True)
    r = run_episode(cfg, 0)
    assert r.outcome == "planning_failure"
    assert "no collision-free path" in r.detail
    assert r.kept and (tmp_path / "rec" / f"expert_{scene.name}_{seed}.mcap").exists()


def _behind(scene, seed):
    ep = sample_episode(scene, seed)
    return ep.start.x < 11.0 and ep.target.x > 15.0 and ep.target.row == "A"


@pytest.mark.slow
@pytest.mark.parametrize("scene_file,cls,seed", [("default.toml", "long", 3), ("compact.toml", "short", 7),
                                                 ("default.toml", "short", 11)])
def test_more_episodes(scene_file, cls, seed, tmp_path):
    from tests.conftest import ROOT
    cfg = CollectConfig(scene=str(ROOT / "scenes" / scene_file), episodes=1, range=cls, seed=seed,
                        out=str(tmp_path), cameras=False, record=False)
    r = run_episode(cfg, 0)
    assert r.outcome == "success", r.detail
    assert r.collision is None


class _StuckTracker:
    """A tracker that never moves the car (stands on the brake)."""

    def __init__(self):
        self.paths = 0
        self.done = False
        self.cross_track_error = 0.0

    def set_path(self, xy, speeds, directions=None):
        self.paths += 1

    def step(self, ego):
        return Command(0.0, 0.0, 1.0, ego.gear)


def test_a_stalled_car_gets_a_new_plan(default_scene):
    ep = sample_episode(default_scene, 2)
    stuck = _StuckTracker()
    ex = ExpertDriver.for_episode(default_scene, ep, P, tracker=stuck)
    s = ep.start
    t = 2.0
    while t < 2.0 + 4.5:
        ex.act(EgoState(t=t, x=s.x, y=s.y, yaw=s.yaw, v=0.0, gear=Gear.D), SensorBundle(t=t))
        t += 0.02
    assert stuck.paths == 2 and ex.stall_replans == 1
    assert any("stalled" in e for _, e in ex.events)


def _held_on_the_final_straight(scene, short_m):
    """The expert's car standing still `short_m` short of the goal, along the final straight (its tracker
    moves nothing: a supervisor's emergency stop for a wall behind the slot), for 4.5 s."""
    from parkpilot.drivers.planning import FINAL
    ep = sample_episode(scene, 2)
    stuck = _StuckTracker()
    ex = ExpertDriver.for_episode(scene, ep, P, tracker=stuck)
    s = ep.start
    ex.act(EgoState(t=2.0, x=s.x, y=s.y, yaw=s.yaw, v=0.0, gear=Gear.D), SensorBundle(t=2.0))
    path = ex.plan.path
    assert path.phase[-1] == FINAL
    i = path.index_at(path.length - short_m)
    x, y, yaw = (float(v) for v in path.poses[i])
    ex._idx = i
    t = 3.0
    while t < 3.0 + 4.5:
        ex.act(EgoState(t=t, x=x, y=y, yaw=yaw, v=0.0, gear=Gear.R), SensorBundle(t=t))
        t += 0.02
    return ex, stuck


def test_held_a_few_centimetres_short_of_the_goal_is_parked(default_scene):
    ex, stuck = _held_on_the_final_straight(default_scene, 0.1)
    assert ex.done and ex.stall_replans == 0
    assert any("parked as far as it goes" in e for _, e in ex.events)
    cmd = ex.act(EgoState(t=8.0, x=0.0, y=0.0, yaw=0.0, v=0.0, gear=Gear.R), SensorBundle(t=8.0))
    assert cmd.brake > 0 and cmd.throttle == 0          # done: it holds


def test_held_further_short_of_the_goal_plans_again(default_scene):
    ex, stuck = _held_on_the_final_straight(default_scene, 0.6)
    assert not ex.done and ex.stall_replans == 1
