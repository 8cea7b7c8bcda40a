"""CanVehicle on a python-can virtual bus against hand-made car frames: what read() decodes, what
write() sends (fresh counters and checksums every tick, enable bits only in actuating states, the tx
whitelist), the person's raw inputs, real-time pacing, and cameras from OpenCV with a calibration file."""
from __future__ import annotations

import math
import time

import can
import numpy as np
import pytest

from parkpilot.errors import ConfigError
from parkpilot.types import Command, Gear
from parkpilot.vehicle.can import CanVehicle, CanVehicleConfig, open_bus
from parkpilot.vehicle.codec import default_codec

_n = iter(range(10_000))


class Car:
    """The other end of the bus: sends frames at a chosen time, reads what parkpilot sent."""

    def __init__(self):
        self.channel = f"test-can-vehicle-{next(_n)}"
        self.bus = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self.codec = default_codec()
        self.counters: dict[str, int] = {}
        self.now = 0.0
        self.buses = [self.bus]

    def vehicle(self, **kw) -> CanVehicle:
        pp = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self.buses.append(pp)
        return CanVehicle(CanVehicleConfig(realtime=False, **kw), bus=pp, clock=lambda: self.now, time_origin=0.0)

    def send(self, name: str, values: dict, t: float) -> None:
        c = self.counters.get(name, 0)
        self.counters[name] = (c + 1) & 0xF
        spec = self.codec.by_name[name]
        self.bus.send(can.Message(timestamp=t, arbitration_id=spec.frame_id, is_extended_id=False,
                                  data=self.codec.encode(name, values, c)))

    def received(self) -> list[tuple[str, dict, can.Message]]:
        out = []
        while (m := self.bus.recv(timeout=0.0)) is not None:
            spec = self.codec.specs[m.arbitration_id]
            out.append((spec.name, self.codec.decode(m.arbitration_id, m.data), m))
        return out


@pytest.fixture
def car():
    c = Car()
    yield c
    for b in c.buses:
        b.shutdown()


def test_read_decodes_every_stream(car):
    v = car.vehicle()
    car.send("ESC_IMU", {"YAW_RATE": 0.2, "LONG_ACCEL": 1.0, "LAT_ACCEL": -0.5}, 0.01)
    car.send("WHEEL_SPEEDS", {"WHEEL_SPEED_FL": 2.1, "WHEEL_SPEED_FR": 2.3, "WHEEL_SPEED_RL": 1.9,
                              "WHEEL_SPEED_RR": 2.1, "WHEEL_DIRECTION": 2}, 0.04)
    car.send("STEERING_SENSOR", {"STEER_ANGLE": -90.0, "STEER_RATE": 0, "STEER_ANGLE_VALID": 1}, 0.03)
    car.send("POWERTRAIN", {"ACCEL_PEDAL": 0.2, "BRAKE_PEDAL": 0.0, "BRAKE_SWITCH": 1, "GEAR": 1,
                            "THROTTLE_ACTUAL": 0.3, "BRAKE_ACTUAL": 0.1}, 0.03)
    car.send("EPS_STATUS", {"DRIVER_TORQUE": -2.5, "EPS_CTRL_ACTIVE": 0, "EPS_FAULT": 0}, 0.04)
    car.send("GNSS_POSITION", {"POS_X": 12.5, "POS_Y": -3.25}, 0.04)
    car.send("GNSS_HEADING", {"HEADING": 1.0, "SIGMA_XY": 0.3, "SIGMA_HEADING": 0.005, "AGE": 0.12,
                              "FIX_VALID": 1}, 0.04)
    car.counters["GNSS_HEADING"] = car.counters["GNSS_POSITION"] = 0
    for name in ("PDC_FRONT", "PDC_REAR", "PDC_SIDE"):
        car.send(name, {"DIST_1": 1.0, "DIST_2": 40.95, "DIST_3": 2.5, "DIST_4": 0.2}, 0.04)
    car.now = 0.04
    b = v.read()
    assert b.t == pytest.approx(0.04)
    assert b.imu[0].t == pytest.approx(0.01) and b.imu[0].gyro[2] == pytest.approx(0.2)
    assert b.imu[0].accel[:2] == pytest.approx((1.0, -0.5))
    assert b.wheel_speed[0].speed == pytest.approx(-2.0)              # rear-axle mean, reverse
    assert b.wheel_speed[0].t == pytest.approx(0.02)                  # minus the ABS latency (profile)
    assert b.steering[0].steering_wheel_angle == pytest.approx(-math.pi / 2)
    assert b.pedals[0].throttle == pytest.approx(0.3) and b.gear[0].gear is Gear.R
    g = b.gnss[0]
    assert (g.x, g.y, g.yaw) == pytest.approx((12.5, -3.25, 1.0)) and g.t == pytest.approx(0.04 - 0.12)
    assert b.ultrasonic[0].ranges[:4] == pytest.approx((1.0, math.inf, 2.5, 0.2))
    assert len(b.ultrasonic[0].ranges) == 12
    d = v.driver_inputs                                                      # the person's raw inputs
    assert d.throttle_pedal == pytest.approx(0.2) and d.brake_switch and d.supervisor_brake == 1.0
    assert d.steer_torque == pytest.approx(-2.5)
    v.close()


def test_untrusted_frames_give_no_measurement(car):
    v = car.vehicle()
    spec = car.codec.by_name["ESC_IMU"]
    data = bytearray(car.codec.encode("ESC_IMU", {"YAW_RATE": 0.2, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, 0))
    data[7] ^= 1
    car.bus.send(can.Message(timestamp=0.01, arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False))
    car.now = 0.02
    b = v.read()
    assert b.imu == [] and "checksum:ESC_IMU" in v.faults
    v.close()


def test_write_sends_fresh_frames_every_tick(car):
    v = car.vehicle()
    seen = []
    for k in range(20):
        car.now = 0.02 * k
        v.write(Command(0.5, 0.2, 0.0, Gear.D))
        seen.append(car.received())
    names = [n for n, _, _ in seen[0]]
    assert names == ["STEER_COMMAND", "LONG_COMMAND", "GEAR_COMMAND", "HEARTBEAT"]
    for name in names:
        frames = [m for tick in seen for n, _, m in tick if n == name]
        counters = [car.codec.counter(m.arbitration_id, m.data) for m in frames]
        assert counters == [k & 0xF for k in range(20)]                # +1 every tick, wrapping
        assert all(car.codec.checksum_ok(m.arbitration_id, m.data) for m in frames)
        assert len({bytes(m.data) for m in frames}) == 16              # never a frozen payload
    vals = {n: d for n, d, _ in seen[-1]}
    assert vals["STEER_COMMAND"]["STEER_REQ_ENABLE"] == 0 and vals["LONG_COMMAND"]["LONG_REQ_ENABLE"] == 0
    assert vals["GEAR_COMMAND"]["GEAR_REQ_ENABLE"] == 0 and vals["HEARTBEAT"]["AUTONOMY_STATE"] == 0
    assert vals["STEER_COMMAND"]["STEER_ANGLE_REQ"] == pytest.approx(math.degrees(0.5), abs=0.05)
    v.close()


@pytest.mark.parametrize("state, on", [("manual", 0), ("overriding", 0), ("engaged", 1), ("soft_stop", 1),
                                       ("emergency_stop", 1)])
def test_enable_bits_follow_the_autonomy_state(car, state, on):
    v = car.vehicle()
    v.set_autonomy_state(state)
    v.write(Command(0.1, 0.0, 0.5, Gear.D))
    vals = {n: d for n, d, _ in car.received()}
    assert [vals["STEER_COMMAND"]["STEER_REQ_ENABLE"], vals["LONG_COMMAND"]["LONG_REQ_ENABLE"],
            vals["GEAR_COMMAND"]["GEAR_REQ_ENABLE"]] == [on] * 3
    v.close()
    last = {n: d for n, d, _ in car.received()}                      # close(): a last manual heartbeat
    assert last["HEARTBEAT"]["AUTONOMY_STATE"] == 0 and last["STEER_COMMAND"]["STEER_REQ_ENABLE"] == 0


def test_non_finite_command_never_reaches_the_bus_as_such(car):
    v = car.vehicle()
    v.set_autonomy_state("engaged")
    v.write(Command(math.nan, math.inf, math.nan, Gear.D))
    vals = {n: d for n, d, _ in car.received()}
    assert vals["STEER_COMMAND"]["STEER_ANGLE_REQ"] == 0 and vals["LONG_COMMAND"]["THROTTLE_REQ"] == 0
    assert vals["LONG_COMMAND"]["BRAKE_REQ"] == 1.0
    v.close()


def test_tx_whitelist_and_bad_state(car):
    v = car.vehicle()
    with pytest.raises(ConfigError, match="whitelist"):
        v.send("ESC_IMU", bytes(8))
    with pytest.raises(ConfigError):
        v.set_autonomy_state("flying")
    v.close()


def test_realtime_read_keeps_the_control_period():
    ch = f"test-rt-{next(_n)}"
    car = can.Bus(interface="virtual", channel=ch)
    v = CanVehicle(CanVehicleConfig(interface="virtual", channel=ch, control_period=0.02))
    try:
        t0 = time.monotonic()
        for _ in range(6):
            v.read()
        assert time.monotonic() - t0 >= 0.1
    finally:
        v.close()
        car.shutdown()


def test_bad_interface_is_one_config_error():
    with pytest.raises(ConfigError, match="CAN bus"):
        open_bus(CanVehicleConfig(interface="no_such_interface", channel="x"))


def test_camera_source_from_a_file(tmp_path, car):
    import cv2
    video = tmp_path / "front.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for k in range(20):
        w.write(np.full((48, 64, 3), 10 * k, np.uint8))
    w.release()
    toml = tmp_path / "cams.toml"
    toml.write_text('[[camera]]\nname = "front"\nsource = "front.avi"\nwidth = 32\nheight = 24\n'
                    'fx = 20.0\nfy = 20.0\ncx = 16.0\ncy = 12.0\nx = 3.7\ny = 0.0\nz = 0.6\n'
                    'yaw_deg = 0.0\npitch_deg = 10.0\nrate_hz = 50.0\n')
    v = car.vehicle(cameras=str(toml))
    try:
        assert v.cameras[0].name == "front" and v.cameras[0].pitch == pytest.approx(math.radians(10))
        frames = {}
        t_end = time.monotonic() + 3.0
        while not frames and time.monotonic() < t_end:
            frames = v.read().cameras
            time.sleep(0.02)
        assert frames["front"].image.shape == (24, 32, 3)              # resized to the calibration
    finally:
        v.close()
    toml.write_text('[[camera]]\nname = "front"\nsource = 0\n')
    from parkpilot.vehicle.camera import load_camera_file
    with pytest.raises(ConfigError, match="camera\\[0\\]"):
        load_camera_file(toml)


def test_adapter_timestamps_on_another_base_are_rebased():
    ch = f"test-base-{next(_n)}"
    car = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    v = CanVehicle(CanVehicleConfig(interface="virtual", channel=ch, realtime=False))   # clock: time.time
    try:
        codec = default_codec()
        for k in range(3):                    # an adapter counting from its own start: t = 5.00 s ...
            car.send(can.Message(timestamp=5.0 + 0.01 * k, arbitration_id=0x0C0, is_extended_id=False,
                                 data=codec.encode("ESC_IMU", {"YAW_RATE": 0.01 * k, "LONG_ACCEL": 0, "LAT_ACCEL": 0}, k)))
        b = v.read()
        assert len(b.imu) == 3 and abs(b.imu[0].t - b.t) < 0.5          # on the vehicle's own time base
        assert b.imu[1].t - b.imu[0].t == pytest.approx(0.01, abs=3e-6)     # epoch floats: ~0.24 us steps
        assert "timeout:ESC_IMU" not in v.faults
    finally:
        v.close()
        car.shutdown()


def test_another_node_on_a_command_id_is_a_fault(car):
    v = car.vehicle()
    car.send("STEER_COMMAND", {"STEER_ANGLE_REQ": 90.0, "STEER_REQ_ENABLE": 1}, 0.01)
    car.now = 0.02
    v.read()
    assert "tx_conflict:STEER_COMMAND" in v.faults
    v.close()
