"""The safety supervisor: every mode crossed with every event (table-driven and exhaustive), then the
sequences a table cannot show (hysteresis, timers, held keys, the soft and emergency stops end to end),
the configuration's validation and the event records."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from parkpilot.errors import ConfigError
from parkpilot.estimation import LABELS
from parkpilot.safety.limits import LimitsConfig
from parkpilot.safety.supervisor import (KINDS, Mode, MpcStatus, Supervisor, SupervisorConfig, SupervisorEvent,
                                         SupervisorInputs, UltrasonicMount)
from parkpilot.types import Command, EgoState, Gear, VehicleParams

P = VehicleParams()
N_US = 12
FRONT_INNER, REAR_INNER, FRONT_LEFT_OUTER = 1, 5, 0
STREAMS = ("imu", "wheel_speed", "steering", "ultrasonic", "gnss")
AUTO = Command(0.5, 0.2, 0.0, Gear.D)
PERSON = Command(-0.3, 0.0, 0.0, Gear.D)
CLOSE = 0.25     # an echo this close ahead: inside the stopping distance at 0.3 m/s, not at standstill


def cov(sigma_xy=0.1, sigma_yaw=0.01, sigma_v=0.05) -> np.ndarray:
    d = np.full(len(LABELS), 1e-4)
    d[LABELS.index("x")] = d[LABELS.index("y")] = sigma_xy ** 2 / 2
    d[LABELS.index("yaw")] = sigma_yaw ** 2
    d[LABELS.index("v")] = sigma_v ** 2
    return np.diag(d)


def ego(t, v=0.3, gear=Gear.D, **kw) -> EgoState:
    kw.setdefault("cov", cov())
    kw.setdefault("cov_labels", LABELS)
    return EgoState(t=t, x=10.0, y=5.0, yaw=0.3, v=v, gear=gear, **kw)


def ranges(**at) -> tuple[float, ...]:
    r = [math.inf] * N_US
    for i, v in at.items():
        r[int(i[1:])] = v
    return tuple(r)


STRAIGHT = np.stack([np.linspace(0.5, 10.0, 20), np.zeros(20)], axis=1)
_R = 5.0
LEFT_TURN = np.array([[_R * math.sin(a), _R * (1 - math.cos(a))] for a in np.linspace(0.05, 1.5, 30)])


def nominal(t: float, **kw) -> SupervisorInputs:
    """A tick in which everything is fine: autonomy may engage, nothing is in the way, nobody touches."""
    base = dict(t=t, ego=ego(t), driver_command=PERSON, auto_command=AUTO, plan_t=t - 0.05, plan_points=STRAIGHT,
                mpc_status=MpcStatus.OK, stream_times={s: t - 0.01 for s in STREAMS},
                ultrasonic_ranges=ranges())
    base.update(kw)
    return SupervisorInputs(**base)


# --- events: each a function of the tick time giving the tweaks of one tick (or a list of ticks) -----

def _streams(t, **change):
    d = {s: t - 0.01 for s in STREAMS}
    d.update(change)
    return {k: v for k, v in d.items() if v is not None}


PROBLEMS = {   # name -> (tweak(t), expected reason token): each forbids autonomy
    "no_state": (lambda t: dict(ego=None), "no_state"),
    "ekf_uncertain_xy": (lambda t: dict(ego=ego(t, cov=cov(sigma_xy=1.0))), "ekf_uncertain:xy"),
    "ekf_uncertain_yaw": (lambda t: dict(ego=ego(t, cov=cov(sigma_yaw=0.5))), "ekf_uncertain:yaw"),
    "ekf_uncertain_v": (lambda t: dict(ego=ego(t, cov=cov(sigma_v=2.0))), "ekf_uncertain:v"),
    "ekf_no_covariance": (lambda t: dict(ego=ego(t, cov=None)), "ekf_no_covariance"),
    "ekf_covariance_shape": (lambda t: dict(ego=ego(t, cov=np.eye(3))), "ekf_covariance_shape"),
    "timeout_imu": (lambda t: dict(stream_times=_streams(t, imu=t - 0.5)), "sensor_timeout:imu"),
    "timeout_wheel_speed": (lambda t: dict(stream_times=_streams(t, wheel_speed=t - 0.5)),
                            "sensor_timeout:wheel_speed"),
    "timeout_ultrasonic": (lambda t: dict(stream_times=_streams(t, ultrasonic=t - 0.5)),
                           "sensor_timeout:ultrasonic"),
    "missing_steering": (lambda t: dict(stream_times=_streams(t, steering=None)), "sensor_timeout:steering"),
    "no_plan": (lambda t: dict(plan_t=None, plan_points=None), "no_plan"),
    "plan_stale": (lambda t: dict(plan_t=t - 0.6), "plan_stale"),
    "plan_from_future": (lambda t: dict(plan_t=t + 1.0), "plan_stale"),
    "plan_points_shape": (lambda t: dict(plan_points=np.zeros(5)), "plan_points_shape"),
    "mpc_failed": (lambda t: dict(mpc_status=MpcStatus.FAILED), "mpc_failed"),
    "mpc_status_unknown": (lambda t: dict(mpc_status="exploded"), "mpc_failed"),
    "fault_checksum": (lambda t: dict(faults=("checksum:EPS_STATUS",)), "fault:checksum:EPS_STATUS"),
    "fault_counter": (lambda t: dict(faults=("counter:BRAKE_1", "timeout:GEAR")), "fault:counter:BRAKE_1"),
    "nan_auto": (lambda t: dict(auto_command=Command(math.nan, 0.2, 0.0)), "non_finite:auto_command"),
    "inf_auto": (lambda t: dict(auto_command=Command(0.0, math.inf, 0.0)), "non_finite:auto_command"),
    "nan_person": (lambda t: dict(driver_command=Command(0.0, 0.0, math.nan)), "non_finite:driver_command"),
    "nan_ego": (lambda t: dict(ego=ego(t, yaw_rate=math.nan)), "non_finite:ego.yaw_rate"),
    "nan_speed": (lambda t: dict(ego=ego(t, v=math.nan)), "non_finite:ego.v"),
    "nan_cov": (lambda t: dict(ego=ego(t, cov=cov() * math.nan)), "non_finite:ego.cov"),
    "nan_plan": (lambda t: dict(plan_points=STRAIGHT * math.nan), "non_finite:plan_points"),
    "nan_plan_t": (lambda t: dict(plan_t=math.nan), "non_finite:plan_t"),
    "nan_stream": (lambda t: dict(stream_times=_streams(t, imu=math.nan)), "non_finite:stream_times.imu"),
    "nan_ultrasonic": (lambda t: dict(ultrasonic_ranges=ranges(r3=math.nan)), "non_finite:ultrasonic_ranges"),
    "nan_torque": (lambda t: dict(steer_torque=math.nan), "non_finite:steer_torque"),
    "nan_t": (lambda t: dict(t=math.nan), "non_finite:t"),
    "no_autonomous_command": (lambda t: dict(auto_command=None), "no_autonomous_command"),
    "ultrasonic_count_mismatch": (lambda t: dict(ultrasonic_ranges=(math.inf,) * 3), "ultrasonic_count_mismatch"),
}

DRIVER = {
    "brake_key": dict(driver_brake=True, driver_command=Command(0.0, 0.0, 0.8, Gear.D)),
    "brake_pedal": dict(brake_pedal=0.3, driver_command=Command(0.0, 0.0, 0.3, Gear.D)),
    "gear_key": dict(driver_gear=True, driver_command=Command(0.0, 0.0, 0.0, Gear.R)),
    "steer_key": dict(driver_steer=True, driver_command=Command(1.0, 0.0, 0.0, Gear.D)),
    "steer_torque": dict(steer_torque=-2.0, driver_command=Command(-1.0, 0.0, 0.0, Gear.D)),
    "throttle_key": dict(driver_throttle=True, driver_command=Command(0.0, 0.3, 0.0, Gear.D)),
    "throttle_pedal": dict(throttle_pedal=0.3, driver_command=Command(0.0, 0.3, 0.0, Gear.D)),
}
DISENGAGING = ("brake_key", "brake_pedal", "gear_key")

M, E, O, S, X = Mode.MANUAL, Mode.ENGAGED, Mode.OVERRIDING, Mode.SOFT_STOP, Mode.EMERGENCY_STOP
d, a, s, x, h = "driver", "autonomy", "soft_stop", "emergency", "hold"
MODES = (M, E, O, S, X)
IDLE = {M: (M, d), E: (E, a), O: (O, d), S: (S, s), X: (X, x)}
REFUSING = (M, O, X)      # modes in which an engage request is refused (engaged/soft stop: it disengages)


_ABBR = {"M": M, "E": E, "O": O, "S": S, "X": X}


def _row(**change):
    """IDLE with the given modes' outcomes changed (keys: M E O S X)."""
    r = dict(IDLE)
    r.update({_ABBR[k]: v for k, v in change.items()})
    return r


# event name -> (ticks: list of tweak(t) functions, {mode: (next mode, command source)},
#                (reason token, modes whose events or mode reasons must name it) or None)
EVENTS: dict[str, tuple[list, dict, tuple | None]] = {
    "idle": ([lambda t: {}], IDLE, None),
    "engage_ok": ([lambda t: dict(engage_request=True)],
                  _row(M=(E, a), E=(M, d), O=(O, d), S=(M, d), X=(X, x)), None),
    "engage_held": ([lambda t: dict(engage_request=True, ego=ego(t, v=2.0)), lambda t: dict(engage_request=True)],
                    _row(E=(M, d), S=(M, d)), None),
    "engage_refused_speed": ([lambda t: dict(engage_request=True, ego=ego(t, v=1.5))],
                             _row(E=(M, d), S=(M, d)), ("speed_too_high", REFUSING)),
    "engage_refused_driver_input": ([lambda t: dict(engage_request=True, **DRIVER["throttle_key"])],
                                    _row(E=(O, d), S=(M, d)), ("driver_input:throttle", (M, E, O, X))),
    "speed_high_no_request": ([lambda t: dict(ego=ego(t, v=1.5))], IDLE, None),
    "mpc_fallback": ([lambda t: dict(mpc_status=MpcStatus.FALLBACK)], IDLE, None),
    "mpc_fallback_str": ([lambda t: dict(mpc_status="fallback")], IDLE, None),
    "steer_released": ([lambda t: dict(driver_steer=False)], _row(O=(M, d)), None),
    "no_driver_command": ([lambda t: dict(driver_command=None)], _row(M=(M, h), O=(O, h)), None),
    "obstacle_front": ([lambda t: dict(ultrasonic_ranges=ranges(r1=CLOSE))], {m: (X, x) for m in MODES},
                       ("obstacle_ahead", MODES)),
    "obstacle_front_reversing": ([lambda t: dict(ego=ego(t, v=-0.3, gear=Gear.R), plan_points=-STRAIGHT,
                                                 ultrasonic_ranges=ranges(r1=CLOSE))],
                                 IDLE, None),
    "obstacle_rear_reversing": ([lambda t: dict(ego=ego(t, v=-0.3, gear=Gear.R), plan_points=-STRAIGHT,
                                                ultrasonic_ranges=ranges(r5=CLOSE))],
                                {m: (X, x) for m in MODES}, ("obstacle_ahead", MODES)),
    "obstacle_rear": ([lambda t: dict(ultrasonic_ranges=ranges(r5=CLOSE))], IDLE, None),
    "obstacle_far": ([lambda t: dict(ultrasonic_ranges=ranges(r1=1.0))], IDLE, None),
    "plan_collision": ([lambda t: dict(ego=ego(t, v=1.0), plan_points=LEFT_TURN,
                                       ultrasonic_ranges=ranges(r0=0.5))], _row(E=(X, x)), ("plan_collision", (E,))),
    # reported in P, but D was sent last: the car is about to move forward into it
    "parked_obstacle": ([lambda t: dict(ego=ego(t, v=0.0, gear=Gear.P), ultrasonic_ranges=ranges(r1=0.05))],
                        {m: (X, x) for m in MODES}, ("obstacle_ahead", MODES)),
    "standstill_clear": ([lambda t: dict(ego=ego(t, v=0.0))], _row(X=(M, d)), None),
    "standstill_blocked": ([lambda t: dict(ego=ego(t, v=0.0), ultrasonic_ranges=ranges(r1=CLOSE))], IDLE, None),
    "standstill_held": ([lambda t: dict(ego=ego(t, v=0.0)), lambda t: dict(ego=ego(t + 1.1, v=0.0), t=t + 1.1)],
                        _row(S=(M, d), X=(M, d)), None),
    "moving_held": ([lambda t: {}, lambda t: dict(t=t + 1.1, ego=ego(t + 1.1))], IDLE, None),
}
for _name, (_tweak, _token) in PROBLEMS.items():
    EVENTS[f"watchdog_{_name}"] = ([_tweak], _row(E=(S, s)), None)
    EVENTS[f"engage_refused_{_name}"] = ([lambda t, f=_tweak: dict(f(t), engage_request=True)],
                                         _row(E=(M, d), S=(M, d)), (_token, REFUSING))
for _name, _tw in DRIVER.items():
    _to = M if _name in DISENGAGING else O
    EVENTS[f"driver_{_name}"] = ([lambda t, tw=_tw: dict(tw)], _row(E=(_to, d), O=(_to, d), S=(M, d)), None)
# A person's NaN command is not a watchdog of theirs in manual (clamped to full brake), but it is one of
# the inputs, so an engaged car soft-stops; no change needed. The unknown speed in the EMERGENCY row of
# nan_speed keeps the stop held (standstill cannot be confirmed): IDLE already says so.

T_SETUP = 0.0
T_EVENT = 1.0


def _setup_ticks(mode: Mode) -> list[SupervisorInputs]:
    """Ticks from a fresh supervisor into `mode`, ending well before T_EVENT (the engage key released)."""
    ts = [T_SETUP + 0.02 * i for i in range(4)]
    engaged = [nominal(ts[0]), nominal(ts[1], engage_request=True), nominal(ts[2])]
    if mode == M:
        return [nominal(ts[0])]
    if mode == E:
        return engaged
    if mode == O:
        return engaged + [nominal(ts[3], **DRIVER["steer_key"])]
    if mode == S:
        return engaged + [nominal(ts[3], plan_t=ts[3] - 1.0)]
    return [nominal(ts[0]), nominal(ts[1], ultrasonic_ranges=ranges(r1=CLOSE))]


def _hold_tweaks(mode: Mode) -> dict:
    """What keeps the mode going during the event ticks (the person keeps steering while overriding)."""
    return dict(DRIVER["steer_key"]) if mode == O else {}


def supervisor_in(mode: Mode) -> Supervisor:
    sup = Supervisor(SupervisorConfig(), P)
    for inp in _setup_ticks(mode):
        sup.step(inp)
    assert sup.mode == mode
    return sup


CASES = [(m, ev) for m in MODES for ev in EVENTS]


@pytest.mark.parametrize("mode,event", CASES, ids=[f"{m.value}-{e}" for m, e in CASES])
def test_mode_x_event(mode, event):
    ticks, expected, check = EVENTS[event]
    assert set(expected) == set(MODES)
    sup = supervisor_in(mode)
    before = sup.mode
    for i, tweak in enumerate(ticks):
        t = T_EVENT + 0.02 * i
        kw = dict(_hold_tweaks(mode))
        kw.update(tweak(t))
        out = sup.step(nominal(kw.pop("t", t), **kw))
        # every mode change is an event naming both modes, with reasons
        assert all(e.reasons for e in out.events) and all(e.kind in KINDS for e in out.events)
        for e in out.events:                           # the events chain from the mode before to the mode after
            assert e.from_mode == before
            before = e.to_mode
        assert out.mode == before
        # no autonomous actuation outside engaged mode; the command is always finite
        assert (out.source == "autonomy") == (out.mode == E)
        c = out.command
        assert all(math.isfinite(v) for v in (c.steering_wheel_angle, c.throttle, c.brake))
    assert (out.mode, out.source) == expected[mode]
    if check is not None and mode in check[1]:
        found = [r for e in out.events for r in e.reasons] + list(out.reasons)
        assert check[0] in found, (check[0], out.events)


def test_table_covers_every_problem_and_driver_input_in_every_mode():
    names = set(EVENTS)
    assert all(f"watchdog_{p}" in names and f"engage_refused_{p}" in names for p in PROBLEMS)
    assert all(f"driver_{k}" in names for k in DRIVER)
    assert len(CASES) == len(MODES) * len(EVENTS) and len(EVENTS) > 80


# --- what the table cannot show -------------------------------------------------------------------

def run(sup, ticks):
    return [sup.step(inp) for inp in ticks]


def test_engage_records_and_refusal_reasons_all_listed():
    sup = Supervisor()
    out = sup.step(nominal(0.0, engage_request=True, plan_t=None, mpc_status="failed", ego=ego(0.0, v=2.0)))
    assert out.mode == M
    (ev,) = out.events
    assert ev.kind == "engage_refused" and ev.from_mode == ev.to_mode == M
    assert {"no_plan", "mpc_failed", "speed_too_high"} <= set(ev.reasons)
    assert ev.to_dict() == {"t": 0.0, "kind": "engage_refused", "from": "manual", "to": "manual",
                            "reasons": list(ev.reasons)}
    out = sup.step(nominal(0.02))                       # release the key
    out = sup.step(nominal(0.04, engage_request=True))  # press again: fresh toggle, all fine
    assert out.mode == E and out.events[0].kind == "engage" and out.reasons == ("driver_toggle",)
    assert out.source == "autonomy" and out.command.throttle == pytest.approx(0.04)    # throttle rise rate


def test_held_toggle_never_engages_and_toggle_disengages():
    sup = Supervisor()
    sup.step(nominal(0.0, engage_request=True, ego=ego(0.0, v=3.0)))        # refused: too fast
    outs = run(sup, [nominal(0.02 * i, engage_request=True) for i in range(1, 20)])   # still held
    assert all(o.mode == M and not o.events for o in outs)
    sup.step(nominal(0.5))
    assert sup.step(nominal(0.52, engage_request=True)).mode == E
    assert sup.step(nominal(0.54, engage_request=True)).mode == E           # held: no toggle
    sup.step(nominal(0.56))
    out = sup.step(nominal(0.58, engage_request=True))
    assert out.mode == M and out.events[0].kind == "disengage" and out.source == "driver"


def test_takeover_hands_the_person_their_command_this_tick():
    sup = supervisor_in(E)
    out = sup.step(nominal(1.0, **DRIVER["brake_key"]))
    assert out.mode == M and out.source == "driver" and out.command.brake == 0.8
    assert out.events[0].kind == "takeover" and out.events[0].reasons == ("driver_brake",)
    sup = supervisor_in(E)
    out = sup.step(nominal(1.0, **DRIVER["steer_key"]))
    assert out.mode == O and out.source == "driver" and out.command.throttle == 0.0
    out = sup.step(nominal(1.02, **DRIVER["steer_key"]))
    assert out.mode == O and not out.events
    out = sup.step(nominal(1.04))
    assert out.mode == M and out.events[0].kind == "override_end"
    assert sup.step(nominal(1.06)).mode == M                                # autonomy never resumes by itself


def test_brake_while_overriding_goes_to_manual():
    sup = supervisor_in(O)
    out = sup.step(nominal(1.0, **DRIVER["steer_key"], driver_brake=True))
    assert out.mode == M and set(out.events[0].reasons) == {"driver_brake", "driver_steer"}


def test_steer_torque_hysteresis():
    sup = supervisor_in(E)
    assert sup.step(nominal(1.0, steer_torque=0.9)).mode == E              # below on: nothing
    assert sup.step(nominal(1.02, steer_torque=-1.2)).mode == O            # above on: override
    assert sup.step(nominal(1.04, steer_torque=0.6)).mode == O             # between: still on
    assert sup.step(nominal(1.06, steer_torque=math.nan)).mode == O        # unknown: keep
    assert sup.step(nominal(1.08, steer_torque=0.4)).mode == M             # below off: input ended
    sup = supervisor_in(E)
    assert sup.step(nominal(1.0, steer_torque=0.7)).mode == E              # between, never on: nothing
    assert sup.step(nominal(1.02, steer_torque=None)).mode == E


@pytest.mark.parametrize("field,on,mid,off", [("brake_pedal", 0.06, 0.03, 0.01),
                                              ("throttle_pedal", 0.06, 0.03, 0.01)])
def test_pedal_hysteresis(field, on, mid, off):
    cfg = SupervisorConfig()
    sup = Supervisor(cfg)
    sup.step(nominal(0.0, **{field: mid}))
    assert sup._hyst[field.split("_")[0]] is False
    sup.step(nominal(0.02, **{field: on}))
    assert sup._hyst[field.split("_")[0]] is True
    sup.step(nominal(0.04, **{field: mid}))
    assert sup._hyst[field.split("_")[0]] is True
    sup.step(nominal(0.06, **{field: off}))
    assert sup._hyst[field.split("_")[0]] is False


def test_soft_stop_decelerates_holds_then_hands_over():
    sup = supervisor_in(E)
    out = sup.step(nominal(0.06, mpc_status="failed"))
    assert out.mode == S and out.events[0].kind == "soft_stop" and out.reasons == ("mpc_failed",)
    assert out.command.throttle == 0.0 and 0.0 < out.command.brake < 0.1    # ramped (jerk)
    brakes, t = [], 0.06
    for v in (0.28, 0.26, 0.24, 0.2, 0.16, 0.12, 0.08, 0.0):
        t += 0.02
        out = sup.step(nominal(t, ego=ego(t, v=v)))
        brakes.append(out.command.brake)
    target = (2.0 + P.creep_accel) / P.max_decel
    assert max(brakes[:-1]) == pytest.approx(target) and out.mode == S
    assert np.all(np.diff(brakes) <= 3.0 * 0.02 + 1e-9)
    t_still = t
    for k in range(1, 50):
        t = t_still + 0.02 * k
        out = sup.step(nominal(t, ego=ego(t, v=0.0)))
        assert out.mode == S and out.command.brake <= 0.4
    t = t_still + 1.01
    out = sup.step(nominal(t, ego=ego(t, v=0.0)))
    assert out.mode == M and out.events[0].kind == "soft_stop_done" and out.source == "driver"


def test_soft_stop_timer_restarts_when_the_car_moves_again():
    sup = supervisor_in(S)
    sup.step(nominal(1.0, ego=ego(1.0, v=0.0)))
    sup.step(nominal(1.5, ego=ego(1.5, v=0.2)))                             # rolled: timer resets
    assert sup.step(nominal(2.1, ego=ego(2.1, v=0.0))).mode == S
    assert sup.step(nominal(3.2, ego=ego(3.2, v=0.0))).mode == M


def test_driver_input_during_soft_stop_hands_control_straight_back():
    for tweak in [DRIVER[k] for k in DRIVER] + [dict(engage_request=True)]:
        sup = supervisor_in(S)
        out = sup.step(nominal(1.0, **tweak))
        assert out.mode == M and out.events[0].kind == "handback" and out.source == "driver"


def test_emergency_full_brake_at_once_hold_until_standstill_and_clear():
    sup = supervisor_in(E)
    out = sup.step(nominal(1.0, ultrasonic_ranges=ranges(r1=CLOSE)))
    assert out.mode == X and out.source == "emergency"
    assert (out.command.throttle, out.command.brake, out.command.gear) == (0.0, 1.0, Gear.D)
    assert out.events[0].kind == "emergency_stop" and out.reasons == ("obstacle_ahead", "plan_collision")
    assert out.collision_distance_m <= out.stopping_distance_m
    # the obstacle vanishes but the car still moves: hold; the person's throttle is ignored
    out = sup.step(nominal(1.02, **DRIVER["throttle_key"]))
    assert out.mode == X and out.command.brake == 1.0 and out.command.throttle == 0.0
    # standstill but the obstacle is still close (inside the clear hysteresis): hold
    out = sup.step(nominal(1.04, ego=ego(1.04, v=0.0), ultrasonic_ranges=ranges(r1=CLOSE)))
    assert out.mode == X and out.stopping_distance_m < out.collision_distance_m
    # the person steers (passes) and shifts to R at standstill (passes), brake stays full
    out = sup.step(nominal(1.06, ego=ego(1.06, v=0.0), ultrasonic_ranges=ranges(r1=CLOSE), driver_steer=True,
                           driver_gear=True, driver_command=Command(0.05, 0.0, 0.0, Gear.R)))
    assert out.mode == X and out.command == Command(0.05, 0.0, 1.0, Gear.R)
    # in R the obstacle is behind the motion: clear
    out = sup.step(nominal(1.08, ego=ego(1.08, v=0.0, gear=Gear.R), ultrasonic_ranges=ranges(r1=CLOSE)))
    assert out.mode == M and out.events[0].kind == "emergency_clear"


def test_in_park_with_park_sent_the_car_cannot_move_into_an_obstacle():
    sup = Supervisor(SupervisorConfig(), P)
    parked = dict(ego=ego(0.0, v=0.0, gear=Gear.P), driver_command=Command(0.0, 0.0, 0.0, Gear.P))
    sup.step(nominal(0.0, **parked))
    out = sup.step(nominal(0.02, **dict(parked, ego=ego(0.02, v=0.0, gear=Gear.P)),
                           ultrasonic_ranges=ranges(r1=0.05)))
    assert out.mode == M and out.collision_distance_m == math.inf


def test_a_shift_in_flight_is_judged_and_held_by_the_gear_sent():
    """Regression: engaged at standstill facing an obstacle, the policy shifts to R to back away. The car
    still reports D for a tick; judging by the reported gear made it an emergency stop, and the stop's
    hold sent D again, undoing the shift: the car flipped D/R every tick and never moved."""
    sup = supervisor_in(E)
    back = dict(auto_command=Command(0.0, 0.1, 0.0, Gear.R), plan_points=-STRAIGHT)
    still = dict(back, ultrasonic_ranges=ranges(r1=0.15))
    out = sup.step(nominal(1.0, ego=ego(1.0, v=0.0, gear=Gear.D), **still))       # R asked, D reported
    assert out.mode == E and out.command.gear == Gear.R
    out = sup.step(nominal(1.02, ego=ego(1.02, v=0.0, gear=Gear.D), **still))      # the report lags
    assert out.mode == E and out.command.gear == Gear.R
    # an emergency stop during the shift holds the gear sent, not the one reported
    out = sup.step(nominal(1.04, ego=ego(1.04, v=0.0, gear=Gear.D), ultrasonic_ranges=ranges(r5=0.05), **back))
    assert out.mode == X and out.command.gear == Gear.R and out.command.brake == 1.0
    # and asking D again (towards the first obstacle) at standstill is judged forward
    sup = supervisor_in(E)
    out = sup.step(nominal(1.0, ego=ego(1.0, v=0.0, gear=Gear.R), ultrasonic_ranges=ranges(r1=0.05)))
    assert out.mode == X and "obstacle_ahead" in out.reasons


def test_emergency_gear_not_passed_while_moving():
    sup = supervisor_in(X)
    out = sup.step(nominal(1.0, driver_gear=True, driver_command=Command(0.0, 0.0, 0.0, Gear.R)))
    assert out.command.gear == Gear.D and out.command.brake == 1.0


def test_emergency_without_state_is_held():
    sup = supervisor_in(X)
    out = sup.step(nominal(1.0, ego=None))
    assert out.mode == X and out.command.brake == 1.0 and out.command.gear == Gear.D


def test_emergency_in_manual_can_be_switched_off():
    sup = Supervisor(SupervisorConfig(emergency_in_manual=False))
    out = sup.step(nominal(0.0, ultrasonic_ranges=ranges(r1=CLOSE)))
    assert out.mode == M and out.collision_distance_m < out.stopping_distance_m
    sup.step(nominal(0.02))
    assert sup.step(nominal(0.04, engage_request=True)).mode == E
    assert sup.step(nominal(0.06, ultrasonic_ranges=ranges(r1=CLOSE))).mode == X


def test_no_state_before_the_first_fix():
    sup = Supervisor()
    out = sup.step(SupervisorInputs(t=0.0))
    assert out.mode == M and out.source == "hold" and out.command == Command(0.0, 0.0, 0.4, Gear.P)
    out = sup.step(SupervisorInputs(t=0.02, driver_command=Command(3.0, 0.0, 0.0, Gear.D)))
    assert out.source == "driver" and out.command.gear == Gear.P      # speed unknown: no gear change
    assert out.command.steering_wheel_angle == pytest.approx(P.max_wheel_rate * P.steering_ratio * 0.02)


def test_soft_stop_without_state_keeps_braking_and_hold_uses_last_steer():
    sup = supervisor_in(E)
    prev = sup.step(nominal(1.0)).command
    out = sup.step(nominal(1.02, ego=None))
    assert out.mode == S and out.reasons[0] == "no_state" and out.command.gear == Gear.D
    assert out.command.steering_wheel_angle == prev.steering_wheel_angle
    out = sup.step(nominal(1.04, ego=ego(1.04, steering_wheel_angle=math.nan)))
    assert out.mode == S and out.command.steering_wheel_angle == prev.steering_wheel_angle


def test_non_finite_time_is_bridged():
    sup = supervisor_in(E)
    out = sup.step(nominal(math.nan))
    assert out.mode == S and "non_finite:t" in out.reasons
    assert out.events and all(e.t == pytest.approx(0.04 + 0.02) for e in out.events)
    sup = Supervisor()
    assert sup.step(nominal(math.nan)).events == ()


def test_non_number_fields_count_as_non_finite():
    sup = supervisor_in(E)
    out = sup.step(nominal(1.0, ego=ego(1.0, accel=None)))
    assert out.mode == S and "non_finite:ego.accel" in out.reasons


def test_fault_events_only_when_a_fault_appears():
    sup = Supervisor()
    out = sup.step(nominal(0.0, faults=("checksum:A",)))
    assert [(e.kind, e.reasons) for e in out.events] == [("fault", ("checksum:A",))]
    assert sup.step(nominal(0.02, faults=("checksum:A",))).events == ()
    out = sup.step(nominal(0.04, faults=("checksum:A", "counter:B")))
    assert [e.reasons for e in out.events] == [("counter:B",)]
    assert sup.step(nominal(0.06)).events == ()


def test_covariance_optional_and_partial_labels():
    sup = Supervisor(SupervisorConfig(require_covariance=False))
    sup.step(nominal(0.0, ego=ego(0.0, cov=None)))
    assert sup.step(nominal(0.02, engage_request=True, ego=ego(0.02, cov=None))).mode == E
    sup = Supervisor()
    out = sup.step(nominal(0.0, engage_request=True, ego=ego(0.0, cov=np.eye(1) * 9.0, cov_labels=("gyro_bias",))))
    assert out.mode == E


def test_reset_starts_over():
    sup = supervisor_in(X)
    sup.reset()
    assert sup.mode == M and sup.reasons == ("initial",)
    assert sup.step(nominal(0.0, engage_request=True)).mode == E


def test_custom_mounts_and_stream_timeouts_as_mapping():
    cfg = SupervisorConfig(stream_timeouts={"imu": 0.1}, ultrasonic_mounts=(UltrasonicMount("f", 3.75, 0.0, 0.0),))
    assert cfg.stream_timeouts == (("imu", 0.1),)
    sup = Supervisor(cfg)
    out = sup.step(nominal(0.0, ultrasonic_ranges=(0.2,), stream_times={"imu": 0.0}))
    assert out.mode == X


@pytest.mark.parametrize("kw", [
    dict(limits="fast"), dict(engage_max_speed=0.0), dict(plan_max_age_s=math.inf), dict(reaction_s=-0.1),
    dict(steer_torque_off=1.0), dict(brake_pedal_off=0.1), dict(throttle_pedal_on=0.01), dict(hold_brake=1.5),
    dict(brake_pedal_on=1.2, brake_pedal_off=0.5), dict(stream_timeouts=(("imu", 0.0),)),
    dict(stream_timeouts=(("imu",),)), dict(stream_timeouts={"imu": math.nan}), dict(stream_timeouts=((1, 0.1),)),
    dict(ultrasonic_mounts=(UltrasonicMount("a", math.nan, 0.0, 0.0),)), dict(ultrasonic_mounts=((1.0, 0.0, 0.0),)),
    dict(sweep_step_m=0.0), dict(sweep_max_m=-1.0)])
def test_config_is_validated(kw):
    with pytest.raises(ConfigError):
        SupervisorConfig(**kw)


@pytest.mark.parametrize("kw", [dict(emergency_decel=9.0), dict(soft_stop_decel=8.5)])
def test_config_checked_against_the_car(kw):
    with pytest.raises(ConfigError):
        Supervisor(SupervisorConfig(**kw), P)


def test_config_defaults_are_frozen_and_documented():
    cfg = SupervisorConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.plan_max_age_s = 1.0
    assert cfg.plan_max_age_s == 0.5 and isinstance(cfg.limits, LimitsConfig)
    for f in dataclasses.fields(SupervisorConfig):
        assert f.name in SupervisorConfig.__doc__ or f.name in ("limits",) or f.name.startswith(
            ("max_sigma", "steer_torque", "brake_pedal", "throttle_pedal")), f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        nominal(0.0).t = 1.0
    assert isinstance(SupervisorEvent(0.0, "engage", M, E, ()).to_dict(), dict)
