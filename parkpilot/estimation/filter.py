"""filterpy's ExtendedKalmanFilter with the nonlinear IMU motion model and chi-square innovation gating.

filterpy's predict() is linear (x = F x + B u); we override predict_x to integrate the kinematic model
and set F (its Jacobian at the prior) and Q, which predict() then uses for P = F P F' + Q.

The update is filterpy's (same attributes y/S/K/x_post/P_post set), re-implemented here with the gate
in front, without its per-call deepcopy and general matrix inverse, and with P - K S K' instead of the
Joseph form (equal for the optimal gain; symmetrised after): the filter runs ~300 updates per simulated
second (replays included) and filterpy's version was half of the EKF's time. Scalar measurements (wheel
speed, the kinematic yaw rate: all but GNSS) have their own update that keeps z, h(x), R, the innovation
and its variance as Python floats: the same IEEE arithmetic as on 1x1 arrays without their per-operation
overhead.
"""
from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from parkpilot.estimation.config import EkfConfig
from parkpilot.estimation.model import N, MotionModel


class GatedEkf(ExtendedKalmanFilter):
    def __init__(self, cfg: EkfConfig):
        super().__init__(dim_x=N, dim_z=3)
        self.motion = MotionModel(cfg)

    def predict_x(self, u=0) -> None:
        accel, gyro, dt = u
        self.x, self.F, self.Q = self.motion.step(self.x, accel, gyro, dt)

    def predict(self, u=0) -> None:
        # filterpy's predict plus keeping P symmetric; x_prior/P_prior are not kept (nobody reads them).
        self.predict_x(u)
        F = self.F
        self.P = F @ self.P @ F.T + self.Q

    def gated_update(self, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray, gate: float,
                     residual=np.subtract) -> tuple[bool, float]:
        """Update with measurement z (column, 2 or more rows) unless its squared Mahalanobis distance
        exceeds `gate`. Returns (accepted, d2). H and hx are evaluated at the current x by the caller."""
        y = residual(z, hx)
        PHt = self.P @ H.T
        S = H @ PHt + R
        try:
            SI_y = np.linalg.solve(S, y)
            K = np.linalg.solve(S, PHt.T).T          # S symmetric: K = P H' S^-1
        except np.linalg.LinAlgError:
            return False, math.inf
        d2 = (y.T @ SI_y).item()
        if not math.isfinite(d2) or d2 > gate:
            return False, d2
        self._apply_gain(y, S, K, PHt)
        return True, d2

    def gated_update_scalar(self, z: float, H: np.ndarray, hx: float, r: float,
                            gate: float) -> tuple[bool, float]:
        """gated_update for one measurement: z, h(x) and its variance r as floats, H of shape (1, N)."""
        y = float(z) - hx
        PHt = self.P @ H.T
        S = H @ PHt + r
        s = S.item()
        if not s > 0.0:
            return False, math.inf
        d2 = y * y / s
        if not math.isfinite(d2) or d2 > gate:
            return False, d2
        self._apply_gain(np.array([[y]]), S, PHt / s, PHt)
        return True, d2

    def _apply_gain(self, y: np.ndarray, S: np.ndarray, K: np.ndarray, PHt: np.ndarray) -> None:
        self.y, self.S, self.K = y, S, K
        self.x = self.x + K @ y
        # P - K S K' (= the Joseph form for the optimal gain, at a third of the cost), symmetrised.
        P = self.P - K @ PHt.T
        self.P = 0.5 * (P + P.T)
        self.x_post, self.P_post = self.x, self.P
