"""Small dataclasses that cross package borders: vehicle parameters, commands, measurements, ego state,
slots, trajectories and camera calibration. SI units throughout (m, s, rad, m/s)."""
from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from parkpilot.geometry import Pose2


class Gear(str, enum.Enum):
    P = "P"
    R = "R"
    N = "N"
    D = "D"

    @property
    def direction(self) -> int:
        """+1 forward, -1 reverse, 0 no drive torque."""
        return {"D": 1, "R": -1}.get(self.value, 0)


@dataclass(frozen=True)
class VehicleParams:
    """Geometry and actuator limits of the car. The simulator uses them as the truth; controllers and
    planners use them as their (calibrated) model of the car."""

    length: float = 4.7
    width: float = 1.9
    height: float = 1.5
    wheelbase: float = 2.8
    rear_overhang: float = 0.95          # rear bumper to rear axle
    track: float = 1.6
    steering_ratio: float = 15.0         # steering-wheel angle / road-wheel angle
    max_wheel_angle: float = math.radians(35.0)
    max_wheel_rate: float = math.radians(40.0)   # road-wheel rad/s (~600 deg/s at the steering wheel)
    steer_tau: float = 0.08              # first-order lag of the steering actuator, s
    max_accel: float = 3.0               # full throttle at standstill, m/s^2
    max_decel: float = 8.0               # full brake, m/s^2
    creep_accel: float = 0.6             # idle-torque acceleration at standstill in D/R, m/s^2
    creep_speed: float = 1.5             # speed at which idle torque fades out, m/s
    rolling_resistance: float = 0.12     # m/s^2
    drag_coeff: float = 0.0004           # aerodynamic term, 1/m (a = c * v^2)
    throttle_tau: float = 0.15           # powertrain lag, s
    max_speed_forward: float = 20.0
    max_speed_reverse: float = 3.0

    @property
    def center_offset(self) -> float:
        """Distance from the rear axle forward to the geometric centre."""
        return 0.5 * self.length - self.rear_overhang

    @property
    def front_overhang(self) -> float:
        return self.length - self.wheelbase - self.rear_overhang

    @property
    def max_steering_wheel_angle(self) -> float:
        return self.max_wheel_angle * self.steering_ratio

    @property
    def min_turn_radius(self) -> float:
        """Turning radius of the rear-axle centre at full lock."""
        return self.wheelbase / math.tan(self.max_wheel_angle)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class Command:
    """What a driver asks of the car: steering-wheel angle (rad, + left), pedals in [0, 1], gear."""

    steering_wheel_angle: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0
    gear: Gear = Gear.D

    def to_dict(self) -> dict:
        return {"steering_wheel_angle": self.steering_wheel_angle, "throttle": self.throttle,
                "brake": self.brake, "gear": self.gear.value}

    @staticmethod
    def from_dict(d: dict) -> "Command":
        return Command(float(d["steering_wheel_angle"]), float(d["throttle"]), float(d["brake"]),
                       Gear(d["gear"]))


# --- measurements: each carries the time at which it is valid (t, monotonic seconds) -------------

@dataclass(frozen=True, slots=True)
class ImuSample:
    t: float
    accel: tuple[float, float, float]    # specific force in the IMU (= ego) frame, m/s^2
    gyro: tuple[float, float, float]     # angular rate, rad/s (gyro[2] = yaw rate)


@dataclass(frozen=True, slots=True)
class WheelSpeedSample:
    t: float
    speed: float                         # vehicle speed from wheel ticks, signed by gear, m/s


@dataclass(frozen=True, slots=True)
class SteeringSample:
    t: float
    steering_wheel_angle: float          # rad, + left


@dataclass(frozen=True, slots=True)
class PedalSample:
    t: float
    throttle: float
    brake: float


@dataclass(frozen=True, slots=True)
class GearSample:
    t: float
    gear: Gear


@dataclass(frozen=True, slots=True)
class GnssSample:
    t: float                             # time of validity (arrives later: see SensorBundle.t)
    x: float                             # world-frame position of the rear-axle centre, m
    y: float
    yaw: float                           # INS heading, rad
    sigma_xy: float                      # reported 1-sigma horizontal accuracy, m
    sigma_yaw: float


@dataclass(frozen=True, slots=True)
class UltrasonicSample:
    t: float
    ranges: tuple[float, ...]            # one per sensor, m; math.inf where no echo


@dataclass(frozen=True, slots=True)
class CameraFrame:
    t: float
    name: str
    image: np.ndarray                    # (H, W, 3) uint8, BGR (OpenCV order)


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One raw classic-CAN frame a CAN car received (rx) or sent (tx), at `t` on the drive's clock (the
    vehicle's time origin, like every measurement). Field names are python-can's `Message` attributes.
    An error frame's `arbitration_id` holds its error class (SocketCAN CAN_ERR_* bits, 0x40 bus-off)."""

    t: float
    arbitration_id: int
    data: bytes
    dlc: int
    is_rx: bool = True
    is_extended_id: bool = False
    is_error_frame: bool = False
    is_remote_frame: bool = False


@dataclass(slots=True)
class SensorBundle:
    """Everything that arrived since the previous read(), stamped with the time of the read."""

    t: float
    imu: list[ImuSample] = field(default_factory=list)
    wheel_speed: list[WheelSpeedSample] = field(default_factory=list)
    steering: list[SteeringSample] = field(default_factory=list)
    pedals: list[PedalSample] = field(default_factory=list)
    gear: list[GearSample] = field(default_factory=list)
    gnss: list[GnssSample] = field(default_factory=list)
    ultrasonic: list[UltrasonicSample] = field(default_factory=list)
    cameras: dict[str, CameraFrame] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """Simulator ground truth. For labels, metrics and tests only: drivers never see it."""

    t: float
    x: float                             # rear-axle centre, world frame
    y: float
    yaw: float
    v: float                             # signed longitudinal speed, m/s
    yaw_rate: float
    accel: float                         # signed longitudinal acceleration, m/s^2
    wheel_angle: float                   # road-wheel angle, rad
    steering_wheel_angle: float
    throttle: float
    brake: float
    gear: Gear

    @property
    def pose(self) -> Pose2:
        return Pose2(self.x, self.y, self.yaw)


@dataclass(frozen=True)
class EgoState:
    """The estimate the drivers act on (from the EKF, on the sim and on the real car alike)."""

    t: float
    x: float                             # rear-axle centre, world frame
    y: float
    yaw: float
    v: float                             # signed longitudinal speed, m/s
    yaw_rate: float = 0.0
    accel: float = 0.0
    steering_wheel_angle: float = 0.0
    wheel_angle: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0
    gear: Gear = Gear.P
    cov: np.ndarray | None = None        # covariance of the estimator's state, order in `cov_labels`
    cov_labels: tuple[str, ...] = ()

    @property
    def pose(self) -> Pose2:
        return Pose2(self.x, self.y, self.yaw)


@dataclass(frozen=True, slots=True)
class Slot:
    """A parking slot. `yaw` points from the aisle into the slot (the heading of a car parked nose-in)."""

    id: int
    row: str
    index: int
    x: float                             # slot centre
    y: float
    yaw: float
    width: float
    length: float
    both_directions: bool = True         # nose-in and reverse-in both allowed

    @property
    def pose(self) -> Pose2:
        return Pose2(self.x, self.y, self.yaw)

    def corners(self) -> np.ndarray:
        from parkpilot.geometry import rect_corners
        return rect_corners(self.x, self.y, self.yaw, self.length, self.width)


@dataclass(frozen=True)
class Trajectory:
    """Waypoints for a controller: (N, 2) positions in the ego frame of time `t0` (rear axle), spaced
    `dt` seconds apart. The model predicts N = 30; a planner may give any N."""

    points: np.ndarray
    dt: float
    t0: float = 0.0


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics plus the mounting pose in the ego frame (rear axle origin, x fwd, y left, z up).
    yaw rotates about z (0 = looking forward), pitch about the camera's left axis (+ = looking down)."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    x: float
    y: float
    z: float
    yaw: float
    pitch: float = 0.0
    roll: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "CameraCalibration":
        return CameraCalibration(**d)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


# --- park-distance sensor layout (simulator, supervisor and real car share it) -----------------------

_DEG_RAD = math.pi / 180.0


@dataclass(frozen=True)
class UltrasonicMount:
    name: str
    x: float                                  # ego frame (rear-axle origin), m
    y: float
    yaw: float                                # boresight, rad (0 = forward)


def default_ultrasonic_mounts(p: VehicleParams = VehicleParams()) -> tuple[UltrasonicMount, ...]:
    """The simulated car's park-distance sensors (the simulator places them, the supervisor reads their
    echoes): 4 front, 4 rear (outer ones angled out, like real PDC), 2 per side near the wheel arches."""
    xf, xr, hw = p.length - p.rear_overhang, -p.rear_overhang, 0.5 * p.width
    inner, outer, corner_back = 0.3, hw - 0.2, 0.15
    return (
        UltrasonicMount("front_left_outer", xf - corner_back, outer, 40 * _DEG_RAD),
        UltrasonicMount("front_left_inner", xf, inner, 8 * _DEG_RAD),
        UltrasonicMount("front_right_inner", xf, -inner, -8 * _DEG_RAD),
        UltrasonicMount("front_right_outer", xf - corner_back, -outer, -40 * _DEG_RAD),
        UltrasonicMount("rear_left_outer", xr + corner_back, outer, 140 * _DEG_RAD),
        UltrasonicMount("rear_left_inner", xr, inner, 172 * _DEG_RAD),
        UltrasonicMount("rear_right_inner", xr, -inner, -172 * _DEG_RAD),
        UltrasonicMount("rear_right_outer", xr + corner_back, -outer, -140 * _DEG_RAD),
        UltrasonicMount("left_front", xf - 0.6, hw, 90 * _DEG_RAD),
        UltrasonicMount("left_rear", xr + 0.5, hw, 90 * _DEG_RAD),
        UltrasonicMount("right_front", xf - 0.6, -hw, -90 * _DEG_RAD),
        UltrasonicMount("right_rear", xr + 0.5, -hw, -90 * _DEG_RAD),
    )


@dataclass(frozen=True)
class ExpertPlan:
    """The scripted expert's plan from this tick's estimate, as a timed trajectory (recording schema 1.4,
    /planning/expert_plan), and whether this tick's command was perturbed (collect --perturb).

    `points` (K, 2): the rear axle at t + k * step_s, k = 1..K, in the ego frame of the estimate the
    expert acted on (drivers/plan_label.py); the dataset's `expert_plan` label resamples it.
    `steer_offset` (rad, steering wheel) and `pedal_offset` (throttle minus brake) are what was added to
    the expert's command this tick (0 when not perturbed)."""

    t: float
    step_s: float
    points: np.ndarray
    perturbed: bool = False
    steer_offset: float = 0.0
    pedal_offset: float = 0.0
