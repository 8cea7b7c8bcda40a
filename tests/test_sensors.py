"""Sensor models: rates, latency (validity vs arrival time), determinism, physics of the IMU and wheel
speed, quantisation, ultrasonic ranges to known obstacles, and cost per step."""
from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from parkpilot.episode import EpisodeConfig, ParkedCar, sample_episode
from parkpilot.geometry import Pose2
from parkpilot.scene import DEFAULT_SCENE, load_scene
from parkpilot.sim.sensors import (GnssConfig, SensorSuite, SensorSuiteConfig, UltrasonicConfig,
                                   default_ultrasonic_mounts)
from parkpilot.sim.world import SimConfig, World
from parkpilot.types import Command, Gear, SensorBundle

DT = 0.02


@lru_cache(maxsize=None)
def _scene():
    return load_scene(DEFAULT_SCENE)


def _episode(seed: int = 3):
    return sample_episode(_scene(), seed, EpisodeConfig(occupancy=0.0, distance_class="long"))


def _command(t: float) -> Command:
    """Stand in P, drive forward weaving, stop, reverse with steering."""
    if t < 1.0:
        return Command(0.0, 0.0, 0.5, Gear.P)
    if t < 6.0:
        return Command(2.0 * math.sin(t), 0.25, 0.0, Gear.D)
    if t < 7.5:
        return Command(0.0, 0.0, 0.8, Gear.D)
    return Command(3.0, 0.1, 0.0, Gear.R)


def _run(seconds: float, config: SensorSuiteConfig | None = None, seed: int = 3):
    ep = _episode(seed)
    world = World(_scene(), ep, config=SimConfig(stop_on_collision=False))
    suite = SensorSuite(world, ep, config)
    bundles, truths = [], [world.truth()]
    for _ in range(int(round(seconds / DT))):
        world.step(_command(world.t))
        truths.append(world.truth())
        bundles.append(suite.collect(world))
    return bundles, truths, suite


def _all(bundles: list[SensorBundle], kind: str) -> list[tuple[float, object]]:
    return [(b.t, s) for b in bundles for s in getattr(b, kind)]


NO_DROPS = replace(SensorSuiteConfig(), gnss=GnssConfig(drop_prob=0.0, outage_rate_hz=0.0))


def test_rates():
    bundles, _, _ = _run(10.0, NO_DROPS)
    expected = {"imu": 100, "wheel_speed": 50, "steering": 50, "pedals": 50, "gnss": 10, "ultrasonic": 20}
    for kind, rate in expected.items():
        ts = np.array([s.t for _, s in _all(bundles, kind)])
        assert np.allclose(np.diff(ts), 1.0 / rate), kind
        # everything sampled up to 10 s minus what is still in flight (latency)
        assert abs(len(ts) - rate * 10.0) <= math.ceil(rate * 0.15) + 1, kind
    gears = _all(bundles, "gear")
    assert 2.0 * 10 <= len(gears) <= 2.0 * 10 + 4          # 2 Hz plus change messages


def test_latency_validity_time_vs_arrival():
    cfg = SensorSuiteConfig()
    bundles, _, _ = _run(10.0, NO_DROPS)
    for kind, lat in (("imu", cfg.imu.latency_s), ("wheel_speed", cfg.wheel_speed.latency_s),
                      ("steering", cfg.steering.latency_s), ("gnss", cfg.gnss.latency_s),
                      ("ultrasonic", cfg.ultrasonic.latency_s)):
        for t_arrive, s in _all(bundles, kind):
            # delivered at the first physics step at or after t + latency, never before
            assert t_arrive >= s.t + lat - 1e-9
            assert t_arrive < s.t + lat + DT + 1e-9
    gnss = _all(bundles, "gnss")
    assert all(abs(ta - s.t - 0.12) < 1e-9 for ta, s in gnss)


def test_gnss_is_valid_at_its_own_time():
    exact = GnssConfig(white_sigma=0.0, gm_sigma=0.0, yaw_white_sigma=0.0, yaw_gm_sigma=0.0,
                       drop_prob=0.0, outage_rate_hz=0.0)
    bundles, truths, _ = _run(6.0, replace(SensorSuiteConfig(), gnss=exact))
    moving = 0
    for t_arrive, s in _all(bundles, "gnss"):
        at_valid = truths[int(round(s.t / DT))]
        at_arrival = truths[int(round(t_arrive / DT))]
        assert math.hypot(s.x - at_valid.x, s.y - at_valid.y) < 1e-9
        assert abs(math.remainder(s.yaw - at_valid.yaw, 2 * math.pi)) < 1e-9
        if abs(at_valid.v) > 1.0:
            moving += 1
            assert math.hypot(s.x - at_arrival.x, s.y - at_arrival.y) > 0.1
    assert moving > 10


def test_gnss_noise_is_realistic():
    bundles, truths, _ = _run(30.0)
    err = np.array([(s.x - truths[int(round(s.t / DT))].x, s.y - truths[int(round(s.t / DT))].y)
                    for _, s in _all(bundles, "gnss")])
    sigma = GnssConfig().sigma_xy
    assert sigma >= 0.3
    assert 0.5 * sigma < err.std(axis=0).mean() < 1.6 * sigma
    assert len(err) < 300                               # some epochs dropped


def test_scheduled_gnss_outage():
    cfg = replace(SensorSuiteConfig(), gnss=GnssConfig(outages=((2.0, 4.0),)))
    bundles, _, _ = _run(6.0, cfg)
    ts = [s.t for _, s in _all(bundles, "gnss")]
    assert not [t for t in ts if 2.0 <= t < 4.0]
    assert [t for t in ts if t >= 4.0]


def test_determinism():
    a, _, _ = _run(3.0)
    b, _, _ = _run(3.0)
    assert a == b
    c, _, _ = _run(3.0, seed=4)
    assert [s.gyro for _, s in _all(a, "imu")] != [s.gyro for _, s in _all(c, "imu")]


def test_imu_physics():
    bundles, truths, suite = _run(10.0)
    imu = _all(bundles, "imu")
    still = [s for _, s in imu if s.t < 0.9]
    gz = np.mean([s.gyro[2] for s in still])
    assert math.radians(0.08) < abs(gz) < math.radians(0.6)        # 0.1-0.5 deg/s bias + noise
    assert abs(np.mean([s.accel[2] for s in still]) - 9.80665) < 0.2
    # centripetal term while driving forward and turning
    tr = {round(t.t, 2): t for t in truths}
    moving = [(s, tr[round(s.t, 2)]) for _, s in imu if 2.0 < s.t < 6.0 and round(s.t, 2) in tr]
    ay = np.array([s.accel[1] for s, _ in moving])
    ay_true = np.array([t.v * t.yaw_rate for _, t in moving])
    assert np.std(ay_true) > 0.1
    assert np.sqrt(np.mean((ay - ay_true) ** 2)) < 0.2


def test_wheel_speed_sign_quantisation_and_scale():
    bundles, truths, suite = _run(12.0)
    res = SensorSuiteConfig().wheel_speed.resolution
    ws = [s for _, s in _all(bundles, "wheel_speed")]
    assert all(abs(s.speed / res - round(s.speed / res)) < 1e-6 for s in ws)
    fwd = [s.speed for s in ws if 3.0 < s.t < 6.0]
    rev = [s.speed for s in ws if 9.0 < s.t < 12.0 and s.speed != 0.0]
    assert min(fwd) > 0 and rev and max(rev) < 0
    assert suite.wheel_speed.scale != 1.0


def test_steering_quantised_with_offset():
    bundles, truths, suite = _run(3.0)
    res = math.radians(0.1)
    st = [s for _, s in _all(bundles, "steering")]
    assert all(abs(s.steering_wheel_angle / res - round(s.steering_wheel_angle / res)) < 1e-6 for s in st)
    still = [s.steering_wheel_angle for s in st if s.t < 0.9]
    assert abs(np.mean(still) - suite.steering.offset) < math.radians(0.15)


def test_gear_reported_on_change():
    bundles, truths, _ = _run(9.0)
    first_d = next(t.t for t in truths if t.gear is Gear.D)
    first_r = next(t.t for t in truths if t.gear is Gear.R)
    for t_change, g in ((first_d, Gear.D), (first_r, Gear.R)):
        arrival = next(ta for ta, s in _all(bundles, "gear") if s.gear is g)
        assert arrival <= t_change + SensorSuiteConfig().gear.latency_s + DT + 1e-9


def test_pedals_in_range():
    bundles, _, _ = _run(3.0)
    p = [s for _, s in _all(bundles, "pedals")]
    assert all(0.0 <= s.throttle <= 1.0 and 0.0 <= s.brake <= 1.0 for s in p)
    assert any(s.throttle > 0.2 for s in p if s.t > 1.5)


def test_ultrasonic_mounts_on_footprint():
    mounts = default_ultrasonic_mounts()
    assert len(mounts) == 12
    front = [m for m in mounts if m.name.startswith("front")]
    rear = [m for m in mounts if m.name.startswith("rear")]
    side = [m for m in mounts if m.name.startswith(("left", "right"))]
    assert (len(front), len(rear), len(side)) == (4, 4, 4)
    assert all(abs(m.y) <= 0.95 + 1e-9 for m in mounts)
    assert all(m.x > 3.0 for m in front) and all(m.x < 0 for m in rear)


def test_ultrasonic_range_to_parked_car_and_curb():
    """Ego on the west road heading west, a parked car 2.0 m ahead of the front bumper; the road's
    curbs run 3.5 m either side of the centre-line (2.55 m from the body side)."""
    scene = _scene()
    ep = _episode()
    gap, length = 2.0, 4.5
    front_bumper = -30.0 - (4.7 - 0.95)
    car = ParkedCar(0, front_bumper - gap - length / 2, 17.0, 0.0, length, 1.8, 1.5, (0, 0, 0))
    ep = replace(ep, start=Pose2(-30.0, 17.0, math.pi), parked=(car,))
    world = World(scene, ep)
    cfg = replace(SensorSuiteConfig(), ultrasonic=UltrasonicConfig(miss_prob=0.0))
    suite = SensorSuite(world, ep, cfg)
    samples = []
    for _ in range(25):
        world.step(Command(0.0, 0.0, 1.0, Gear.P))
        samples += suite.collect(world).ultrasonic
    assert len(samples) >= 8
    r = np.array([s.ranges for s in samples])
    names = [m.name for m in cfg.ultrasonic.mounts]
    col = {n: r[:, i] for i, n in enumerate(names)}
    for n in ("front_left_inner", "front_right_inner"):
        assert abs(np.median(col[n]) - gap) < 0.08, (n, col[n])
    for n in ("rear_left_inner", "rear_right_inner"):            # open road behind
        assert np.all(np.isinf(col[n])), n
    for n in ("rear_left_outer", "rear_right_outer"):            # angled 140 deg: they see the curb
        assert np.all(col[n] > 2.55), n
    for n in ("left_front", "left_rear", "right_front", "right_rear"):
        assert abs(np.median(col[n]) - 2.55) < 0.1, (n, col[n])
    assert np.all((r >= 0.2) & (r <= 5.0) | np.isinf(r))


def test_suite_cost_per_step():
    ep = _episode()
    world = World(_scene(), ep, config=SimConfig(stop_on_collision=False))
    suite = SensorSuite(world, ep)
    cost = 0.0
    n = 500
    for i in range(n):
        world.step(_command(world.t))
        t0 = time.perf_counter()
        suite.collect(world)
        cost += time.perf_counter() - t0
    assert cost / n < 1e-3, f"{cost / n * 1e6:.0f} us per step"


def test_collect_twice_in_a_step_gives_nothing_new():
    ep = _episode()
    world = World(_scene(), ep)
    suite = SensorSuite(world, ep)
    world.step(Command())
    suite.collect(world)
    b = suite.collect(world)
    assert not (b.imu or b.wheel_speed or b.gnss)


@pytest.mark.parametrize("sensor", ["imu", "wheel_speed", "steering", "pedals", "gear", "gnss", "ultrasonic"])
def test_sensor_can_be_disabled(sensor):
    bundles, _, _ = _run(0.5, replace(SensorSuiteConfig(), **{sensor: None}))
    assert not _all(bundles, sensor)
