"""The simulator over CAN behaves like SimVehicle: the same seed gives the same measurements (up to the
DBC's resolutions) through ECU simulator -> virtual bus -> CanVehicle, and the expert parks through it
as it does on SimVehicle."""
from __future__ import annotations

import math

import pytest

from parkpilot.collection import CollectConfig, run_episode
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
from parkpilot.sim_can import SimCanVehicle
from parkpilot.types import Command, Gear, VehicleParams


def _pair(scene, seed):
    p = VehicleParams()
    cfg = SimVehicleConfig(render_cameras=False)
    a = SimVehicle(scene, sample_episode(scene, seed, EpisodeConfig(distance_class="short"), p), p, cfg)
    b = SimCanVehicle(scene, sample_episode(scene, seed, EpisodeConfig(distance_class="short"), p), p, cfg,
                      autonomy="engaged")
    return a, b


def test_same_measurements_through_can(default_scene):
    a, b = _pair(default_scene, 4)
    try:
        for k in range(200):                      # 4 s: pull away turning, then brake
            # requests the bus carries exactly (0.1 deg, 0.001): the two cars then drive the same
            sw = math.radians(round(math.degrees(0.4 * math.sin(0.05 * k)), 1))
            cmd = Command(sw, 0.25 if k < 120 else 0.0, 0.0 if k < 120 else 0.6, Gear.D)
            a.write(cmd)
            b.write(cmd)
            ba, bb = a.read(), b.read()
            assert bb.t == pytest.approx(ba.t)
            for name in ("imu", "wheel_speed", "steering", "pedals", "gnss", "ultrasonic"):
                la, lb = getattr(ba, name), getattr(bb, name)
                assert len(la) == len(lb), (k, name)
                for sa, sb in zip(la, lb):
                    assert sb.t == pytest.approx(sa.t, abs=1e-6), (k, name)
            for sa, sb in zip(ba.imu, bb.imu):
                assert sb.gyro[2] == pytest.approx(sa.gyro[2], abs=6e-5)
                assert sb.accel[0] == pytest.approx(sa.accel[0], abs=6e-4)
            for sa, sb in zip(ba.wheel_speed, bb.wheel_speed):
                assert sb.speed == pytest.approx(sa.speed, abs=0.011)
            for sa, sb in zip(ba.steering, bb.steering):
                assert sb.steering_wheel_angle == pytest.approx(sa.steering_wheel_angle, abs=1e-6)
            for sa, sb in zip(ba.gnss, bb.gnss):
                assert (sb.x, sb.y) == pytest.approx((sa.x, sa.y), abs=1.1e-3)
                assert sb.yaw == pytest.approx(sa.yaw, abs=6e-5)
            for sa, sb in zip(ba.ultrasonic, bb.ultrasonic):
                assert sb.ranges == pytest.approx(sa.ranges, abs=6e-3)
            assert [g.gear for g in bb.gear][-1:] == [g.gear for g in ba.gear][-1:] or not ba.gear or not bb.gear
        ta, tb = a.truth(), b.truth()
        assert math.hypot(ta.x - tb.x, ta.y - tb.y) < 1e-6
        assert b.faults == ()
    finally:
        b.close()


@pytest.mark.parametrize("index", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_expert_parks_over_can_as_on_sim(index):
    res = {}
    for vehicle in ("sim", "sim-can"):
        cfg = CollectConfig(episodes=2, range="short", seed=0, cameras=False, record=False, vehicle=vehicle)
        res[vehicle] = run_episode(cfg, index)
    assert res["sim"].success and res["sim-can"].success
    assert res["sim-can"].soft_stops == 0 and res["sim-can"].emergency_stops == 0
    assert abs(res["sim"].position_error_m - res["sim-can"].position_error_m) < 0.1


@pytest.mark.slow
@pytest.mark.timeout(900)      # 20 episodes, half of them long: ~70 s of two free cores, 4-5 min on busy ones
def test_expert_tsr_over_can_matches_sim():
    """The issue's check at a smaller size: mixed range, same seeds, TSR within 2 points (here: one
    episode in ten)."""
    from parkpilot.collection import collect
    tsr = {}
    for vehicle in ("sim", "sim-can"):
        cfg = CollectConfig(episodes=10, range="mixed", seed=100, cameras=False, record=False, vehicle=vehicle,
                            workers=2)
        results, _ = collect(cfg, progress=False)
        tsr[vehicle] = sum(r.success for r in results) / len(results)
    assert abs(tsr["sim"] - tsr["sim-can"]) <= 0.1 + 1e-9


@pytest.mark.slow
def test_realtime_sim_can_drives_without_faults(default_scene):
    """The real-car code path on the wall clock: the ECUs in their own thread, frames stamped on arrival,
    CanVehicle pacing its reads. Timing-sensitive (needs a core to itself): slow suite only."""
    import time

    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    from parkpilot.estimation import Ekf
    from parkpilot.loop import DriveLoop
    p = VehicleParams()
    ep = sample_episode(default_scene, 1, EpisodeConfig(distance_class="short"), p)
    v = SimCanVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=False), realtime=True)
    loop = DriveLoop(v, Ekf(p), ExpertDriver.for_episode(default_scene, ep, p, ExpertConfig()), goal=ep.target,
                     auto_engage=True)
    try:
        t0, modes = time.time(), []
        while time.time() - t0 < 4.0:
            modes.append(loop.step().mode)
        assert "engaged" in modes and len(modes) > 150
        assert v.fault_events == [] and v.truth().v != 0.0
    finally:
        v.close()


def test_another_car_is_another_dbc_and_profile(default_scene, tmp_path):
    """The decoder reads messages and signals by name: a car whose DBC moves every ID and changes a
    scaling runs unchanged with its own profile."""
    import re

    from parkpilot.vehicle.codec import DEFAULT_PROFILE, default_codec
    dbc = (DEFAULT_PROFILE.parent.parent / "dbc" / "parkpilot_car.dbc").read_text()
    ids = sorted({int(m) for m in re.findall(r"^BO_ (\d+) ", dbc, flags=re.M)})
    moved = {i: 0x400 + k for k, i in enumerate(ids)}
    dbc = re.sub(r"((?:BO_|BA_ \"GenMsgCycleTime\" BO_|CM_ BO_|CM_ SG_|VAL_) )(\d+)",
                 lambda m: m.group(1) + str(moved.get(int(m.group(2)), int(m.group(2)))), dbc)
    dbc = dbc.replace('SG_ YAW_RATE : 0|16@1- (0.0001,0)', 'SG_ YAW_RATE : 0|16@1- (0.0002,0)')
    (tmp_path / "other.dbc").write_text(dbc)
    prof = (DEFAULT_PROFILE.read_text().replace('dbc = "../dbc/parkpilot_car.dbc"', 'dbc = "other.dbc"')
            .replace('name = "parkpilot_car"', 'name = "other_car"'))
    (tmp_path / "other.toml").write_text(prof)
    codec = default_codec(str(tmp_path / "other.toml"))
    assert codec.by_name["ESC_IMU"].frame_id == moved[0x0C0] and min(codec.specs) >= 0x400
    p = VehicleParams()
    v = SimCanVehicle(default_scene, sample_episode(default_scene, 4, EpisodeConfig(distance_class="short"), p), p,
                      SimVehicleConfig(render_cameras=False), profile=str(tmp_path / "other.toml"), autonomy="engaged")
    try:
        got = {"imu": 0, "gnss": 0, "ultrasonic": 0, "wheel_speed": 0}
        for _ in range(100):
            v.write(Command(0.2, 0.2, 0.0, Gear.D))
            b = v.read()
            for k in got:
                got[k] += len(getattr(b, k))
        assert got["imu"] == 200 and got["gnss"] > 0 and got["ultrasonic"] > 30 and got["wheel_speed"] > 90
        assert v.faults == () and v.truth().v > 0.1
    finally:
        v.close()
