"""Property tests of the supervisor over random tick sequences (NaN and inf included):

- every command is finite and within every limit (lock, steering rate, throttle cap and rise, pedals,
  brake wins, speed limit, gear only at standstill);
- no autonomous actuation outside engaged mode;
- a driver input while engaged yields the person's control within the same control tick."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from parkpilot.safety.limits import limit_command
from parkpilot.safety.supervisor import Mode, Supervisor, SupervisorConfig, SupervisorInputs
from parkpilot.types import Command, Gear

from test_supervisor import AUTO, LEFT_TURN, PERSON, STRAIGHT, STREAMS, cov, ego, ranges, supervisor_in

CFG = SupervisorConfig()
LIM = CFG.limits
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

nasty = st.sampled_from([math.nan, math.inf, -math.inf])
gears = st.sampled_from(list(Gear))


def num(lo, hi, nominal=None):
    base = st.floats(lo, hi, allow_nan=False)
    opts = ([st.just(nominal)] if nominal is not None else []) + [base, nasty]
    return st.one_of(*opts)


commands = st.builds(Command, num(-30.0, 30.0, 0.0), num(-0.5, 1.5, 0.0), num(-0.5, 1.5, 0.0), gears)


def _wild(t):
    """Per field: anything it may be (None, NaN, inf, out of range, stale, faulty)."""
    return dict(
        ego=st.one_of(st.none(), st.builds(
            lambda v, g, sw, wa, c: ego(t, v=v, gear=g, steering_wheel_angle=sw, wheel_angle=wa, cov=c),
            num(-8.0, 8.0, 0.3), gears, num(-10.0, 10.0, 0.0), num(-0.7, 0.7, 0.0),
            st.sampled_from([cov(), cov(sigma_xy=2.0), None, cov() * math.nan]))),
        driver_command=st.one_of(st.none(), commands),
        brake_pedal=num(0.0, 1.0),
        steer_torque=num(-5.0, 5.0),
        throttle_pedal=num(0.0, 1.0),
        auto_command=st.one_of(st.none(), commands),
        plan_t=st.one_of(st.none(), num(t - 1.0, t + 0.2)),
        plan_points=st.sampled_from([None, LEFT_TURN, -STRAIGHT, STRAIGHT * math.nan]),
        mpc_status=st.sampled_from(["fallback", "failed", "junk"]),
        stream_times=st.dictionaries(st.sampled_from(STREAMS), num(t - 0.5, t)),
        faults=st.sampled_from([("checksum:X",), ("a", "b")]),
        ultrasonic_ranges=st.lists(st.one_of(num(0.0, 5.0), st.just(math.inf)), min_size=12, max_size=12).map(tuple),
    )


@st.composite
def tick(draw, t):
    """The fields of one tick at time t: nominal (autonomy may engage, nothing in the way), with a few
    fields (often none) replaced by anything, and random driver flags and engage toggles."""
    kw = dict(ego=ego(t, v=draw(st.sampled_from([0.3, 0.3, 0.0]))), driver_command=PERSON, auto_command=AUTO, plan_t=t - 0.05, plan_points=STRAIGHT,
              stream_times={s: t - 0.01 for s in STREAMS}, ultrasonic_ranges=ranges())
    wild = _wild(t)
    for name in draw(st.one_of(st.just(set()), st.sets(st.sampled_from(sorted(wild)), max_size=3))):
        kw[name] = draw(wild[name])
    for flag in ("driver_brake", "driver_steer", "driver_throttle", "driver_gear"):
        kw[flag] = draw(st.sampled_from([False, False, False, True]))
    kw["engage_request"] = draw(st.booleans())
    return kw


@st.composite
def sequences(draw):
    n = draw(st.integers(1, 25))
    t, out = 0.0, []
    for _ in range(n):
        t += draw(st.sampled_from([0.02, 0.02, 0.0, 0.05, 0.3]))
        kw = draw(tick(t))
        kw["t"] = draw(st.one_of(st.just(t), st.just(t), st.just(t), nasty))
        out.append(SupervisorInputs(**kw))
    return out


def _check_limits(inp, out, prev, dt, gear_now):
    c = out.command
    assert all(math.isfinite(v) for v in (c.steering_wheel_angle, c.throttle, c.brake))
    assert math.isfinite(out.stopping_distance_m) and not math.isnan(out.collision_distance_m)
    lock = Supervisor().params.max_steering_wheel_angle
    assert abs(c.steering_wheel_angle) <= lock + 1e-9
    assert 0.0 <= c.throttle <= LIM.max_throttle and 0.0 <= c.brake <= 1.0
    assert c.throttle == 0.0 or c.brake == 0.0
    if prev is not None:
        rate = LIM.steer_rate(Supervisor().params)
        assert abs(c.steering_wheel_angle - prev.steering_wheel_angle) <= rate * dt + 1e-9
        assert c.throttle <= prev.throttle + LIM.throttle_rise_rate * dt + 1e-12
    v = inp.ego.v if inp.ego is not None else math.nan
    if c.gear != gear_now:
        assert abs(v) < LIM.standstill_speed
    if math.isfinite(v) and (v >= LIM.max_speed_forward or v <= -LIM.max_speed_reverse):
        assert c.throttle == 0.0


@SETTINGS
@given(sequences())
def test_every_command_within_limits_and_autonomy_only_when_engaged(seq):
    sup = Supervisor(CFG)
    prev, prev_t = None, None
    for inp in seq:
        t = inp.t if math.isfinite(inp.t) else (prev_t + LIM.nominal_dt if prev_t is not None else 0.0)
        dt = t - prev_t if prev_t is not None else LIM.nominal_dt
        dt = min(dt if dt >= 0.0 else LIM.nominal_dt, LIM.max_dt)
        gear_now = inp.ego.gear if inp.ego is not None else (prev.gear if prev is not None else None)
        was = sup.mode
        out = sup.step(inp)
        assert isinstance(out.mode, Mode) and out.mode == sup.mode
        _check_limits(inp, out, prev, dt, gear_now if gear_now is not None else out.command.gear)
        assert (out.source == "autonomy") == (out.mode == Mode.ENGAGED)
        if out.mode == Mode.ENGAGED and was != Mode.ENGAGED:
            assert any(e.kind == "engage" for e in out.events)
        prev, prev_t = out.command, t


@SETTINGS
@given(st.data())
def test_driver_input_while_engaged_is_the_persons_control_this_tick(data):
    sup = supervisor_in(Mode.ENGAGED)
    t, prev = 0.04, None
    for _ in range(data.draw(st.integers(0, 5))):            # a few engaged ticks with random autonomy
        t += 0.02
        out = sup.step(SupervisorInputs(**dict(_nominal_kw(t), auto_command=data.draw(
            st.builds(Command, st.floats(-9, 9), st.floats(0, 1), st.floats(0, 1), st.just(Gear.D))))))
        prev = out.command
    if sup.mode != Mode.ENGAGED:
        return
    t += 0.02
    kw = data.draw(tick(t))
    touch = data.draw(st.sets(st.sampled_from(["driver_brake", "driver_steer", "driver_throttle", "driver_gear"]),
                              min_size=1))
    kw.update({k: True for k in touch}, t=t)
    kw["driver_command"] = data.draw(st.one_of(commands, st.just(PERSON)))
    inp = SupervisorInputs(**kw)
    prev, dt = sup._prev, t - sup._prev_t
    out = sup.step(inp)
    if out.mode == Mode.EMERGENCY_STOP:                      # the emergency brake outranks everyone
        assert out.command.brake == 1.0
        return
    assert out.mode in (Mode.MANUAL, Mode.OVERRIDING) and out.source == "driver"
    assert any(e.kind == "takeover" for e in out.events)
    speed = inp.ego.v if inp.ego is not None and math.isfinite(inp.ego.v) else math.nan
    gear_now = inp.ego.gear if inp.ego is not None else prev.gear
    expected = limit_command(sup.params, inp.driver_command, speed=speed, current_gear=gear_now, prev=prev,
                             dt=dt, source="driver", config=LIM)
    assert out.command == expected


def _nominal_kw(t):
    return dict(t=t, ego=ego(t), driver_command=PERSON, auto_command=AUTO, plan_t=t - 0.05, plan_points=STRAIGHT,
                stream_times={s: t - 0.01 for s in STREAMS}, ultrasonic_ranges=ranges())


@SETTINGS
@given(st.lists(st.tuples(num(-1e6, 1e6), num(-1e3, 1e3), num(-1.0, 2.0), num(-1.0, 2.0)), min_size=1,
                max_size=30))
def test_nan_and_huge_inputs_never_give_nan_outputs(vals):
    sup = supervisor_in(Mode.ENGAGED)
    t = 0.04
    for v, sw, th, br in vals:
        t += 0.02
        cmd = Command(sw, th, br, Gear.D)
        out = sup.step(SupervisorInputs(t=t, ego=ego(t, v=v, steering_wheel_angle=sw, wheel_angle=sw / 15.0),
                                        driver_command=cmd, auto_command=cmd, plan_t=t - 0.05,
                                        plan_points=np.array([[v, sw]]), ultrasonic_ranges=(v,) * 12,
                                        stream_times={s: t for s in STREAMS}, steer_torque=sw))
        c = out.command
        assert all(math.isfinite(x) for x in (c.steering_wheel_angle, c.throttle, c.brake))
        assert (out.source == "autonomy") == (out.mode == Mode.ENGAGED)
