"""Fault injection on the virtual bus: the simulated car's ECUs (sim/can_ecus.py) send damaged traffic,
CanVehicle's integrity layer names it, and the supervisor soft-stops within 100 ms of simulated time
with that reason. Nothing actuates while the supervisor is not in an actuating mode: every command
frame parkpilot sends then has its enable bits clear. The person's inputs on the car's own controls
(brake pedal, steering torque) take over as on the real car."""
from __future__ import annotations

import pytest

from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.estimation import Ekf
from parkpilot.loop import DriveLoop
from parkpilot.safety.supervisor import Supervisor
from parkpilot.sim.vehicle import SimVehicleConfig
from parkpilot.sim_can import SimCanVehicle
from parkpilot.types import Command, Gear, VehicleParams

ENABLES = {"STEER_COMMAND": "STEER_REQ_ENABLE", "LONG_COMMAND": "LONG_REQ_ENABLE", "GEAR_COMMAND": "GEAR_REQ_ENABLE"}
ACTUATING = {"engaged", "soft_stop", "emergency_stop"}


def _enables(vehicle) -> dict[str, int]:
    codec = vehicle.can.codec
    out = {}
    for msg in vehicle.raw_frames:
        spec = codec.specs.get(msg.arbitration_id)
        if spec is not None and spec.name in ENABLES and not msg.is_rx:
            out[spec.name] = int(codec.decode(spec.frame_id, msg.data)[ENABLES[spec.name]])
    return out


class Drive:
    def __init__(self, scene, seed=1):
        p = VehicleParams()
        ep = sample_episode(scene, seed, EpisodeConfig(distance_class="short"), p)
        self.vehicle = SimCanVehicle(scene, ep, p, SimVehicleConfig(render_cameras=False))
        self.sup = Supervisor(params=p)           # the loop hands it the vehicle's faults and raw inputs
        expert = ExpertDriver.for_episode(scene, ep, p, ExpertConfig())
        self.loop = DriveLoop(self.vehicle, Ekf(p), expert, supervisor=self.sup, goal=ep.target, auto_engage=True)
        self.ticks = []

    def step(self):
        tick = self.loop.step()
        en = _enables(self.vehicle)
        assert set(en) == set(ENABLES)                     # every tick: all three commands, fresh
        if tick.mode in ACTUATING:
            assert set(en.values()) == {1}, (tick.t, tick.mode, en)
        else:
            assert set(en.values()) == {0}, (tick.t, tick.mode, en)   # nothing actuates while disengaged
        self.ticks.append(tick)
        return tick

    def until(self, pred, max_s):
        t_end = self.vehicle.t + max_s
        while self.vehicle.t < t_end:
            tick = self.step()
            if pred(tick):
                return tick
        return None

    def engage(self):
        tick = self.until(lambda k: k.mode == "engaged" and abs(k.ego.v) > 0.2, 20.0)
        assert tick is not None, "the expert never engaged over CAN"
        return tick

    def close(self):
        self.vehicle.close()


@pytest.fixture
def drive(default_scene):
    d = Drive(default_scene)
    yield d
    d.close()


FAULTS = [
    ("checksum", "ESC_IMU", {"count": 1}, "checksum:ESC_IMU"),
    # a repeated counter on a message whose payload changes every frame (the IMU's noise): on one that may
    # repeat its values (wheel speeds at a steady speed) the repeat is byte-identical, which reads as frozen
    ("counter_repeat", "ESC_IMU", {"count": 1}, "counter_repeat:ESC_IMU"),
    ("counter_skip", "STEERING_SENSOR", {"count": 1}, "counter_skip:STEERING_SENSOR"),
    ("drop", "POWERTRAIN", {}, "timeout:POWERTRAIN"),
    ("frozen", "EPS_STATUS", {}, "frozen:EPS_STATUS"),
    ("out_of_range", "WHEEL_SPEEDS", {"signal": "WHEEL_SPEED_RL", "value": 38.0, "count": 1}, "range:WHEEL_SPEEDS"),
    ("bus_off", None, {}, "bus_off:bus"),
    ("error_frames", None, {"duration": 0.1}, "error_frames:bus"),
    ("babbling", None, {}, "babbling:0x001"),
    ("bywire_fault", None, {"duration": 0.05}, "bywire_fault:BYWIRE_STATUS"),
]


@pytest.mark.parametrize("kind, message, kw, fault", FAULTS, ids=[f[0] for f in FAULTS])
def test_fault_soft_stops_within_100ms(drive, kind, message, kw, fault):
    drive.engage()
    drive.until(lambda k: False, 0.5)                     # cruise a little
    assert drive.ticks[-1].mode == "engaged" and drive.vehicle.faults == ()
    t_inject = drive.vehicle.t
    drive.vehicle.inject(kind, message, **kw)
    tick = drive.until(lambda k: k.mode == "soft_stop", 0.3)
    assert tick is not None, f"no soft stop; faults {drive.vehicle.faults}"
    assert tick.t - t_inject <= 0.1 + 1e-6
    ev = [e for e in tick.events if e["kind"] == "soft_stop"]
    assert ev and any(fault in r for r in ev[0]["reasons"]), ev
    seen = [e for e in drive.vehicle.fault_events if e.fault == fault]
    assert seen and t_inject - 1e-6 <= seen[0].t <= t_inject + 0.1 + 1e-6       # reported with its time
    # The soft stop brings the car to a stop by wire, then hands back: from then on nothing actuates.
    # With the car's sensors silent (bus-off) standstill cannot be confirmed: it keeps braking.
    tick = drive.until(lambda k: k.mode == "manual", 8.0)
    assert abs(drive.vehicle.truth().v) < 0.05
    if kind == "bus_off":
        assert tick is None and drive.ticks[-1].mode == "soft_stop" and drive.vehicle.ecus.applied.brake > 0
    else:
        assert tick is not None


def test_disengaged_car_gets_no_enable_bits(default_scene):
    d = Drive(default_scene)
    try:
        d.loop.auto_engage = False
        for _ in range(100):                               # 2 s: the EKF starts, nobody engages
            assert d.step().mode == "manual"
        assert d.vehicle.ecus.steer_engaged is False and d.vehicle.ecus.long_engaged is False
    finally:
        d.close()


def test_steering_torque_overrides_and_brake_disengages(drive):
    drive.engage()
    drive.vehicle.inject("driver_torque", duration=0.2, value=3.0)     # the person turns the wheel
    tick = drive.until(lambda k: k.mode != "engaged", 0.1)
    assert tick is not None and tick.mode == "overriding"
    assert any(e["kind"] == "takeover" for e in tick.events)
    drive.until(lambda k: k.mode == "manual", 2.0)
    d2 = drive.vehicle.driver_inputs
    assert d2.steer_torque == pytest.approx(0.0)


def test_brake_pedal_disengages(drive):
    drive.engage()
    drive.vehicle.inject("driver_brake", duration=0.5, value=0.3)
    tick = drive.until(lambda k: k.mode != "engaged", 0.1)
    assert tick is not None and tick.mode == "manual"
    assert drive.vehicle.driver_inputs.brake_switch is True


def test_command_timeout_makes_the_gateway_brake(default_scene):
    """parkpilot going silent while in control: the car's gateway stops acting on stale requests."""
    p = VehicleParams()
    ep = sample_episode(default_scene, 2, EpisodeConfig(distance_class="short"), p)
    v = SimCanVehicle(default_scene, ep, p, SimVehicleConfig(render_cameras=False), autonomy="engaged")
    try:
        for _ in range(50):
            v.write(Command(0.0, 0.3, 0.0, Gear.D))
            v.read()
        assert v.ecus.long_engaged
        for _ in range(10):                                # no write(): the requests go stale
            v.read()
        assert v.ecus.bywire_fault_code == 1 and not v.ecus.long_engaged
        assert v.ecus.applied.brake >= 0.4
        v.read()
        assert "bywire_fault:BYWIRE_STATUS" in v.faults
    finally:
        v.close()
