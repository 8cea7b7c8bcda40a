"""Command limits: the static clamp the loop uses today, and the rate/speed limits the supervisor adds."""
import math

import pytest

from parkpilot.errors import ConfigError
from parkpilot.safety.limits import LimitsConfig, clamp_command, limit_command
from parkpilot.types import Command, Gear, VehicleParams

P = VehicleParams()
LOCK = P.max_steering_wheel_angle


# --- clamp_command: the behaviour parkpilot/loop.py relies on -------------------------------------

def test_clamp_passes_a_valid_command_unchanged():
    c = Command(1.0, 0.3, 0.0, Gear.D)
    assert clamp_command(P, c, 1.0, Gear.D) == c


def test_clamp_steering_and_pedals_to_their_ranges():
    c = clamp_command(P, Command(100.0, 2.0, -1.0, Gear.D), 0.0, Gear.D)
    assert c == Command(LOCK, 1.0, 0.0, Gear.D)
    c = clamp_command(P, Command(-100.0, -1.0, 3.0, Gear.D), 0.0, Gear.D)
    assert c == Command(-LOCK, 0.0, 1.0, Gear.D)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(3))
def test_clamp_non_finite_is_full_brake_in_the_current_gear(bad, field):
    vals = [0.1, 0.2, 0.0]
    vals[field] = bad
    assert clamp_command(P, Command(*vals, Gear.R), 0.0, Gear.D) == Command(0.0, 0.0, 1.0, Gear.D)


def test_clamp_gear_change_only_at_standstill():
    assert clamp_command(P, Command(0.0, 0.2, 0.0, Gear.R), 0.01, Gear.D).gear == Gear.R
    c = clamp_command(P, Command(0.0, 0.2, 0.1, Gear.R), 1.0, Gear.D)
    assert c == Command(0.0, 0.0, 0.5, Gear.D)
    c = clamp_command(P, Command(0.0, 0.0, 0.0, Gear.R), math.nan, Gear.D)   # unknown speed: moving
    assert c.gear == Gear.D and c.brake == 0.5


def test_clamp_brake_wins_over_throttle():
    assert clamp_command(P, Command(0.0, 0.5, 0.2, Gear.D), 0.0, Gear.D) == Command(0.0, 0.0, 0.2, Gear.D)


# --- limit_command --------------------------------------------------------------------------------

def lim(cmd, prev=None, dt=0.02, speed=1.0, gear=Gear.D, source="driver", cfg=LimitsConfig(), steer_ref=None):
    return limit_command(P, cmd, speed=speed, current_gear=gear, prev=prev, dt=dt, source=source, config=cfg,
                         steer_ref=steer_ref)


def test_steering_rate_against_the_previous_command():
    rate = P.max_wheel_rate * P.steering_ratio
    out = lim(Command(5.0, 0.0, 0.0), prev=Command(0.0, 0.0, 0.0))
    assert out.steering_wheel_angle == pytest.approx(rate * 0.02)
    out = lim(Command(-5.0, 0.0, 0.0), prev=Command(0.0, 0.0, 0.0), cfg=LimitsConfig(max_steer_rate=1.0))
    assert out.steering_wheel_angle == pytest.approx(-0.02)


def test_steering_rate_first_tick_anchored_on_the_measured_wheel_or_free():
    assert lim(Command(5.0, 0.0, 0.0), steer_ref=4.9).steering_wheel_angle == 5.0
    assert lim(Command(5.0, 0.0, 0.0), steer_ref=0.0).steering_wheel_angle < 0.3
    assert lim(Command(5.0, 0.0, 0.0)).steering_wheel_angle == 5.0
    assert lim(Command(5.0, 0.0, 0.0), steer_ref=math.nan).steering_wheel_angle == 5.0


def test_time_step_is_capped_and_defaults_when_unknown():
    prev = Command(0.0, 0.0, 0.0)
    rate = P.max_wheel_rate * P.steering_ratio
    assert lim(Command(9.0, 0.0, 0.0), prev=prev, dt=5.0).steering_wheel_angle == pytest.approx(rate * 0.1)
    for dt in (math.nan, -1.0):
        assert lim(Command(9.0, 0.0, 0.0), prev=prev, dt=dt).steering_wheel_angle == pytest.approx(rate * 0.02)


def test_throttle_cap_and_rise_rate_for_every_source_but_cut_at_once():
    assert lim(Command(0.0, 1.0, 0.0)).throttle == 0.6
    assert lim(Command(0.0, 1.0, 0.0), prev=Command(0.0, 0.1, 0.0)).throttle == pytest.approx(0.14)
    assert lim(Command(0.0, 0.0, 0.0), prev=Command(0.0, 0.6, 0.0)).throttle == 0.0


def test_brake_rates_only_for_car_generated_commands():
    prev = Command(0.0, 0.0, 0.0)
    assert lim(Command(0.0, 0.0, 1.0), prev=prev, source="driver").brake == 1.0
    assert lim(Command(0.0, 0.0, 1.0), prev=prev, source="emergency").brake == 1.0
    assert lim(Command(0.0, 0.0, 1.0), prev=prev, source="hold").brake == 1.0
    for src in ("autonomy", "soft_stop"):
        assert lim(Command(0.0, 0.0, 1.0), prev=prev, source=src).brake == pytest.approx(0.06)
        assert lim(Command(0.0, 0.0, 0.0), prev=Command(0.0, 0.0, 1.0), source=src).brake == pytest.approx(0.94)
    assert lim(Command(0.0, 0.0, 0.0), prev=Command(0.0, 0.0, 1.0), source="driver").brake == 0.0


def test_brake_wins_after_the_rate_limits():
    # the autonomy asks for throttle while its brake is still being released: no throttle
    out = lim(Command(0.0, 0.5, 0.0), prev=Command(0.0, 0.0, 1.0), source="autonomy")
    assert out.throttle == 0.0 and out.brake > 0.0


def test_speed_limit_cuts_throttle_then_brakes():
    c = Command(0.0, 0.5, 0.0)
    assert lim(c, speed=5.9).throttle > 0.0
    assert lim(c, speed=6.0) == Command(0.0, 0.0, 0.0)
    assert lim(c, speed=6.6) == Command(0.0, 0.0, 0.15)
    assert lim(c, speed=-2.5).throttle == 0.0
    assert lim(c, speed=-3.1).brake == 0.15
    assert lim(c, speed=math.nan, gear=Gear.D).throttle == 0.5          # unknown speed: no speed limit


def test_unknown_source_is_a_programming_error():
    with pytest.raises(ValueError):
        lim(Command(), source="autopilot")


@pytest.mark.parametrize("kw", [dict(standstill_speed=0.0), dict(max_throttle=-0.1), dict(max_throttle=1.5),
                                dict(max_dt=math.nan), dict(overspeed_brake=2.0), dict(overspeed_margin=-1.0),
                                dict(max_steer_rate=0.0), dict(nominal_dt="0.02"), dict(max_speed_forward=True)])
def test_limits_config_is_validated(kw):
    with pytest.raises(ConfigError):
        LimitsConfig(**kw)


def test_limits_config_steer_rate():
    assert LimitsConfig().steer_rate(P) == pytest.approx(P.max_wheel_rate * P.steering_ratio)
    assert LimitsConfig(max_steer_rate=2.0).steer_rate(P) == 2.0
