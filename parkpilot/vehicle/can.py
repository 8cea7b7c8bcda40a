"""CanVehicle: the Vehicle port over a by-wire car's CAN bus (any python-can interface) plus cameras.

    vehicle = CanVehicle(CanVehicleConfig(interface="socketcan", channel="can0", cameras="cams.toml",
                                          log="drive.blf"))
    bundle = vehicle.read()            # waits for the next control tick; everything decoded since the last
    vehicle.set_autonomy_state(out.mode.value)   # the supervisor's mode: decides the enable bits
    vehicle.write(out.command)         # encodes the command now, fresh counters and checksums
    faults = vehicle.faults            # -> SupervisorInputs.faults
    d = vehicle.driver_inputs          # -> brake_pedal / steer_torque / throttle_pedal

Frames are decoded by `CanDecoder` (also used by the CAN-log replay): every frame goes through the
`IntegrityMonitor` first and only trusted values become measurements. Each measurement's time is the
frame's receive time minus the message's latency from the car profile (GNSS: minus its AGE signal),
in seconds since the vehicle was opened (`time_origin`).

write() is the only place frames are sent: once per control tick, from the control loop, with the
command of that tick: a stalled loop stops the frames and the car's gateway times the commands out,
which is what it must do (never a periodic task repeating a frozen payload). Only the profile's tx
messages can be sent (tx whitelist). The enable bits are set only in the actuating autonomy states
(engaged, soft_stop, emergency_stop); in manual and overriding the person drives the car with its own
pedals and wheel and parkpilot sends requests with every enable bit clear.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

from parkpilot.errors import ConfigError
from parkpilot.types import (CameraCalibration, CanFrame, Command, Gear, GearSample, GnssSample, ImuSample,
                             PedalSample, SensorBundle, SteeringSample, UltrasonicSample, VehicleParams,
                             WheelSpeedSample)
from parkpilot.vehicle.codec import (ACTUATING_STATES, AUTONOMY_STATES, GEARS, NO_ECHO_RAW, CarCodec,
                                     default_codec)
from parkpilot.vehicle.integrity import IntegrityConfig, IntegrityMonitor

GRAVITY = 9.80665
_DEG = math.pi / 180.0
GEAR_REPEAT_S = 0.5                     # a GearSample on every change and at least this often
PDC_MESSAGES = ("PDC_FRONT", "PDC_REAR", "PDC_SIDE")   # 4 ranges each, in the 12-mount order


@dataclass(frozen=True)
class DriverInputs:
    """The person's raw inputs as the car reports them (for the supervisor's override hysteresis)."""

    t: float = -math.inf
    brake_pedal: float | None = None     # fraction; the brake switch reads as at least `switch_brake`
    brake_switch: bool = False
    steer_torque: float | None = None    # N m at the steering wheel
    throttle_pedal: float | None = None

    @property
    def supervisor_brake(self) -> float | None:
        """brake_pedal for SupervisorInputs: the pedal, or full if only the switch says pressed."""
        if self.brake_pedal is None and not self.brake_switch:
            return None
        return max(self.brake_pedal or 0.0, 1.0 if self.brake_switch else 0.0)


@dataclass
class CarStatus:
    bywire_ready: bool = False
    bywire_fault: bool = False
    fault_code: int = 0
    steer_engaged: bool = False
    long_engaged: bool = False
    eps_fault: bool = False
    eps_active: bool = False


class CanDecoder:
    """Frames -> measurements, through the integrity checks. Feed frames as they come, then call
    `flush(t)` once per tick: it returns the bundle of everything trusted since the previous flush."""

    def __init__(self, codec: CarCodec | None = None, *, params: VehicleParams | None = None,
                 integrity: IntegrityConfig = IntegrityConfig(), time_origin: float = 0.0):
        self.codec = codec or default_codec()
        self.params = params or VehicleParams()
        self.monitor = IntegrityMonitor(self.codec, integrity)
        self.time_origin = time_origin
        self.driver = DriverInputs()
        self.status = CarStatus()
        self.decode_errors = 0
        self._bundle = SensorBundle(t=0.0)
        self._last_gear: tuple[float, Gear] | None = None
        self._gnss_pos: tuple[int, float, dict] | None = None
        self._pdc: dict[str, tuple[int, tuple[float, ...]]] = {}
        lat = {s.name: s.latency_s for s in self.codec.specs.values()}
        ids = {s.name: fid for fid, s in self.codec.specs.items()}
        self._handlers: dict[int, tuple[Callable, float, str]] = {}
        for name, fn in (("WHEEL_SPEEDS", self._wheels), ("STEERING_SENSOR", self._steering),
                         ("ESC_IMU", self._imu), ("POWERTRAIN", self._powertrain), ("EPS_STATUS", self._eps),
                         ("BYWIRE_STATUS", self._bywire), ("GNSS_POSITION", self._gnss_position),
                         ("GNSS_HEADING", self._gnss_heading), ("PDC_FRONT", self._pdc_part),
                         ("PDC_REAR", self._pdc_part), ("PDC_SIDE", self._pdc_part)):
            if name in ids:
                self._handlers[ids[name]] = (fn, lat[name], name)

    @property
    def faults(self) -> tuple[str, ...]:
        return self.monitor.faults()

    def feed(self, timestamp: float, frame_id: int, data: bytes | bytearray, *, is_error_frame: bool = False,
             is_extended: bool = False) -> None:
        t = round(timestamp - self.time_origin, 6)     # 1 us: what the log formats keep
        values = self.monitor.feed(t, frame_id, data, is_error_frame=is_error_frame, is_extended=is_extended)
        if values is None:
            return
        h = self._handlers.get(frame_id)
        if h is not None:
            fn, latency, name = h
            fn(t, round(t - latency, 6) if latency else t, values, name)

    def feed_message(self, msg) -> None:
        """A python-can Message."""
        self.feed(msg.timestamp, msg.arbitration_id, msg.data, is_error_frame=msg.is_error_frame,
                  is_extended=msg.is_extended_id)

    def flush(self, t: float) -> SensorBundle:
        """The bundle of the tick at time t (same time base as the frames, minus time_origin), after
        the timeout checks at t."""
        t_rel = round(t - self.time_origin, 6)
        self.monitor.check(t_rel)
        self._car_faults(t_rel)
        b, self._bundle = self._bundle, SensorBundle(t=0.0)
        b.t = t_rel
        return b

    def _car_faults(self, t: float) -> None:
        s, m = self.status, self.monitor
        for key, on, detail in (("bywire_fault:BYWIRE_STATUS", s.bywire_fault, f"code {s.fault_code}"),
                                ("eps_fault:EPS_STATUS", s.eps_fault, "EPS reports a fault"),
                                ("bywire_not_ready:BYWIRE_STATUS",
                                 not s.bywire_ready and m.message_ok("BYWIRE_STATUS"), "by-wire not ready")):
            if on:
                m.raise_fault(t, key, detail, condition=True)
            else:
                m.clear_condition(key)

    # --- per message ------------------------------------------------------------------------------
    def _wheels(self, t_rx: float, t: float, v: dict, name: str) -> None:
        d = int(v["WHEEL_DIRECTION"])
        sign = -1.0 if d == 2 else 1.0
        speed = 0.5 * (v["WHEEL_SPEED_RL"] + v["WHEEL_SPEED_RR"])       # rear-axle centre
        self._bundle.wheel_speed.append(WheelSpeedSample(t, sign * round(speed, 6)))

    def _steering(self, t_rx: float, t: float, v: dict, name: str) -> None:
        if not int(v["STEER_ANGLE_VALID"]):
            return
        self._bundle.steering.append(SteeringSample(t, round(v["STEER_ANGLE"], 4) * _DEG))

    def _imu(self, t_rx: float, t: float, v: dict, name: str) -> None:
        self._bundle.imu.append(ImuSample(t, (v["LONG_ACCEL"], v["LAT_ACCEL"], GRAVITY),
                                          (0.0, 0.0, v["YAW_RATE"])))

    def _powertrain(self, t_rx: float, t: float, v: dict, name: str) -> None:
        b = self._bundle
        b.pedals.append(PedalSample(t, v["THROTTLE_ACTUAL"], v["BRAKE_ACTUAL"]))
        gear = Gear(GEARS[int(v["GEAR"])])
        lg = self._last_gear
        if lg is None or lg[1] != gear or t - lg[0] >= GEAR_REPEAT_S - 1e-9:
            b.gear.append(GearSample(t, gear))
            self._last_gear = (t, gear)
        d = self.driver
        self.driver = DriverInputs(t, v["BRAKE_PEDAL"], bool(v["BRAKE_SWITCH"]), d.steer_torque, v["ACCEL_PEDAL"])

    def _eps(self, t_rx: float, t: float, v: dict, name: str) -> None:
        d = self.driver
        self.driver = DriverInputs(t, d.brake_pedal, d.brake_switch, v["DRIVER_TORQUE"], d.throttle_pedal)
        self.status.eps_fault = bool(v["EPS_FAULT"])
        self.status.eps_active = bool(v["EPS_CTRL_ACTIVE"])

    def _bywire(self, t_rx: float, t: float, v: dict, name: str) -> None:
        s = self.status
        s.bywire_ready, s.bywire_fault = bool(v["BYWIRE_READY"]), bool(v["BYWIRE_FAULT"])
        s.fault_code = int(v["FAULT_CODE"])
        s.steer_engaged, s.long_engaged = bool(v["STEER_ENGAGED"]), bool(v["LONG_ENGAGED"])

    def _gnss_position(self, t_rx: float, t: float, v: dict, name: str) -> None:
        self._gnss_pos = (int(v["COUNTER"]), t_rx, v)

    def _gnss_heading(self, t_rx: float, t: float, v: dict, name: str) -> None:
        pos, self._gnss_pos = self._gnss_pos, None
        if pos is None or pos[0] != int(v["COUNTER"]) or not int(v["FIX_VALID"]):
            return                                   # no fix this epoch, or the halves do not pair
        p = pos[2]
        self._bundle.gnss.append(GnssSample(t_rx - v["AGE"], p["POS_X"], p["POS_Y"], v["HEADING"],
                                            v["SIGMA_XY"], v["SIGMA_HEADING"]))

    def _pdc_part(self, t_rx: float, t: float, v: dict, name: str) -> None:
        ranges = tuple(math.inf if round(v[f"DIST_{i}"] / 0.01) == NO_ECHO_RAW else v[f"DIST_{i}"]
                       for i in range(1, 5))
        self._pdc[name] = (int(v["COUNTER"]), ranges)
        if name != PDC_MESSAGES[-1]:
            return
        parts = [self._pdc.get(n) for n in PDC_MESSAGES]
        self._pdc = {}
        if any(p is None or p[0] != parts[-1][0] for p in parts):
            return                                   # an incomplete cycle: no sample
        self._bundle.ultrasonic.append(UltrasonicSample(t, tuple(r for p in parts for r in p[1])))


# --- the vehicle -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CanVehicleConfig:
    interface: str | None = None          # python-can interface; None: python-can's own configuration
    channel: str | None = None
    bitrate: int | None = None            # None: the profile's
    profile: str | None = None            # car profile TOML (None: the reference car)
    control_period: float = 0.02
    realtime: bool = True                 # read() waits for the tick on the monotonic clock
    cameras: str | None = None            # camera TOML: calibrations + sources (parkpilot/vehicle/camera.py)
    log: str | None = None                # raw frame log (.asc, .blf, .log, ...), rx and tx
    nmea: str | None = None               # GNSS from NMEA (serial device or file) instead of / besides CAN
    nmea_datum: tuple[float, float] | None = None    # lat, lon (deg) of the scene's origin
    integrity: IntegrityConfig = field(default_factory=IntegrityConfig)


def open_bus(config: CanVehicleConfig, bitrate: int | None = None):
    import can
    kwargs = {}
    if config.interface is not None:
        kwargs["interface"] = config.interface
    if config.channel is not None:
        kwargs["channel"] = config.channel
    if bitrate is not None and config.interface not in (None, "virtual"):
        kwargs["bitrate"] = bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise ConfigError(f"cannot open the CAN bus {kwargs or '(python-can configuration)'}: {exc}",
                          field="--can-interface") from None


class CanVehicle:
    """The Vehicle port on the real car. `bus`, `clock` and `time_origin` are for the simulator over
    CAN and tests: by default the bus is opened from the config, the clock is time.time (the time base
    of python-can's receive timestamps) and the origin the opening time."""

    def __init__(self, config: CanVehicleConfig = CanVehicleConfig(), *, bus=None, clock: Callable[[], float] | None = None,
                 time_origin: float | None = None, params: VehicleParams | None = None,
                 cameras=None):
        self.config = config
        self.codec = default_codec(config.profile)
        overrides = {k: v for k, v in self.codec.profile.vehicle.items() if k in VehicleParams.__dataclass_fields__}
        self.params = params or VehicleParams(**overrides)
        self._own_bus = bus is None
        self.bus = bus if bus is not None else open_bus(config, config.bitrate or self.codec.profile.bitrate)
        self.clock = clock or time.time
        origin = self.clock() if time_origin is None else time_origin
        self.decoder = CanDecoder(self.codec, params=self.params, integrity=config.integrity, time_origin=origin)
        self.camera_source = cameras
        if self.camera_source is None and config.cameras:
            from parkpilot.vehicle.camera import CameraSource
            self.camera_source = CameraSource.from_toml(config.cameras, clock=lambda: self.t)
        self.cameras: list[CameraCalibration] = list(self.camera_source.calibrations) if self.camera_source else []
        self.nmea = None
        if config.nmea:
            if config.nmea_datum is None:
                raise ConfigError("an NMEA source needs the scene's datum (lat, lon)", field="--nmea-datum")
            from parkpilot.vehicle.nmea import NmeaGnss
            self.nmea = NmeaGnss(config.nmea, tuple(config.nmea_datum), clock=lambda: self.t)
        self.state = "manual"
        self._counters = {n: 0 for n in self.codec.profile.tx}
        self._next_tick = time.monotonic() + config.control_period
        # The frames of the tick in progress: received by its read(), sent by its write(); the first
        # tick keeps what was sent before it (an announcing heartbeat), so a recording holds them all.
        self.raw_frames: list = []
        self._read_once = False
        self.tx_errors = 0
        self.frames_rx = 0
        self._logger = None
        if config.log:
            import can
            try:
                self._logger = can.Logger(config.log)
            except (OSError, ValueError, ImportError) as exc:
                raise ConfigError(f"cannot write the CAN log ({exc})", source=config.log, field="--can-log") from None
        self._closed = False
        # Receive timestamps on another time base than the clock (some adapters count from their own
        # start): re-based once, on the first frame, when they differ by more than a second.
        self._ts_offset: float | None = None if bus is None else 0.0

    # --- port --------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.clock() - self.decoder.time_origin

    def read(self) -> SensorBundle:
        if self.config.realtime:
            delay = self._next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._next_tick = max(self._next_tick + self.config.control_period, time.monotonic())
        if self._read_once:
            self.raw_frames = []
        self._read_once = True
        dec, log, frames = self.decoder, self._logger, self.raw_frames
        sent_before = len(frames)
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            if self._ts_offset is None:
                now = self.clock()
                self._ts_offset = now - msg.timestamp if abs(now - msg.timestamp) > 1.0 else 0.0
            if self._ts_offset:
                msg.timestamp += self._ts_offset      # logged on the clock's base, like the tx frames
            frames.append(msg)
            if log is not None:
                log.on_message_received(msg)
            if msg.arbitration_id in self.codec.tx_ids and not msg.is_error_frame:
                # parkpilot never receives its own frames: another node sends on a command ID
                name = self.codec.specs[msg.arbitration_id].name
                dec.monitor.raise_fault(msg.timestamp - dec.time_origin, f"tx_conflict:{name}",
                                        "another node sends parkpilot's command ID")
            dec.feed_message(msg)
        self.frames_rx += len(frames) - sent_before
        self._bus_state()
        bundle = dec.flush(self.clock())
        if self.camera_source is not None:
            bundle.cameras.update(self.camera_source.grab(bundle.t))
        if self.nmea is not None:
            bundle.gnss.extend(self.nmea.poll())
        return bundle

    def tick_frames(self) -> list[CanFrame]:
        """This tick's raw frames on the drive's clock, for the recorder (the loop hands them over)."""
        origin = self.decoder.time_origin
        return [CanFrame(round(m.timestamp - origin, 6), m.arbitration_id, bytes(m.data), m.dlc, m.is_rx,
                         m.is_extended_id, m.is_error_frame, m.is_remote_frame) for m in self.raw_frames]

    def _bus_state(self) -> None:
        import can
        state = getattr(self.bus, "state", None)
        if state is can.BusState.ERROR:
            self.decoder.monitor.raise_fault(self.t, "bus_off:bus", "the interface reports ERROR (bus-off)")

    def set_autonomy_state(self, state) -> None:
        """The supervisor's mode (a Mode or its value): sent in the heartbeat; decides the enable bits."""
        value = getattr(state, "value", state)
        if value not in AUTONOMY_STATES:
            raise ConfigError(f"expected one of {', '.join(AUTONOMY_STATES)}, got {value!r}", field="autonomy_state")
        self.state = value

    @property
    def actuating(self) -> bool:
        return self.state in ACTUATING_STATES

    def command_frames(self, command: Command) -> list[tuple[str, bytes]]:
        """The frames of one tick's command (advances the counters)."""
        on = 1 if self.actuating else 0
        steer = command.steering_wheel_angle if math.isfinite(command.steering_wheel_angle) else 0.0
        thr = min(max(command.throttle, 0.0), 1.0) if math.isfinite(command.throttle) else 0.0
        brk = min(max(command.brake, 0.0), 1.0) if math.isfinite(command.brake) else 1.0
        lim = self.codec.db.get_message_by_name("STEER_COMMAND").get_signal_by_name("STEER_ANGLE_REQ").maximum
        values = {
            "STEER_COMMAND": {"STEER_ANGLE_REQ": min(max(math.degrees(steer), -lim), lim), "STEER_REQ_ENABLE": on},
            "LONG_COMMAND": {"THROTTLE_REQ": thr, "BRAKE_REQ": brk, "LONG_REQ_ENABLE": on},
            "GEAR_COMMAND": {"GEAR_REQ": GEARS.index(command.gear.value), "GEAR_REQ_ENABLE": on},
            "HEARTBEAT": {"AUTONOMY_STATE": AUTONOMY_STATES.index(self.state)},
        }
        out = []
        for name in self.codec.profile.tx:
            c = self._counters[name]
            self._counters[name] = (c + 1) & self.codec.by_name[name].counter_mask
            out.append((name, self.codec.encode(name, values[name], c)))
        return out

    def write(self, command: Command) -> None:
        if self._closed:
            return
        t = self.clock()
        for name, data in self.command_frames(command):
            self.send(name, data, t)

    def send(self, name: str, data: bytes, t: float | None = None) -> None:
        """Send one frame of a whitelisted message (anything else raises)."""
        import can
        spec = self.codec.by_name.get(name)
        if spec is None or spec.frame_id not in self.codec.tx_ids:
            raise ConfigError(f"{name} is not on the tx whitelist ({', '.join(self.codec.profile.tx)})",
                              field="tx")
        msg = can.Message(timestamp=self.clock() if t is None else t, arbitration_id=spec.frame_id, data=data,
                          is_extended_id=False, is_rx=False)
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError as exc:
            self.tx_errors += 1
            self.decoder.monitor.raise_fault(self.t, "bus_off:tx", f"send failed: {exc}")
            return
        self.raw_frames.append(msg)
        if self._logger is not None:
            self._logger.on_message_received(msg)

    # --- for the supervisor ------------------------------------------------------------------------
    @property
    def faults(self) -> tuple[str, ...]:
        return self.decoder.faults

    @property
    def fault_events(self):
        return self.decoder.monitor.events

    @property
    def driver_inputs(self) -> DriverInputs:
        return self.decoder.driver

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.state = "manual"
            self.write(Command(0.0, 0.0, 0.0, Gear.P))   # a last heartbeat with every enable bit clear
        finally:
            self._closed = True
            if self._logger is not None:
                self._logger.stop()
            if self.camera_source is not None:
                self.camera_source.close()
            if self.nmea is not None:
                self.nmea.close()
            if self._own_bus:
                self.bus.shutdown()
