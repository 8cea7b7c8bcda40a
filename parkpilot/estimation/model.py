"""State layout, motion model and measurement models of the EKF (pure functions, numpy in and out).

State (rear-axle centre, world frame):
    x, y, yaw, v               pose and signed longitudinal speed
    gyro_bias                  z-gyro bias, rad/s (0.1-0.5 deg/s on MEMS parts: 10-30 deg/min if ignored)
    accel_bias                 x-accelerometer bias, m/s^2 (would integrate into speed)
    wheel_scale                wheel-speed scale error (tyre radius): 0.5 % is 0.5 m per 100 m
    steer_offset               road-wheel angle zero offset, rad (biases the kinematic yaw rate)
    gnss_ex, gnss_ey, gnss_eyaw  the receiver's time-correlated (Gauss-Markov) error: modelling it keeps
                               the filter from treating correlated fixes as independent (overconfidence)
"""
from __future__ import annotations

import math

import numpy as np

from parkpilot.estimation.config import EkfConfig

LABELS = ("x", "y", "yaw", "v", "gyro_bias", "accel_bias", "wheel_scale", "steer_offset",
          "gnss_ex", "gnss_ey", "gnss_eyaw")
X, Y, YAW, V, BG, BA, KS, DOFF, EX, EY, EYAW = range(len(LABELS))
N = len(LABELS)


def initial_covariance(cfg: EkfConfig, v_sigma: float | None = None) -> np.ndarray:
    """Covariance after initialising the pose from one GNSS fix z = p + e + w: the pose error is -(e + w),
    so it is anti-correlated with the Gauss-Markov error states."""
    P = np.zeros((N, N))
    gm, wh = cfg.gnss_gm_sigma ** 2, cfg.gnss_white_sigma ** 2
    ygm, ywh = cfg.gnss_yaw_gm_sigma ** 2, cfg.gnss_yaw_white_sigma ** 2
    for p, e in ((X, EX), (Y, EY)):
        P[p, p], P[e, e], P[p, e] = gm + wh, gm, -gm
        P[e, p] = -gm
    P[YAW, YAW], P[EYAW, EYAW], P[YAW, EYAW] = ygm + ywh, ygm, -ygm
    P[EYAW, YAW] = -ygm
    P[V, V] = (cfg.init_sigma_v if v_sigma is None else v_sigma) ** 2
    P[BG, BG] = cfg.init_sigma_gyro_bias ** 2
    P[BA, BA] = cfg.init_sigma_accel_bias ** 2
    P[KS, KS] = cfg.init_sigma_wheel_scale ** 2
    P[DOFF, DOFF] = cfg.init_sigma_steer_offset ** 2
    return P


class MotionModel:
    """IMU-driven kinematic model: yaw rate = gyro - bias, dv/dt = accel_x - bias, the rear axle moves
    along its heading. Integrated at the mid-point of the step (second order in dt)."""

    def __init__(self, cfg: EkfConfig):
        self.cfg = cfg

    def step(self, x: np.ndarray, accel: float, gyro: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns (x_next, F, Q) for a step of dt from x (column vector). Scalar maths on Python floats:
        this runs ~200 times per simulated second, numpy scalar indexing would triple its cost."""
        c = self.cfg
        xs = x[:, 0].tolist()
        yaw, v = xs[YAW], xs[V]
        w = gyro - xs[BG]
        a = accel - xs[BA]
        ym = yaw + 0.5 * w * dt
        vm = v + 0.5 * a * dt
        cy, sy = math.cos(ym), math.sin(ym)
        phi = math.exp(-dt / c.gnss_gm_tau_s)
        phi_yaw = math.exp(-dt / c.gnss_yaw_gm_tau_s)

        xs[X] += vm * dt * cy
        xs[Y] += vm * dt * sy
        xs[YAW] = math.remainder(yaw + w * dt, 2.0 * math.pi)
        xs[V] = v + a * dt
        xs[EX] *= phi
        xs[EY] *= phi
        xs[EYAW] *= phi_yaw
        xn = np.array(xs).reshape(N, 1)

        F = _EYE.copy()
        F[X, YAW] = -vm * dt * sy
        F[X, V] = dt * cy
        F[X, BG] = vm * dt * sy * 0.5 * dt
        F[X, BA] = -0.5 * dt * dt * cy
        F[Y, YAW] = vm * dt * cy
        F[Y, V] = dt * sy
        F[Y, BG] = -vm * dt * cy * 0.5 * dt
        F[Y, BA] = -0.5 * dt * dt * sy
        F[YAW, BG] = -dt
        F[V, BA] = -dt
        F[EX, EX] = F[EY, EY] = phi
        F[EYAW, EYAW] = phi_yaw

        q = [0.0] * N
        q[X] = q[Y] = c.pos_noise_density ** 2 * dt
        q[YAW] = c.gyro_noise_density ** 2 * dt + (c.gyro_scale_sigma * w * dt) ** 2
        q[V] = (c.accel_noise_density ** 2 + c.accel_model_density ** 2) * dt
        q[BG] = c.gyro_bias_walk ** 2 * dt
        q[BA] = c.accel_bias_walk ** 2 * dt
        q[KS] = c.wheel_scale_walk ** 2 * dt
        q[EX] = q[EY] = c.gnss_gm_sigma ** 2 * (1.0 - phi * phi)
        q[EYAW] = c.gnss_yaw_gm_sigma ** 2 * (1.0 - phi_yaw * phi_yaw)
        Q = np.zeros((N, N))
        Q.ravel()[::N + 1] = q            # a view of the diagonal: much cheaper than Q.flat
        return xn, F, Q


_EYE = np.eye(N)


def wheel_model(x: np.ndarray, cfg: EkfConfig, z: float) -> tuple[np.ndarray, float, float]:
    """Wheel speed = v (1 + wheel_scale). Returns (H, h(x), R) with h(x) and R as scalars."""
    v, ks = x[V, 0], x[KS, 0]
    H = np.zeros((1, N))
    H[0, V] = 1.0 + ks
    H[0, KS] = v
    if z == 0.0:
        # The sensor reads 0 anywhere below its minimum speed: uniform on (-min, min).
        r = cfg.wheel_min_speed ** 2 / 3.0 + cfg.wheel_sigma ** 2
    else:
        r = cfg.wheel_sigma ** 2 + cfg.wheel_resolution ** 2 / 12.0
    return H, v * (1.0 + ks), r


def kinematic_model(x: np.ndarray, cfg: EkfConfig, steering_wheel_angle: float, steering_ratio: float,
                    wheelbase: float) -> tuple[np.ndarray, float, float]:
    """Pseudo-measurement: the gyro reading z = bias + v tan(delta - offset) / L (no side slip at the rear
    axle). At standstill it observes the gyro bias directly; while driving it ties yaw rate to speed.
    Returns (H, h(x), R) with h(x) and R as scalars."""
    v, bg, off = x[V, 0], x[BG, 0], x[DOFF, 0]
    delta = steering_wheel_angle / steering_ratio - off
    tn = math.tan(delta)
    sec2 = 1.0 + tn * tn
    rate = v * tn / wheelbase
    H = np.zeros((1, N))
    H[0, V] = tn / wheelbase
    H[0, BG] = 1.0
    H[0, DOFF] = -v * sec2 / wheelbase
    sd = v * sec2 / wheelbase * cfg.steering_sigma / steering_ratio
    r = cfg.gyro_sample_sigma ** 2 + cfg.kin_sigma ** 2 + (cfg.kin_rel_sigma * rate) ** 2 + sd * sd
    return H, bg + rate, r


_H_GNSS = np.zeros((3, N))
_H_GNSS[0, X] = _H_GNSS[0, EX] = 1.0
_H_GNSS[1, Y] = _H_GNSS[1, EY] = 1.0
_H_GNSS[2, YAW] = _H_GNSS[2, EYAW] = 1.0


def gnss_model(x: np.ndarray, cfg: EkfConfig, sigma_xy: float, sigma_yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GNSS pose = pose + Gauss-Markov error + white noise. R holds the white part only."""
    hx = np.array([[x[X, 0] + x[EX, 0]], [x[Y, 0] + x[EY, 0]], [x[YAW, 0] + x[EYAW, 0]]])
    sxy, syaw = cfg.gnss_white_sigma, cfg.gnss_yaw_white_sigma
    if cfg.gnss_scale_by_reported:
        nom_xy = math.hypot(cfg.gnss_white_sigma, cfg.gnss_gm_sigma)
        nom_yaw = math.hypot(cfg.gnss_yaw_white_sigma, cfg.gnss_yaw_gm_sigma)
        sxy *= max(1.0, sigma_xy / nom_xy) if sigma_xy > 0 else 1.0
        syaw *= max(1.0, sigma_yaw / nom_yaw) if sigma_yaw > 0 else 1.0
    R = np.diag([sxy * sxy, sxy * sxy, syaw * syaw])
    return _H_GNSS, hx, R


def pose_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """z - h(x) for [x, y, yaw] with the angle wrapped."""
    y = z - hx
    y[2, 0] = math.remainder(y[2, 0], 2.0 * math.pi)
    return y
