import math

import numpy as np

from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
from parkpilot.types import Command, Gear


def _drive(scene, seed, n=60, **cfg):
    e = sample_episode(scene, seed, EpisodeConfig(distance_class="short"))
    v = SimVehicle(scene, e, config=SimVehicleConfig(**cfg))
    out = []
    for i in range(n):
        v.write(Command(2.0 * math.sin(i / 10), 0.2 if i > 5 else 0.0, 0.0 if i > 5 else 1.0, Gear.D))
        out.append((v.read(), v.truth()))
    return out


def test_read_write_round_trip_is_deterministic(compact_scene):
    a, b = _drive(compact_scene, 5), _drive(compact_scene, 5)
    for (ba, ta), (bb, tb) in zip(a, b):
        assert ta == tb
        assert ba.t == bb.t
        for key in ("imu", "wheel_speed", "steering", "pedals", "gear", "gnss", "ultrasonic"):
            assert getattr(ba, key) == getattr(bb, key), key
        assert ba.cameras.keys() == bb.cameras.keys()
        for name in ba.cameras:
            assert np.array_equal(ba.cameras[name].image, bb.cameras[name].image)


def test_bundles_carry_rates_and_cameras_at_10_hz(compact_scene):
    ticks = _drive(compact_scene, 1, n=100)          # 2 s at 50 Hz
    imu = sum(len(b.imu) for b, _ in ticks)
    gnss = sum(len(b.gnss) for b, _ in ticks)
    frames = [b for b, _ in ticks if b.cameras]
    assert 190 <= imu <= 210
    assert 17 <= gnss <= 21
    assert len(frames) == 20
    assert set(frames[0].cameras) == {"front", "rear", "left", "right"}
    img = frames[0].cameras["front"].image
    assert img.dtype == np.uint8 and img.ndim == 3
    for b, _ in ticks:                               # GNSS is delivered late with its own validity time
        for g in b.gnss:
            assert g.t < b.t


def test_different_seeds_give_different_measurements(compact_scene):
    a, b = _drive(compact_scene, 1, n=20), _drive(compact_scene, 2, n=20)
    assert [s.accel for bb, _ in a for s in bb.imu] != [s.accel for bb, _ in b for s in bb.imu]


def test_cameras_can_be_switched_off(compact_scene):
    ticks = _drive(compact_scene, 1, n=10, render_cameras=False)
    assert not any(b.cameras for b, _ in ticks)
