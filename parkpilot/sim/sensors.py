"""Sensor models for the simulated car: IMU, wheel speed, steering angle, pedals, gear, GNSS/INS pose and
12 ultrasonic range sensors. Cameras live elsewhere (SimVehicle adds them), so this suite stays cheap.

Each sensor has its own frozen config (rate, noise, bias, latency) and its own random stream
(`episode.rng("imu")`, ...), so a seed reproduces every sample and adding a sensor never changes the
others. Defaults are those of real automotive parts, not idealised ones (see each config's comments).

Timing: `SensorSuite.collect(world)` is called once per physics step, after `world.step()`. Every sensor
samples on its own clock (t = n / rate); a sample's `t` is the time at which it is *valid*, and it is
handed out only once `t + latency` has passed, so a GNSS fix valid at 10.0 s with 120 ms latency comes
out of the collect() at 10.12 s. Values between physics steps are interpolated from the truth at the
two step boundaries (the bicycle model holds speed change and yaw rate constant over a step, so the
step's mean yaw rate and acceleration are exact there).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from parkpilot.types import (Gear, GearSample, GnssSample, ImuSample, PedalSample, SensorBundle,
                             SteeringSample, UltrasonicSample, VehicleParams, VehicleTruth,
                             UltrasonicMount, WheelSpeedSample, default_ultrasonic_mounts)

GRAVITY = 9.80665
_EPS_T = 1e-9           # float slack when comparing sample times with step times
_DEG = math.pi / 180.0


# --- configs ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ImuConfig:
    """Automotive 6-axis MEMS IMU (airbag/ESC class), mounted at the rear-axle centre, axes = ego frame."""

    rate_hz: float = 100.0
    latency_s: float = 0.0                    # on-board SPI: well below one physics step
    gyro_noise_density: float = 0.01 * _DEG   # rad/s/sqrt(Hz): 0.1 deg/s per sample at 100 Hz
    gyro_bias_min: float = 0.1 * _DEG         # turn-on bias magnitude, uniform in [min, max], random sign
    gyro_bias_max: float = 0.5 * _DEG
    gyro_bias_walk: float = 0.005 * _DEG      # rad/s/sqrt(s): slow in-run drift (temperature)
    gyro_scale_sigma: float = 0.003           # scale-factor error, 1 sigma (0.3 %)
    accel_noise_sigma: float = 0.05           # m/s^2 per sample: sensor noise plus body vibration
    accel_bias_sigma: float = 0.05            # m/s^2 turn-on bias per axis (~5 mg)
    accel_bias_walk: float = 0.001            # m/s^2/sqrt(s)


@dataclass(frozen=True)
class WheelSpeedConfig:
    """Vehicle speed from the ABS wheel-speed sensors as sent on CAN."""

    rate_hz: float = 50.0
    latency_s: float = 0.02                   # ECU filtering + bus
    resolution: float = 0.03                  # m/s, quantisation of the CAN signal (~0.1 km/h)
    noise_sigma: float = 0.02                 # m/s, edge-timing jitter
    scale_sigma: float = 0.005                # tyre radius error (pressure, wear), 1 sigma
    min_speed: float = 0.08                   # below this the edge period is too long: reads 0


@dataclass(frozen=True)
class SteeringConfig:
    """Steering-wheel angle sensor (SAS)."""

    rate_hz: float = 50.0
    latency_s: float = 0.01
    resolution: float = 0.1 * _DEG            # rad at the steering wheel
    noise_sigma: float = 0.1 * _DEG
    offset_sigma: float = 1.0 * _DEG          # zero-point error left after end-of-line alignment


@dataclass(frozen=True)
class PedalConfig:
    rate_hz: float = 50.0
    latency_s: float = 0.01
    resolution: float = 1.0 / 250.0           # 8-bit pedal position
    noise_sigma: float = 0.002


@dataclass(frozen=True)
class GearConfig:
    rate_hz: float = 2.0                      # periodic repeat; a change is also sent at once
    latency_s: float = 0.02


@dataclass(frozen=True)
class GnssConfig:
    """RTK-less automotive GNSS/INS (SBAS-corrected, fused with its own IMU) reporting the rear-axle pose.

    Horizontal error per axis = first-order Gauss-Markov part (multipath, atmosphere residuals after
    SBAS, INS smoothing) + white part: sqrt(0.15^2 + 0.30^2) = 0.335 m per axis, 0.47 m horizontal RMS.
    Correlation time 1 s. The error model decides what any filter can do: with a 2 s correlation time
    (0.20 m correlated + 0.25 m white) the EKF reaches 0.13 m position RMSE, with 5 s 0.17 m; a raw
    standalone receiver, whose error wanders for minutes, could not be beaten by 3x with dead reckoning
    at all. `benchmarks/ekf_accuracy.py --gnss-*` reproduces those runs.
    """

    rate_hz: float = 10.0
    latency_s: float = 0.12                   # validity time -> delivery
    white_sigma: float = 0.30                 # m per axis
    gm_sigma: float = 0.15                    # m per axis, stationary std of the correlated part
    gm_tau_s: float = 1.0
    yaw_white_sigma: float = 0.2 * _DEG
    yaw_gm_sigma: float = 0.3 * _DEG
    yaw_gm_tau_s: float = 10.0
    drop_prob: float = 0.02                   # single lost epochs
    outage_rate_hz: float = 1.0 / 120.0       # random multi-second outages (bridges, trees)
    outage_min_s: float = 0.5
    outage_max_s: float = 3.0
    outages: tuple[tuple[float, float], ...] = ()   # scheduled outages [t0, t1) of validity time

    @property
    def sigma_xy(self) -> float:
        """The 1-sigma per-axis accuracy the receiver reports."""
        return math.hypot(self.white_sigma, self.gm_sigma)

    @property
    def sigma_yaw(self) -> float:
        return math.hypot(self.yaw_white_sigma, self.yaw_gm_sigma)


@dataclass(frozen=True)
class UltrasonicConfig:
    """Park-distance-control sensors. A real transducer has a ~+-35 deg lobe and reports the nearest
    echo in it; we approximate the lobe with a few rays and take the nearest hit."""

    rate_hz: float = 20.0
    latency_s: float = 0.03
    min_range: float = 0.2                    # closer echoes are masked by ringing: reported as min_range
    max_range: float = 5.0                    # beyond: no echo (inf)
    noise_sigma: float = 0.01                 # m, plus noise_rel * range
    noise_rel: float = 0.01
    resolution: float = 0.01
    miss_prob: float = 0.02                   # a lost echo reads inf
    beam_half_angle: float = 15 * _DEG
    rays: int = 3                             # rays across the lobe (odd: one on the boresight)
    mounts: tuple[UltrasonicMount, ...] = field(default_factory=default_ultrasonic_mounts)


@dataclass(frozen=True)
class SensorSuiteConfig:
    """All sensors of the car; a sensor set to None is not simulated."""

    imu: ImuConfig | None = field(default_factory=ImuConfig)
    wheel_speed: WheelSpeedConfig | None = field(default_factory=WheelSpeedConfig)
    steering: SteeringConfig | None = field(default_factory=SteeringConfig)
    pedals: PedalConfig | None = field(default_factory=PedalConfig)
    gear: GearConfig | None = field(default_factory=GearConfig)
    gnss: GnssConfig | None = field(default_factory=GnssConfig)
    ultrasonic: UltrasonicConfig | None = field(default_factory=UltrasonicConfig)

    def to_dict(self) -> dict:
        return asdict(self)


# --- helpers ---------------------------------------------------------------------------------------

class _Normals:
    """Standard normals drawn from a Generator in blocks: scalar rng.normal() calls cost ~1 us each, a
    block draw amortises that. The sequence is the same as one long draw, so seeds stay reproducible."""

    def __init__(self, rng: np.random.Generator, block: int = 2048):
        self.rng, self.block = rng, block
        self._buf: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal(self.block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v

    def take(self, n: int) -> list[float]:
        """The next n normals, as n calls would give them."""
        i, buf = self._i, self._buf
        if i + n <= len(buf):
            self._i = i + n
            return buf[i:i + n]
        return [self() for _ in range(n)]


def _quantise(v: float, res: float) -> float:
    return round(v / res) * res if res > 0 else v


class _Step:
    """The truth over the last physics step (t0, t1]: interpolation for samples inside it."""

    __slots__ = ("t0", "t1", "a", "b", "w", "acc")

    def __init__(self, a: VehicleTruth, b: VehicleTruth):
        self.t0, self.t1, self.a, self.b = a.t, b.t, a, b
        dt = b.t - a.t
        # Exact mean yaw rate and acceleration of the step (the bicycle holds them constant over it).
        self.w = math.remainder(b.yaw - a.yaw, 2 * math.pi) / dt if dt > 0 else b.yaw_rate
        self.acc = (b.v - a.v) / dt if dt > 0 else b.accel

    def frac(self, t: float) -> float:
        dt = self.t1 - self.t0
        return min(max((t - self.t0) / dt, 0.0), 1.0) if dt > 0 else 1.0

    def v(self, t: float) -> float:
        f = self.frac(t)
        return self.a.v + f * (self.b.v - self.a.v)

    def pose(self, t: float) -> tuple[float, float, float]:
        f = self.frac(t)
        a, b = self.a, self.b
        return (a.x + f * (b.x - a.x), a.y + f * (b.y - a.y),
                math.remainder(a.yaw + f * math.remainder(b.yaw - a.yaw, 2 * math.pi), 2 * math.pi))

    def at(self, t: float) -> VehicleTruth:
        """Nearest step boundary for discrete signals (gear, pedals, steering angle)."""
        return self.b if t > 0.5 * (self.t0 + self.t1) else self.a


class _Sensor:
    """Clock and delivery queue shared by all sensors: samples at t = n / rate, delivered at t + latency."""

    def __init__(self, rate_hz: float, latency_s: float, t_start: float):
        self.period = 1.0 / rate_hz
        self.latency = latency_s
        self.n = math.floor(t_start / self.period + _EPS_T) + 1     # first sample strictly after start
        self.queue: deque = deque()

    def due(self, t_now: float):
        """Validity times of the samples taken up to t_now."""
        while self.n * self.period <= t_now + _EPS_T:
            yield self.n * self.period
            self.n += 1

    def deliver(self, t_now: float, out: list) -> None:
        q = self.queue
        while q and q[0][0] <= t_now + _EPS_T:
            out.append(q.popleft()[1])

    def push(self, t: float, sample) -> None:
        self.queue.append((t + self.latency, sample))


# --- sensors ---------------------------------------------------------------------------------------

class Imu(_Sensor):
    def __init__(self, cfg: ImuConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm = cfg, _Normals(rng)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        self.gyro_bias = [float(rng.normal(0.0, cfg.gyro_bias_max / 2)) for _ in range(2)]
        self.gyro_bias.append(sign * float(rng.uniform(cfg.gyro_bias_min, cfg.gyro_bias_max)))
        self.gyro_scale = 1.0 + float(rng.normal(0.0, cfg.gyro_scale_sigma))
        self.accel_bias = [float(rng.normal(0.0, cfg.accel_bias_sigma)) for _ in range(3)]
        self.gyro_sigma = cfg.gyro_noise_density * math.sqrt(cfg.rate_hz)
        self.gyro_walk = cfg.gyro_bias_walk * math.sqrt(self.period)
        self.accel_walk = cfg.accel_bias_walk * math.sqrt(self.period)

    def sample(self, step: _Step, t: float) -> ImuSample:
        c = self.cfg
        # The 12 normals of a sample in one go, in the order of the original per-draw calls: the bias
        # walks (gyro, accel per axis), then accelerometer and gyro noise.
        r = self.nrm.take(12)
        gb, ab = self.gyro_bias, self.accel_bias
        gw, aw = self.gyro_walk, self.accel_walk
        for i in range(3):
            gb[i] += gw * r[2 * i]
            ab[i] += aw * r[2 * i + 1]
        w = step.w
        v = step.v(t)
        s = c.accel_noise_sigma
        # Specific force in the ego frame on flat ground: longitudinal acceleration, centripetal v*w
        # (the rear-axle point has no side slip in the bicycle model), and the ground's reaction to g.
        accel = (step.acc + ab[0] + s * r[6], v * w + ab[1] + s * r[7], GRAVITY + ab[2] + s * r[8])
        gs = self.gyro_sigma
        gyro = (gb[0] + gs * r[9], gb[1] + gs * r[10], w * self.gyro_scale + gb[2] + gs * r[11])
        return ImuSample(t, accel, gyro)


class WheelSpeed(_Sensor):
    def __init__(self, cfg: WheelSpeedConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm = cfg, _Normals(rng)
        self.scale = 1.0 + float(rng.normal(0.0, cfg.scale_sigma))
        self.direction = 1.0

    def sample(self, step: _Step, t: float) -> WheelSpeedSample:
        c = self.cfg
        d = step.at(t).gear.direction
        if d:
            self.direction = float(d)   # wheel sensors are not directional: the sign comes from the gear
        speed = abs(step.v(t)) * self.scale + c.noise_sigma * self.nrm()
        speed = 0.0 if speed < c.min_speed else _quantise(speed, c.resolution)
        return WheelSpeedSample(t, self.direction * speed)


class SteeringAngle(_Sensor):
    def __init__(self, cfg: SteeringConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm = cfg, _Normals(rng)
        self.offset = float(rng.normal(0.0, cfg.offset_sigma))

    def sample(self, step: _Step, t: float) -> SteeringSample:
        f = step.frac(t)
        a = step.a.steering_wheel_angle + f * (step.b.steering_wheel_angle - step.a.steering_wheel_angle)
        meas = a + self.offset + self.cfg.noise_sigma * self.nrm()
        return SteeringSample(t, _quantise(meas, self.cfg.resolution))


class Pedals(_Sensor):
    def __init__(self, cfg: PedalConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm = cfg, _Normals(rng)

    def sample(self, step: _Step, t: float) -> PedalSample:
        tr, c = step.at(t), self.cfg

        def read(v: float) -> float:
            return min(max(_quantise(v + c.noise_sigma * self.nrm(), c.resolution), 0.0), 1.0) if v > 0 else 0.0
        return PedalSample(t, read(tr.throttle), read(tr.brake))


class GearSensor(_Sensor):
    def __init__(self, cfg: GearConfig, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.last: Gear | None = None

    def sample_step(self, step: _Step) -> None:
        for t in self.due(step.t1):
            self.push(t, GearSample(t, step.at(t).gear))
            self.last = step.at(t).gear
        if step.b.gear != self.last:          # event-driven message on a change
            self.last = step.b.gear
            self.push(step.t1, GearSample(step.t1, step.b.gear))


class Gnss(_Sensor):
    def __init__(self, cfg: GnssConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm, self.rng = cfg, _Normals(rng), rng
        # Start the correlated errors in their stationary distribution.
        self.ex, self.ey = cfg.gm_sigma * self.nrm(), cfg.gm_sigma * self.nrm()
        self.eyaw = cfg.yaw_gm_sigma * self.nrm()
        self.phi = math.exp(-self.period / cfg.gm_tau_s)
        self.phi_yaw = math.exp(-self.period / cfg.yaw_gm_tau_s)
        self.outage_until = -math.inf

    def sample(self, step: _Step, t: float) -> GnssSample | None:
        c, n = self.cfg, self.nrm
        # The error processes run on regardless of whether the epoch is delivered.
        q = c.gm_sigma * math.sqrt(1.0 - self.phi ** 2)
        self.ex = self.phi * self.ex + q * n()
        self.ey = self.phi * self.ey + q * n()
        self.eyaw = self.phi_yaw * self.eyaw + c.yaw_gm_sigma * math.sqrt(1.0 - self.phi_yaw ** 2) * n()
        wx, wy, wyaw = n(), n(), n()
        u_drop, u_out, u_len = self.rng.random(3)
        if c.outage_rate_hz > 0 and u_out < c.outage_rate_hz * self.period:
            self.outage_until = t + c.outage_min_s + u_len * (c.outage_max_s - c.outage_min_s)
        if t < self.outage_until or u_drop < c.drop_prob or any(a <= t < b for a, b in c.outages):
            return None
        x, y, yaw = step.pose(t)
        return GnssSample(t, x + self.ex + c.white_sigma * wx, y + self.ey + c.white_sigma * wy,
                          math.remainder(yaw + self.eyaw + c.yaw_white_sigma * wyaw, 2 * math.pi),
                          c.sigma_xy, c.sigma_yaw)


class Ultrasonic(_Sensor):
    def __init__(self, cfg: UltrasonicConfig, rng: np.random.Generator, t_start: float):
        super().__init__(cfg.rate_hz, cfg.latency_s, t_start)
        self.cfg, self.nrm, self.rng = cfg, _Normals(rng), rng
        k = max(int(cfg.rays), 1)
        offs = [0.0] if k == 1 else [cfg.beam_half_angle * (2 * i / (k - 1) - 1) for i in range(k)]
        self.rays = [(m.x, m.y, [m.yaw + o for o in offs]) for m in cfg.mounts]

    def sample(self, world, step: _Step, t: float) -> UltrasonicSample:
        c = self.cfg
        px, py, pyaw = step.pose(t)      # the scene is static: cast from the pose at the sample time
        cs, sn = math.cos(pyaw), math.sin(pyaw)
        miss = self.rng.random(len(self.rays)).tolist()
        out = []
        for (mx, my, yaws), u in zip(self.rays, miss):
            if u < c.miss_prob:              # a lost echo: no need to cast its rays
                out.append(math.inf)
                continue
            sx, sy = px + cs * mx - sn * my, py + sn * mx + cs * my
            r = min([world.raycast(sx, sy, pyaw + a, c.max_range) for a in yaws])
            if math.isinf(r):
                out.append(math.inf)
                continue
            r += (c.noise_sigma + c.noise_rel * r) * self.nrm()
            r = _quantise(min(max(r, c.min_range), c.max_range), c.resolution)
            out.append(r if r < c.max_range else math.inf)
        return UltrasonicSample(t, tuple(out))


# --- suite -----------------------------------------------------------------------------------------

class SensorSuite:
    """All non-camera sensors of the simulated car. Call `collect(world)` once after every world.step():
    it returns a SensorBundle (cameras empty) with every sample whose delivery time has come."""

    def __init__(self, world, episode=None, config: SensorSuiteConfig | None = None):
        self.world = world
        self.episode = episode if episode is not None else world.episode
        self.config = c = config or SensorSuiteConfig()
        ep, t0 = self.episode, world.t
        self.imu = Imu(c.imu, ep.rng("imu"), t0) if c.imu else None
        self.wheel_speed = WheelSpeed(c.wheel_speed, ep.rng("wheel_speed"), t0) if c.wheel_speed else None
        self.steering = SteeringAngle(c.steering, ep.rng("steering"), t0) if c.steering else None
        self.pedals = Pedals(c.pedals, ep.rng("pedals"), t0) if c.pedals else None
        self.gear = GearSensor(c.gear, t0) if c.gear else None
        self.gnss = Gnss(c.gnss, ep.rng("gnss"), t0) if c.gnss else None
        self.ultrasonic = Ultrasonic(c.ultrasonic, ep.rng("ultrasonic"), t0) if c.ultrasonic else None
        self._prev = world.truth()

    def collect(self, world=None) -> SensorBundle:
        world = world or self.world
        truth = world.truth()
        if truth.t <= self._prev.t + _EPS_T:         # called twice in one step: nothing new
            return SensorBundle(t=truth.t)
        step = _Step(self._prev, truth)
        self._prev = truth
        t = truth.t
        b = SensorBundle(t=t)
        for sensor, out in ((self.imu, b.imu), (self.wheel_speed, b.wheel_speed),
                            (self.steering, b.steering), (self.pedals, b.pedals)):
            if sensor is not None:
                for ts in sensor.due(t):
                    sensor.push(ts, sensor.sample(step, ts))
                sensor.deliver(t, out)
        if self.gear is not None:
            self.gear.sample_step(step)
            self.gear.deliver(t, b.gear)
        if self.gnss is not None:
            for ts in self.gnss.due(t):
                s = self.gnss.sample(step, ts)
                if s is not None:
                    self.gnss.push(ts, s)
            self.gnss.deliver(t, b.gnss)
        if self.ultrasonic is not None:
            for ts in self.ultrasonic.due(t):
                self.ultrasonic.push(ts, self.ultrasonic.sample(world, step, ts))
            self.ultrasonic.deliver(t, b.ultrasonic)
        return b

    @property
    def ultrasonic_mounts(self) -> tuple[UltrasonicMount, ...]:
        return self.config.ultrasonic.mounts if self.config.ultrasonic else ()
