"""PolicyDriver (drivers/policy.py) with a fake planner (fast, deterministic) and once with a tiny real
checkpoint: plans at the planning rate, a plan applied only from the tick it would have been ready
(modelled or measured latency), re-expressed for the pose reached since, memory reset per episode, the
threaded planner never makes a tick wait, corruptions change what the planner sees (only)."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from parkpilot.drivers.policy import PolicyConfig, PolicyDriver, corrupt_frames
from parkpilot.learning.planner import PlanResult
from parkpilot.types import CameraFrame, EgoState, Gear, SensorBundle, Slot, Trajectory
from tests.conftest import ROOT

DT = 0.02


class FakePlanner:
    """Planner API (reset/observe/ready/plan); plans a straight line 0.1 m per point ahead, remembers
    what it saw."""

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s
        self.resets = 0
        self.seen: list[dict[str, np.ndarray]] = []
        self.calls: list[float] = []
        self.threads: list[int] = []             # which thread ran each plan
        self.memory = []
        self.reset()

    def reset(self, cameras=None, params=None, *, hide_past=None, scene=None):
        self.resets += 1
        self.memory = []
        self.frames = {}

    def observe(self, ego, bundle):
        if bundle is not None:
            self.frames.update({n: f.image for n, f in bundle.cameras.items()})

    def ready(self):
        return True

    def plan(self, ego, bundle, goal, *, describe=False):
        self.observe(ego, bundle)
        if self.delay_s:
            time.sleep(self.delay_s)
        self.calls.append(ego.t)
        self.threads.append(threading.get_ident())
        self.memory.append(ego.t)
        self.seen.append(dict(self.frames))
        pts = np.column_stack([0.1 * np.arange(1, 31), np.zeros(30)])
        return PlanResult(Trajectory(pts, 0.2, ego.t), "a description" if describe else None, 0.003)


def ego_at(t, x=0.0, y=0.0, yaw=0.0, v=0.0):
    return EgoState(t, x, y, yaw, v, gear=Gear.D)


def make_goal():
    return Slot(0, "A", 1, 20.0, 0.0, 0.0, 2.5, 5.0)


def drive(driver, n, v=1.0, bundle_fn=None):
    """n ticks of a car moving straight along x at v; returns (tick times, active plan t0 per tick)."""
    active = []
    for k in range(n):
        t = k * DT
        e = ego_at(t, x=v * t, v=v)
        b = bundle_fn(k, t) if bundle_fn else SensorBundle(t)
        driver.act(e, b)
        active.append(None if driver.active is None else driver.active.t0)
    return active


def test_lockstep_applies_a_plan_from_the_tick_it_would_be_ready():
    planner = FakePlanner()
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planning_hz=10.0, planner_latency_s=0.1))
    active = drive(d, 40)
    # plans are made at 0.0, 0.1, 0.2, ... (10 Hz); each one is applied 0.1 s (5 ticks) later
    assert planner.calls[:3] == pytest.approx([0.0, 0.1, 0.2])
    assert active[:5] == [None] * 5
    assert active[5] == pytest.approx(0.0) and active[9] == pytest.approx(0.0)
    assert active[10] == pytest.approx(0.1)
    assert d.stats.ticks_waited == len(planner.calls)           # lockstep: each plan ran inline
    assert all(p.ready_t == pytest.approx(p.t0 + 0.1) for p in d.plans)


def test_a_latency_longer_than_the_period_delays_the_next_plan():
    planner = FakePlanner()
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planning_hz=10.0, planner_latency_s=0.25))
    drive(d, 60)
    # one planner: the next plan starts when the previous is done (0.25 s), not every 0.1 s
    assert np.diff(planner.calls[:4]) == pytest.approx([0.26, 0.26, 0.26], abs=0.011)


def test_measured_latency_is_used_without_a_fixed_one():
    planner = FakePlanner(delay_s=0.05)
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planning_hz=10.0))
    drive(d, 20)
    p = d.plans[0]
    assert p.latency_s >= 0.05 and p.ready_t == pytest.approx(p.t0 + p.latency_s)
    assert p.applied_t >= p.ready_t - 1e-9


def test_the_plan_is_reexpressed_for_the_pose_reached_since():
    planner = FakePlanner()
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planning_hz=10.0, planner_latency_s=0.1))
    drive(d, 6, v=2.0)                     # the plan of t=0 applied at t=0.1, the car 0.2 m further
    a = d.active
    assert a.t0 == 0.0 and a.applied_t == pytest.approx(0.1)
    np.testing.assert_allclose(d.trajectory.points[:, 0], 0.1 * np.arange(1, 31) - 0.2, atol=1e-9)
    st = d.plan_status(ego_at(0.12, x=0.24))
    assert st.plan_t == 0.0 and st.points[0, 0] == pytest.approx(0.1 - 0.24)
    # world points for the HUD
    np.testing.assert_allclose(d.predicted_world()[:, 0], 0.1 * np.arange(1, 31))


def test_before_the_first_plan_the_policy_holds_the_brake_and_has_no_plan():
    d = PolicyDriver(FakePlanner(), make_goal(), [], config=PolicyConfig(planner_latency_s=0.1))
    cmd = d.act(ego_at(0.0), SensorBundle(0.0))
    assert cmd.brake == 1.0 and cmd.throttle == 0.0
    assert d.plan_status(ego_at(0.0)).plan_t is None


def test_reset_starts_the_memory_over():
    planner = FakePlanner()
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planner_latency_s=0.0))
    drive(d, 10)
    assert planner.memory and d.plans and d.active is not None
    n = planner.resets
    d.reset(make_goal(), [])
    assert planner.resets == n + 1 and planner.memory == [] and d.plans == [] and d.active is None


def test_threaded_planner_never_makes_a_tick_wait():
    planner = FakePlanner(delay_s=0.08)    # slower than a tick: the tick must not wait for it
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planning_hz=10.0, threaded=True))
    try:
        for k in range(50):
            d.act(ego_at(k * DT, x=0.02 * k, v=1.0), SensorBundle(k * DT))
            time.sleep(DT)
        assert d.stats.ticks_waited == 0
        assert d.stats.plans >= 3 and d.active is not None
        # No tick ran a plan (80 ms each): every one ran in the planner's thread. (Not a wall-clock bound
        # on the tick: a loaded machine can stall any tick, and that is not what this checks.)
        assert planner.threads and threading.get_ident() not in planner.threads
        assert all(p.latency_s >= 0.08 for p in d.plans)
    finally:
        d.close()
    assert not any(t.name == "policy-planner" for t in threading.enumerate())


def _frames(t):
    rng = np.random.default_rng(0)
    return {n: CameraFrame(t, n, rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
            for n in ("front", "rear", "left", "right")}


@pytest.mark.parametrize("mode", ["camera-crash", "blur"])
def test_corruptions_change_what_the_planner_sees_only(mode):
    frames = _frames(0.0)
    out = corrupt_frames(frames, mode, "front")
    assert not np.array_equal(out["front"].image, frames["front"].image)
    if mode == "camera-crash":
        assert not out["front"].image.any()
    else:
        assert out["front"].image.std() < frames["front"].image.std()
    for n in ("rear", "left", "right"):
        assert out[n] is frames[n]
    planner = FakePlanner()
    d = PolicyDriver(planner, make_goal(), [], config=PolicyConfig(planner_latency_s=0.0, corrupt=mode))
    bundle = SensorBundle(0.0, cameras=frames)
    d.act(ego_at(0.0), bundle)
    np.testing.assert_array_equal(planner.seen[0]["front"], out["front"].image)
    assert bundle.cameras["front"] is frames["front"]          # the car's own frames are untouched


def test_bad_policy_config_is_a_config_error():
    from parkpilot.errors import ConfigError
    for kw in ({"planning_hz": 0}, {"planner_latency_s": -1.0}, {"corrupt": "fog"}):
        with pytest.raises(ConfigError):
            PolicyConfig(**kw)


def test_real_tiny_checkpoint_plans_and_drives(tiny_checkpoint, default_scene):
    """The real Planner behind the driver: plans at 5 Hz in lockstep with a fixed latency, the MPC
    turns them into commands, the supervisor status is sane."""
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    from parkpilot.types import VehicleParams
    p = VehicleParams()
    ep = sample_episode(default_scene, 3, EpisodeConfig(distance_class="short"), p)
    veh = SimVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=True))
    d = PolicyDriver.from_checkpoint(tiny_checkpoint, ep.target, veh.cameras, p,
                                     PolicyConfig(str(tiny_checkpoint), planning_hz=5.0, planner_latency_s=0.1,
                                                  describe_period_s=0.5))
    ekf = Ekf(p)
    cmds = []
    for _ in range(60):
        b = veh.read()
        e = ekf.process(b)
        if e is not None:
            cmds.append(d.act(e, b))
            veh.write(cmds[-1])
    assert d.stats.plans >= 3 and d.stats.planner_errors == 0
    assert all(np.isfinite([c.steering_wheel_angle, c.throttle, c.brake]).all() for c in cmds)
    st = d.plan_status(e)
    assert st.plan_t is not None and st.points.shape == (30, 2) and np.isfinite(st.points).all()
    assert d.stats.descriptions >= 1 and isinstance(d.description, str)
    s = d.summary()
    assert s["planner_p50_ms"] > 0 and s["mpc_p99_ms"] is not None


def test_hide_past_plans_as_if_the_car_had_stood_still(tiny_checkpoint, default_scene):
    """--hide-past: the planner's past track is zeros (what model.past_dropout trains for), so a car that
    drove here plans exactly as one that stood at the same pose, and unlike the same car with its past."""
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.learning.planner import Planner
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
    from parkpilot.types import VehicleParams
    p = VehicleParams()
    ep = sample_episode(default_scene, 3, EpisodeConfig(distance_class="short"), p)
    veh = SimVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=True))
    bundle = veh.read()
    while not bundle.cameras:                  # cameras run at 10 Hz: wait for the first frames
        bundle = veh.read()

    def plan(moving: bool, hide: bool) -> np.ndarray:
        planner = Planner.load(tiny_checkpoint)
        planner.reset(veh.cameras, p, hide_past=hide)
        for k in range(20):
            t = 0.1 * k
            planner.observe(EgoState(t, 2.0 * t - 4.0 if moving else 0.0, 0.0, 0.0, 2.0), bundle)
        return planner.plan(EgoState(2.0, 0.0, 0.0, 0.0, 2.0), bundle, ep.target).trajectory.points

    hidden, still, with_past = plan(True, True), plan(False, False), plan(True, False)
    assert np.array_equal(hidden, still)
    assert not np.allclose(hidden, with_past, atol=1e-6)


def test_the_mpc_reads_headings_over_the_configured_span_and_has_the_experts_speed_bounds():
    from parkpilot.drivers.planning.speed import SpeedConfig
    mpc = PolicyDriver(FakePlanner(), make_goal(), []).mpc
    assert mpc.tracker_cfg.tangent_span_m == 1.0
    sp = SpeedConfig()
    assert mpc.tracker_cfg.speeds.max_forward == max(sp.v_road, sp.v_lot)   # the plans' road speed
    assert mpc.tracker_cfg.speeds.max_reverse == sp.v_reverse
    d = PolicyDriver(FakePlanner(), make_goal(), [], config=PolicyConfig(tangent_span_m=0.0))
    assert d.mpc.follower.cfg.tangent_span_m == 0.0


def test_a_bad_tangent_span_is_refused():
    from parkpilot.errors import ConfigError
    for bad in (-1.0, math.nan, True, "1"):
        with pytest.raises(ConfigError, match="tangent_span_m"):
            PolicyConfig(tangent_span_m=bad)


def test_a_route_guided_checkpoint_plans_with_the_map_and_refuses_without_it(learning_recordings, default_scene,
                                                                           tmp_path):
    """model.route_points > 0 (navigation.py): the planner builds the route from the scene the driver gives
    it, the same guide the dataset ran over the recordings; without the map, one clear error naming it."""
    from parkpilot.cli import main
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.errors import ConfigError
    from parkpilot.learning.planner import Planner
    from parkpilot.navigation import GuideConfig, RouteGuide
    from parkpilot.types import VehicleParams
    text = (ROOT / "configs" / "tiny.toml").read_text()
    text = text.replace("[model]\n", "[model]\nroute_points = 4\nuse_cameras = false\n", 1)
    text = text.replace("[data]\n", "[data]\nroute_points = 4\nroute_spacing_m = 2.5\n", 1)
    (tmp_path / "route.toml").write_text(text)
    run = tmp_path / "run"
    assert main(["train", "--config", str(tmp_path / "route.toml"), "--data", str(learning_recordings[0].parent),
                 "--out", str(run), "--max-steps", "2", "--quiet"]) == 0
    p = VehicleParams()
    ep = sample_episode(default_scene, 3, EpisodeConfig(distance_class="long"), p)
    ego = EgoState(0.0, ep.start.x, ep.start.y, ep.start.yaw, 0.0)
    planner = Planner.load(run / "last")
    planner.reset([], p)
    with pytest.raises(ConfigError, match="scene") as err:
        planner.plan(ego, None, ep.target)
    assert "\n" not in str(err.value)
    driver = PolicyDriver(planner, ep.target, [], p, PolicyConfig(str(run / "last")), scene=default_scene)
    planner.observe(ego, None)
    batch = planner._batch(ego, ep.target)
    want = RouteGuide.for_slot(default_scene, ep.target, p, GuideConfig(points=4, spacing_m=2.5)).ahead(
        ego.x, ego.y, ego.yaw)
    np.testing.assert_allclose(batch["route"][0].numpy(), want.points, atol=1e-4)
    assert batch["route_info"][0, 1] == 1.0 and batch["route_info"][0, 0] == pytest.approx(want.left_m, abs=1e-3)
    cmd = driver.act(ego, None)
    assert driver.stats.planner_errors == 0 and driver.stats.plans == 1 and np.isfinite(cmd.throttle)
