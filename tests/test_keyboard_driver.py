"""KeyboardDriver: ramps, rate-limited self-centring steering, gear toggling, auto hold, determinism."""
import math

import pytest

from parkpilot.drivers.keyboard import BINDINGS, KeyboardConfig, KeyboardDriver
from parkpilot.types import EgoState, Gear, SensorBundle, VehicleParams

DT = 0.02


def ego(v=0.0, t=0.0):
    return EgoState(t=t, x=0.0, y=0.0, yaw=0.0, v=v)


class Clock:
    def __init__(self, drv):
        self.drv, self.t = drv, 0.0

    def step(self, v=0.0, n=1):
        cmd = None
        for _ in range(n):
            self.t += DT
            cmd = self.drv.act(ego(v, self.t), SensorBundle(t=self.t))
        return cmd


def test_starts_in_drive_with_auto_hold():
    d = KeyboardDriver()
    cmd = Clock(d).step()
    assert cmd.gear is Gear.D
    assert cmd.throttle == 0.0 and cmd.brake == pytest.approx(d.config.hold_brake)
    assert d.holding


def test_throttle_ramps_up_while_held_and_back_to_zero_on_release():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("w")
    values = [c.step(v=0.0).throttle for _ in range(40)]
    assert values[0] > 0.0 and values[0] < 0.1                        # smooth, not a step
    assert all(b >= a for a, b in zip(values, values[1:]))
    assert values[-1] == pytest.approx(d.config.throttle_max)
    n_rise = next(i for i, v in enumerate(values) if v >= d.config.throttle_max - 1e-12) + 1
    assert n_rise * DT == pytest.approx(d.config.throttle_rise_s, abs=DT)
    d.key_up("w")
    after = [c.step(v=1.0).throttle for _ in range(20)]
    assert 0.0 < after[0] < values[-1]
    assert after[-1] == 0.0


def test_up_arrow_is_throttle_too_and_brake_ramps():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("up")
    assert c.step(v=0.0).throttle > 0.0
    d.key_up("up")
    d.key_down("down")
    brakes = [c.step(v=2.0).brake for _ in range(30)]
    assert brakes[0] < 0.2 and brakes[-1] == pytest.approx(d.config.brake_max)
    d.key_up("down")
    assert c.step(v=2.0, n=10).brake == 0.0


def test_space_is_full_brake_at_once_and_cuts_throttle():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("w")
    c.step(v=1.0, n=20)
    d.key_down("space")
    cmd = c.step(v=1.0)
    assert cmd.brake == 1.0 and cmd.throttle == 0.0
    d.key_up("space")
    d.key_up("w")
    cmd = c.step(v=1.0)
    assert 0.0 < cmd.brake < 1.0                                       # released: ramps down


def test_brake_wins_over_throttle():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("w")
    d.key_down("s")
    cmd = c.step(v=2.0, n=10)
    assert cmd.brake > 0.0 and cmd.throttle == 0.0


def test_steering_is_rate_limited_and_self_centres():
    p = VehicleParams()
    cfg = KeyboardConfig()
    d = KeyboardDriver(p, cfg)
    c = Clock(d)
    d.key_down("a")
    prev = 0.0
    angles = []
    for _ in range(200):
        sw = c.step(v=1.0).steering_wheel_angle
        assert sw - prev <= math.radians(cfg.steer_rate_deg_s) * DT + 1e-12
        angles.append(sw)
        prev = sw
    assert angles[0] > 0.0                                             # + is left
    assert angles[0] < math.radians(cfg.steer_rate_deg_s) * DT * 0.5   # a tap is a small correction
    assert angles[-1] == pytest.approx(p.max_steering_wheel_angle)      # held: up to the lock
    d.key_up("a")
    back = [c.step(v=1.0).steering_wheel_angle for _ in range(100)]
    assert all(b <= a for a, b in zip(back, back[1:]))
    assert back[0] > p.max_steering_wheel_angle - math.radians(cfg.center_rate_deg_s) * DT - 1e-9
    assert back[-1] == 0.0
    d.key_down("right")
    assert c.step(v=1.0, n=10).steering_wheel_angle < 0.0


def test_both_steering_keys_cancel():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("a")
    d.key_down("d")
    assert c.step(n=10).steering_wheel_angle == 0.0


def test_gear_toggles_only_at_standstill_with_message():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("g")
    d.key_up("g")
    assert c.step(v=0.0).gear is Gear.R
    assert d.pop_messages() == ["Gear R"]
    d.key_down("g")
    d.key_up("g")
    cmd = c.step(v=1.5)
    assert cmd.gear is Gear.R                                          # ignored while moving
    msgs = d.pop_messages()
    assert len(msgs) == 1 and "Stop the car" in msgs[0]
    # the refused press is not remembered for later
    assert c.step(v=0.0).gear is Gear.R
    d.key_down("g")
    assert c.step(v=0.0).gear is Gear.D


def test_repeated_keydown_without_keyup_is_one_gear_press():
    d = KeyboardDriver()
    c = Clock(d)
    for _ in range(3):                                                # key repeat / duplicate events
        d.key_down("g")
    assert c.step().gear is Gear.R
    d.key_up("g")
    d.key_down("g")
    d.key_up("g")
    d.key_down("g")
    d.key_up("g")
    assert c.step().gear is Gear.R                                    # two presses: R -> D -> R


def test_auto_hold_releases_with_throttle_and_returns_at_standstill():
    d = KeyboardDriver()
    c = Clock(d)
    assert c.step(v=0.0).brake > 0
    d.key_down("w")
    cmd = c.step(v=0.0)
    assert cmd.brake == 0.0 and cmd.throttle > 0.0
    d.key_up("w")
    cmd = c.step(v=1.0, n=20)
    assert cmd.brake == 0.0 and not d.holding                         # rolling: creep, no hold
    cmd = c.step(v=0.0)
    assert cmd.brake == pytest.approx(d.config.hold_brake) and d.holding


def test_release_all_and_reset():
    d = KeyboardDriver()
    c = Clock(d)
    d.key_down("w")
    d.key_down("a")
    c.step(v=1.0, n=20)
    d.release_all()
    cmd = c.step(v=1.0, n=50)
    assert cmd.throttle == 0.0 and cmd.steering_wheel_angle == 0.0
    d.key_down("g")
    c.step()
    d.reset()
    assert d.gear is Gear.D and d.held == set() and d.steering == 0.0


def test_unknown_keys_are_not_used():
    d = KeyboardDriver()
    assert not d.key_down("x") and not d.key_up("x")
    assert not KeyboardDriver.handles("return")
    for keys in BINDINGS.values():
        for k in keys:
            assert KeyboardDriver.handles(k)


def test_dt_comes_from_bundle_times_and_is_bounded():
    d = KeyboardDriver()
    d.key_down("w")
    d.act(ego(t=0.0), SensorBundle(t=0.0))
    cmd = d.act(ego(t=10.0), SensorBundle(t=10.0))                 # a 10 s stall is not a 10 s ramp
    assert cmd.throttle <= d.config.throttle_max * (DT + d.config.max_dt) / d.config.throttle_rise_s + 1e-12


def test_deterministic():
    def run():
        d = KeyboardDriver()
        c = Clock(d)
        out = []
        for i in range(300):
            if i % 37 == 0:
                (d.key_down if (i // 37) % 2 == 0 else d.key_up)("a")
            if i % 53 == 0:
                (d.key_down if (i // 53) % 2 == 0 else d.key_up)("w")
            out.append(c.step(v=0.5 if i > 20 else 0.0))
        return out
    assert run() == run()


def test_config_validation_and_steer_limit():
    with pytest.raises(ValueError):
        KeyboardConfig(throttle_rise_s=0.0)
    with pytest.raises(ValueError):
        KeyboardConfig(throttle_max=1.5)
    d = KeyboardDriver(config=KeyboardConfig(steer_max_deg=90.0))
    d.key_down("a")
    assert Clock(d).step(v=1.0, n=100).steering_wheel_angle == pytest.approx(math.radians(90.0))
