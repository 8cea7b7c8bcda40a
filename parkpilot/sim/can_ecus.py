"""The simulated car's ECUs on a CAN bus (the car behind `--vehicle sim-can`).

`CanEcuSimulator` plays the car on a python-can bus from the simulated world: every control period it
takes the command frames parkpilot sent (checked like a by-wire gateway checks them: checksum, counter,
timeout, heartbeat), acts on them, steps the physics and sends the sensor messages of the car's DBC at
their real periods, each frame stamped with its simulated transmit time (the sensor sample's validity
time plus the sensor's latency). Cameras are not on CAN: their frames come from the renderer, as a real
car's come from USB/GMSL cameras. `RealtimeEcus` runs it on the wall clock in its own thread.

The DBC is not read here: the car's codec (parkpilot/vehicle/codec.py CarCodec) is injected, and the
wiring with CanVehicle on the other end of the bus (`SimCanVehicle`) lives in parkpilot/sim_can.py,
above both packages.

Faults can be injected (`inject(...)`) for the integrity tests: bad checksum, repeated or skipped
counter, a dropped message, a frozen payload, an out-of-range value, bus-off, error frames, a babbling
node, a by-wire fault, and the person's inputs (brake pedal, accelerator, steering torque).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

from parkpilot.types import CameraFrame, Command, Gear, SensorBundle, VehicleParams

FAULT_KINDS = ("checksum", "counter_repeat", "counter_skip", "drop", "frozen", "out_of_range", "bus_off",
               "error_frames", "babbling", "bywire_fault")
DRIVER_INPUTS = ("driver_torque", "driver_brake", "driver_throttle")
COMMAND_TIMEOUT_S = 0.1                  # the gateway drops parkpilot's requests after this silence
FAULT_HOLD_BRAKE = 0.4                   # what the gateway brakes with after a command timeout
CAN_ERR_BUSOFF, CAN_ERR_CRTL = 0x40, 0x04


@dataclass
class Injection:
    kind: str
    message: str | None = None           # the message it affects (None: every one / the bus)
    start: float = 0.0                   # simulated time window [start, end)
    end: float = math.inf
    count: int | None = None             # affect at most this many frames (None: all in the window)
    signal: str | None = None            # out_of_range: which signal, and the value sent
    value: float | None = None
    used: int = 0

    def active(self, t: float, name: str | None = None) -> bool:
        if not self.start <= t + 1e-9 < self.end or (self.count is not None and self.used >= self.count):
            return False
        return self.message is None or name is None or self.message == name


class CanEcuSimulator:
    def __init__(self, sim, bus, codec):
        """sim: a SimVehicle (its world, sensors and renderer are used; its read() is not). codec: the
        car's CarCodec (parkpilot/vehicle/codec.py), injected by the wiring (parkpilot/sim_can.py) so
        that sim imports nothing from vehicle: frames are encoded and decoded through it alone."""
        self.sim, self.bus = sim, bus
        self.codec = codec
        self.params: VehicleParams = sim.params
        cfg = sim.sensors.config
        self.latency = {"ESC_IMU": cfg.imu.latency_s if cfg.imu else 0.0,
                        "WHEEL_SPEEDS": cfg.wheel_speed.latency_s if cfg.wheel_speed else 0.0,
                        "STEERING_SENSOR": cfg.steering.latency_s if cfg.steering else 0.0,
                        "POWERTRAIN": cfg.pedals.latency_s if cfg.pedals else 0.0,
                        "PDC": cfg.ultrasonic.latency_s if cfg.ultrasonic else 0.0,
                        "GNSS": cfg.gnss.latency_s if cfg.gnss else 0.0}
        g = sim.sensors.gnss
        self._gnss_period = g.period if g is not None else None
        self._gnss_n = g.n if g is not None else 0
        self._counters = {m.name: 0 for m in self.codec.db.messages}
        self._last_frame: dict[str, bytes] = {}
        self.injections: list[Injection] = []
        self.person = Command(0.0, 0.0, 1.0, Gear.P)       # the person's hands and feet (manual driving)
        self.driver_torque = 0.0
        self.applied = Command(0.0, 0.0, 1.0, Gear.P)
        self._rx: dict[str, tuple[float, dict]] = {}        # command message -> (time, values), good frames
        self._rx_counter: dict[str, int] = {}
        self.rx_bad = 0
        self.bywire_fault_code = 0
        self.steer_engaged = self.long_engaged = self.gear_engaged = False
        self._was_engaged = False
        self._prev_steer: tuple[float, float] | None = None
        self._bus_off_sent = False
        self.frames_sent = 0
        self.new_collisions: list = []
        self.cameras: dict = {}
        self._substeps = sim._substeps
        self._camera_every = sim._camera_every

    # --- faults and the person --------------------------------------------------------------------
    def inject(self, kind: str, message: str | None = None, start: float | None = None, duration: float = math.inf,
               *, count: int | None = None, signal: str | None = None, value: float | None = None) -> Injection:
        if kind not in FAULT_KINDS + DRIVER_INPUTS:
            raise ValueError(f"unknown fault {kind!r}; expected one of {', '.join(FAULT_KINDS + DRIVER_INPUTS)}")
        if message is not None and message not in self.codec.by_name:
            raise ValueError(f"unknown message {message!r}")
        t0 = self.sim.world.t if start is None else start
        inj = Injection(kind, message, t0, t0 + duration, count, signal, value)
        self.injections.append(inj)
        return inj

    def _injection(self, kind: str, t: float, name: str | None = None) -> Injection | None:
        for inj in self.injections:
            if inj.kind == kind and inj.active(t, name):
                return inj
        return None

    def set_person(self, command: Command) -> None:
        """What the person does with the car's own controls (the keyboard in the simulator)."""
        self.person = command

    # --- the gateway: commands in -----------------------------------------------------------------
    def _receive(self, t: float) -> None:
        codec = self.codec
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            if msg.is_error_frame:
                continue
            spec = codec.specs.get(msg.arbitration_id)
            if spec is None or not spec.tx:
                continue
            data = bytes(msg.data)
            if not codec.checksum_ok(spec.frame_id, data):
                self.rx_bad += 1
                continue
            c = codec.counter(spec.frame_id, data)
            prev = self._rx_counter.get(spec.name)
            self._rx_counter[spec.name] = c
            if prev is not None and c != codec.next_counter(spec.frame_id, prev) and spec.name in self._rx \
                    and msg.timestamp - self._rx[spec.name][0] <= COMMAND_TIMEOUT_S:
                self.rx_bad += 1
                continue
            self._rx[spec.name] = (msg.timestamp, codec.decode(spec.frame_id, data))

    def _fresh(self, name: str, t: float) -> dict | None:
        r = self._rx.get(name)
        return r[1] if r is not None and t - r[0] <= COMMAND_TIMEOUT_S + 1e-9 else None

    def _actuation(self, t: float) -> Command:
        hb = self._fresh("HEARTBEAT", t)
        raw = int(hb["AUTONOMY_STATE"]) if hb is not None else 0
        states = self.codec.autonomy_states
        state = states[raw] if raw < len(states) else "manual"     # unknown state: manual
        want = state in self.codec.actuating_states
        steer, lng, gear = (self._fresh(n, t) for n in ("STEER_COMMAND", "LONG_COMMAND", "GEAR_COMMAND"))
        if self._was_engaged and (hb is None or (want and (steer is None or lng is None))):
            self.bywire_fault_code = self.bywire_fault_code or 1      # parkpilot went silent while in control
        if self._injection("bywire_fault", t):
            self.bywire_fault_code = 2
        if self.bywire_fault_code and (hb is not None and state == "manual"):
            self.bywire_fault_code = 0                                 # parkpilot acknowledged: cleared
        ok = want and not self.bywire_fault_code
        self.steer_engaged = bool(ok and steer is not None and steer["STEER_REQ_ENABLE"])
        self.long_engaged = bool(ok and lng is not None and lng["LONG_REQ_ENABLE"])
        self.gear_engaged = bool(ok and gear is not None and gear["GEAR_REQ_ENABLE"])
        self._was_engaged = self.steer_engaged or self.long_engaged
        p = self.person
        sw = math.radians(steer["STEER_ANGLE_REQ"]) if self.steer_engaged else p.steering_wheel_angle
        if self.long_engaged:
            thr, brk = lng["THROTTLE_REQ"], lng["BRAKE_REQ"]
        else:
            thr, brk = p.throttle, p.brake
        g = Gear(self.codec.gears[int(gear["GEAR_REQ"])]) if self.gear_engaged else p.gear
        if self.bywire_fault_code and not self.long_engaged:
            brk = max(brk, FAULT_HOLD_BRAKE)
        pressed = self._injection("driver_brake", t)
        if pressed is not None:
            brk = max(brk, pressed.value)                              # the person's foot always brakes
        return Command(sw, thr, brk, g)

    # --- the car: one control period --------------------------------------------------------------
    def step(self) -> None:
        sim = self.sim
        world = sim.world
        self._receive(world.t)
        self.applied = cmd = self._actuation(world.t)
        self.new_collisions = []
        self.cameras = {}
        for _ in range(self._substeps):
            self.new_collisions += world.step(cmd)
            t = world.t
            truth = world.truth()
            b = sim.sensors.collect(world)
            self._sensor_frames(b, truth, t)
            self._status_frames(t)
            self._noise_frames(t)
            if sim.renderer is not None and world.steps % self._camera_every == 0:
                for name, img in sim.renderer.render(truth.pose).items():
                    self.cameras[name] = CameraFrame(t, name, img)

    def _send(self, name: str, values: dict, stamp: float) -> None:
        import can
        if self._injection("bus_off", stamp) is not None:
            if not self._bus_off_sent:
                self._bus_off_sent = True
                self.bus.send(can.Message(timestamp=stamp, arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                          is_extended_id=False, dlc=8, data=bytes(8)))
            return
        if self._injection("drop", stamp, name) is not None:
            return
        frozen = self._injection("frozen", stamp, name)
        if frozen is not None and name in self._last_frame:
            frozen.used += 1
            data = self._last_frame[name]
        else:
            c = self._counters[name]
            mask = self.codec.by_name[name].counter_mask
            rep = self._injection("counter_repeat", stamp, name)
            skip = self._injection("counter_skip", stamp, name)
            if rep is not None and name in self._last_frame:
                rep.used += 1
                c = (c - 1) & mask
            elif skip is not None:
                skip.used += 1
                c = (c + 1) & mask
            oor = self._injection("out_of_range", stamp, name)
            strict = True
            if oor is not None and oor.signal in values:
                oor.used += 1
                values = dict(values, **{oor.signal: oor.value})
                strict = False
            data = bytearray(self.codec.encode(name, values, c, strict=strict))
            self._counters[name] = (c + 1) & mask
            bad = self._injection("checksum", stamp, name)
            if bad is not None:
                bad.used += 1
                data[self.codec.by_name[name].checksum_byte] ^= 0xA5
            data = bytes(data)
        self._last_frame[name] = data
        spec = self.codec.by_name[name]
        self.bus.send(can.Message(timestamp=stamp, arbitration_id=spec.frame_id, data=data, is_extended_id=False))
        self.frames_sent += 1

    def _sensor_frames(self, b: SensorBundle, truth, t: float) -> None:
        lat, p = self.latency, self.params
        for s in b.imu:
            self._send("ESC_IMU", {"YAW_RATE": _clip(s.gyro[2], 3.0), "LONG_ACCEL": _clip(s.accel[0], 15.0),
                                   "LAT_ACCEL": _clip(s.accel[1], 15.0)}, s.t + lat["ESC_IMU"])
        for s in b.wheel_speed:
            v = abs(s.speed)
            vq = round(v / 0.01) * 0.01
            # rear wheels either side of the rear-axle centre (kinematic: half-track x curvature)
            d = round(vq * 0.5 * p.track * math.tan(truth.wheel_angle) / p.wheelbase / 0.01) * 0.01
            vf = vq / max(math.cos(truth.wheel_angle), 0.2)
            self._send("WHEEL_SPEEDS", {"WHEEL_SPEED_FL": _clip(vf - d, 35, 0), "WHEEL_SPEED_FR": _clip(vf + d, 35, 0),
                                        "WHEEL_SPEED_RL": _clip(vq - d, 35, 0), "WHEEL_SPEED_RR": _clip(vq + d, 35, 0),
                                        "WHEEL_DIRECTION": 0 if v == 0 else (1 if s.speed > 0 else 2)},
                       s.t + lat["WHEEL_SPEEDS"])
        for s in b.steering:
            deg = math.degrees(s.steering_wheel_angle)
            rate = 0.0
            if self._prev_steer is not None and s.t > self._prev_steer[0]:
                rate = (deg - self._prev_steer[1]) / (s.t - self._prev_steer[0])
            self._prev_steer = (s.t, deg)
            self._send("STEERING_SENSOR", {"STEER_ANGLE": _clip(deg, 780), "STEER_RATE": _clip(rate, 2000),
                                           "STEER_ANGLE_VALID": 1}, s.t + lat["STEERING_SENSOR"])
        for s in b.pedals:
            # The person's own feet: nobody's in the simulator (the keyboard reaches the car as the written
            # command, and the supervisor knows its keys); the driver_* injections press the pedals.
            person_brake = person_thr = 0.0
            inj = self._injection("driver_brake", t)
            if inj is not None:
                person_brake = inj.value
            inj = self._injection("driver_throttle", t)
            if inj is not None:
                person_thr = inj.value
            self._send("POWERTRAIN", {"ACCEL_PEDAL": _clip(person_thr, 1, 0), "BRAKE_PEDAL": _clip(person_brake, 1, 0),
                                      "BRAKE_SWITCH": int(person_brake > 0.02),
                                      "GEAR": self.codec.gears.index(truth.gear.value),
                                      "THROTTLE_ACTUAL": _clip(s.throttle, 1, 0), "BRAKE_ACTUAL": _clip(s.brake, 1, 0)},
                       s.t + lat["POWERTRAIN"])
        gnss = b.gnss
        if self._gnss_period is not None:
            got = {round(s.t / self._gnss_period): s for s in gnss}
            while self._gnss_n * self._gnss_period + lat["GNSS"] <= t + 1e-9:
                n = self._gnss_n
                self._gnss_n += 1
                s = got.get(n)
                stamp = n * self._gnss_period + lat["GNSS"]
                c = self._counters["GNSS_HEADING"]
                if s is not None:
                    self._counters["GNSS_POSITION"] = c
                    self._send("GNSS_POSITION", {"POS_X": s.x, "POS_Y": s.y}, stamp)
                    self._send("GNSS_HEADING", {"HEADING": s.yaw, "SIGMA_XY": min(s.sigma_xy, 2.55),
                                                "SIGMA_HEADING": min(s.sigma_yaw, 0.051),
                                                "AGE": lat["GNSS"], "FIX_VALID": 1}, stamp)
                else:
                    self._counters["GNSS_POSITION"] = c
                    self._send("GNSS_POSITION", {"POS_X": 0.0, "POS_Y": 0.0}, stamp)
                    self._send("GNSS_HEADING", {"HEADING": 0.0, "SIGMA_XY": 2.55, "SIGMA_HEADING": 0.051,
                                                "AGE": lat["GNSS"], "FIX_VALID": 0}, stamp)
        no_echo = self.codec.no_echo_raw * 0.01
        for s in b.ultrasonic:
            r = [x if math.isfinite(x) else no_echo for x in s.ranges]
            r += [no_echo] * (12 - len(r))
            stamp = s.t + lat["PDC"]
            c = self._counters["PDC_SIDE"]
            for k, name in enumerate(("PDC_FRONT", "PDC_REAR", "PDC_SIDE")):
                self._counters[name] = c                 # the three parts of a cycle share a counter
                self._send(name, {f"DIST_{i + 1}": r[4 * k + i] for i in range(4)}, stamp)

    def _status_frames(self, t: float) -> None:
        inj = self._injection("driver_torque", t)
        torque = inj.value if inj is not None else self.driver_torque
        self._send("EPS_STATUS", {"DRIVER_TORQUE": _clip(torque, 15), "EPS_CTRL_ACTIVE": int(self.steer_engaged),
                                  "EPS_FAULT": 0}, t)
        self._send("BYWIRE_STATUS", {"BYWIRE_READY": 1, "BYWIRE_FAULT": int(bool(self.bywire_fault_code)),
                                     "STEER_ENGAGED": int(self.steer_engaged), "LONG_ENGAGED": int(self.long_engaged),
                                     "GEAR_ENGAGED": int(self.gear_engaged), "FAULT_CODE": self.bywire_fault_code}, t)

    def _noise_frames(self, t: float) -> None:
        import can
        if self._injection("bus_off", t) is not None:
            return
        if self._injection("error_frames", t) is not None:
            for k in range(2):
                self.bus.send(can.Message(timestamp=t - 0.01 + 0.005 * k, arbitration_id=CAN_ERR_CRTL,
                                          is_error_frame=True, is_extended_id=False, dlc=8, data=bytes(8)))
        if self._injection("babbling", t) is not None:
            for k in range(40):                          # 2,000 frames/s at ID 0x001 (highest priority)
                self.bus.send(can.Message(timestamp=t - 0.02 + 0.0005 * k, arbitration_id=0x001,
                                          is_extended_id=False, data=bytes([k & 0xFF] * 8)))


def _clip(v: float, hi: float, lo: float | None = None) -> float:
    lo = -hi if lo is None else lo
    return min(max(v, lo), hi)


class _DelayedBus:
    """The ECUs' end of the bus in real time: frames are held until the wall clock reaches their
    simulated transmit time (the sender thread sends them), commands are read straight through."""

    def __init__(self, bus):
        self.bus = bus
        self.pending: list = []

    def send(self, msg, timeout=None) -> None:
        self.pending.append(msg)

    def recv(self, timeout=None):
        return self.bus.recv(timeout=timeout)


class RealtimeEcus(threading.Thread):
    """Runs the ECU simulator on the wall clock: each control period is simulated one period ahead of
    the wall clock and its frames go out at their simulated transmit times (sim t = wall - t0), so the
    CanVehicle on the other end sees what it sees on a car: frames trickling in, stamped on arrival."""

    def __init__(self, ecus: CanEcuSimulator, bus, lock: threading.Lock, t0: float):
        super().__init__(name="sim-can-ecus", daemon=True)
        self.ecus, self.bus, self.lock, self.t0 = ecus, bus, lock, t0
        self.delayed = _DelayedBus(bus)
        ecus.bus = self.delayed
        self.stop_flag = threading.Event()
        self.late_s = 0.0                     # the worst lag of a frame behind its transmit time

    def run(self) -> None:
        import can
        while not self.stop_flag.is_set():
            with self.lock:                       # simulate (t, t + period] at wall time t0 + t
                self.ecus.step()
                batch, self.delayed.pending = self.delayed.pending, []
            batch.sort(key=lambda m: m.timestamp)
            for msg in batch:                     # ... and send its frames as that window passes
                while not self.stop_flag.is_set():
                    wait = self.t0 + msg.timestamp - time.time()
                    if wait <= 0:
                        break
                    time.sleep(min(wait, 0.002))
                self.late_s = max(self.late_s, time.time() - (self.t0 + msg.timestamp))
                try:
                    self.bus.send(msg)            # stamped on arrival (time.time) by the bus
                except can.CanError:
                    pass

    def stop(self) -> None:
        self.stop_flag.set()
        self.join(timeout=1.0)
