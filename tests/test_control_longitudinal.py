"""The pedal calibration table against the simulator's pedal map, and its inverse."""
import subprocess
import sys

import numpy as np
import pytest

from parkpilot.control import LongitudinalConfig, LongitudinalMap
from parkpilot.sim.dynamics import (STANDSTILL_SPEED, VehicleDynamics, VehicleState, drive_acceleration,
                                    resistive_deceleration)
from parkpilot.types import Command, Gear, VehicleParams

P = VehicleParams()


def sim_accel(v, throttle, brake, gear):
    """Steady-state signed acceleration of the simulator while moving in the gear's direction."""
    d = gear.direction
    return drive_acceleration(P, throttle, v, gear) - d * resistive_deceleration(P, brake, v)


@pytest.mark.parametrize("gear", [Gear.D, Gear.R])
def test_table_matches_simulator_map(gear):
    """Built from VehicleParams with control's own formulas: must equal the simulator's map."""
    lm = LongitudinalMap(P)
    d = gear.direction
    vmax = P.max_speed_forward if d > 0 else P.max_speed_reverse
    for s in np.linspace(0.0, vmax, 37):
        for u in np.linspace(0.0, 1.0, 11):
            for b in np.linspace(0.0, 1.0, 6):
                assert lm.accel(d * s, u, b, gear) == pytest.approx(sim_accel(d * s, u, b, gear), abs=1e-4)


@pytest.mark.parametrize("gear", [Gear.D, Gear.R])
def test_inverse_round_trip(gear):
    """steady_pedals(a) fed to the simulator's map gives a back, wherever a is reachable."""
    lm = LongitudinalMap(P)
    d = gear.direction
    vmax = P.max_speed_forward if d > 0 else P.max_speed_reverse
    n = 0
    for s in np.linspace(0.1, 0.9 * vmax, 15):
        for a in np.linspace(-6.0, 3.0, 19):
            lo = sim_accel(d * s, 0.0, 1.0, gear) * d
            hi = sim_accel(d * s, 1.0, 0.0, gear) * d
            if not lo + 1e-6 < a < hi - 1e-6:
                continue
            u, b = lm.steady_pedals(d * a, d * s, gear)
            assert u == 0.0 or b == 0.0
            assert sim_accel(d * s, u, b, gear) == pytest.approx(d * a, abs=2e-3)
            n += 1
    assert n > 100


def test_hold_at_standstill_against_creep():
    """In D/R the car creeps unless braked: asking for zero acceleration at standstill holds it."""
    for gear in (Gear.D, Gear.R):
        lm = LongitudinalMap(P)
        dyn = VehicleDynamics(P)
        s = VehicleState(gear=gear)
        for _ in range(200):
            u, b = lm.pedals(0.0, s.v, s.gear, 0.02)
            dyn.step(s, Command(0.0, u, b, gear), 0.02)
        assert s.v == 0.0
        assert lm.steady_pedals(0.0, 0.0, gear)[1] >= LongitudinalConfig().hold_brake
    # and without brake it does creep
    dyn, s = VehicleDynamics(P), VehicleState(gear=Gear.D)
    for _ in range(50):
        dyn.step(s, Command(0.0, 0.0, 0.0, Gear.D), 0.02)
    assert s.v > 0.2


@pytest.mark.parametrize("gear,a_des,v0", [(Gear.D, 1.0, 1.0), (Gear.D, -1.5, 3.0), (Gear.D, 0.3, 0.0),
                                           (Gear.R, -0.8, -0.5), (Gear.R, 1.0, -2.0)])
def test_closed_loop_acceleration_through_the_lag(gear, a_des, v0):
    """With the lag model, the simulator's acceleration settles on what was asked within ~0.4 s."""
    lm = LongitudinalMap(P)
    dyn = VehicleDynamics(P)
    s = VehicleState(v=v0, gear=gear)
    # let the powertrain settle on the current speed first (the lag model starts from zero drive)
    for _ in range(50):
        u, b = lm.pedals(0.0, s.v, gear, 0.02, 0.0)
        vv = s.v
        dyn.step(s, Command(0.0, u, b, gear), 0.02)
        s.v = vv                       # hold the speed while settling
    acc = []
    for _ in range(40):
        u, b = lm.pedals(a_des, s.v, gear, 0.02, a_des)
        dyn.step(s, Command(0.0, u, b, gear), 0.02)
        acc.append(s.accel)
        if abs(s.v) < STANDSTILL_SPEED and a_des * gear.direction < 0:
            break
    assert np.mean(acc[20:]) == pytest.approx(a_des, abs=0.05)


def test_control_does_not_import_sim():
    """Architecture rule: control runs on the real car too, so it may not depend on the simulator."""
    code = "import sys, parkpilot.control; print(any(m.startswith('parkpilot.sim') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
