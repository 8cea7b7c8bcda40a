"""Feature builders shared by the dataset (training) and the planner (inference), so that a model sees
exactly the same numbers in both. Pure numpy, no torch, no simulator.

Frames: world x east, y north; ego = rear-axle origin, x forward, y left (see ARCHITECTURE.md).
Pose tracks are (M, 3) arrays of x, y, yaw with increasing times (M,); x and y are interpolated
linearly, and a query outside the track takes the nearest end (np.interp clamps): before the first
sample the first pose repeats, after the last sample the last pose does (the episode-end padding).
"""
from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np

from parkpilot.types import CameraCalibration, EgoState, Gear, Slot, VehicleParams

EGO_FIELDS = ("accel", "yaw_rate", "v", "width", "length", "steering_wheel_angle", "throttle", "brake",
              "gear_dir")
GOAL_FIELDS = ("x", "y", "yaw", "width", "length")


def ego_vector(ego: EgoState, vehicle: VehicleParams) -> np.ndarray:
    """(9,) float32: [accel, yaw_rate, v, width, length, steering_wheel_angle, throttle, brake, gear_dir]
    with gear_dir +1 in D, -1 in R, 0 in P/N."""
    gear = ego.gear if isinstance(ego.gear, Gear) else Gear(ego.gear)
    return np.array([ego.accel, ego.yaw_rate, ego.v, vehicle.width, vehicle.length,
                     ego.steering_wheel_angle, ego.throttle, ego.brake, gear.direction], np.float32)


def goal_vector(slot: Slot | dict) -> np.ndarray:
    """(5,) float32: the target slot's global centre x, y, yaw, width, length."""
    get = slot.get if isinstance(slot, dict) else (lambda k: getattr(slot, k))
    return np.array([get(k) for k in GOAL_FIELDS], np.float32)


def intrinsics(cal: CameraCalibration, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """(3, 3) float32 K of a camera, scaled to image_size (H, W) when the images are resized. Pixel
    centres as in camera_geometry: u' + 0.5 = (u + 0.5) * scale."""
    k = np.asarray(cal.K, float).copy()
    if image_size is not None:
        sx, sy = image_size[1] / cal.width, image_size[0] / cal.height
        k[0, 0] *= sx
        k[1, 1] *= sy
        k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
        k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    return k.astype(np.float32)


def image_chw(bgr: np.ndarray, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """(3, H, W) uint8 RGB from an OpenCV BGR (H, W, 3) image, resized to image_size (H, W) with
    area averaging when given."""
    if image_size is not None and bgr.shape[:2] != tuple(image_size):
        bgr = cv2.resize(bgr, (int(image_size[1]), int(image_size[0])), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).transpose(2, 0, 1))


def pose_array(pose) -> np.ndarray:
    """(3,) float64 x, y, yaw of a Pose2, EgoState, VehicleTruth or sequence."""
    if hasattr(pose, "x") and hasattr(pose, "yaw"):
        return np.array([pose.x, pose.y, pose.yaw], float)
    a = np.asarray(pose, float)
    if a.shape != (3,):
        raise ValueError(f"a pose is (x, y, yaw), got shape {a.shape}")
    return a


def to_ego_frame(points: np.ndarray, pose_now) -> np.ndarray:
    """World (..., 2) points expressed in the ego frame of pose_now (x, y, yaw)."""
    x0, y0, yaw0 = pose_array(pose_now)
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = np.asarray(points, float) - (x0, y0)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def points_at(times: np.ndarray, poses: np.ndarray, query_t: np.ndarray, pose_now) -> np.ndarray:
    """Positions of a pose track at query times (any shape Q), linearly interpolated, in the ego frame
    of pose_now: (*Q, 2) float32."""
    times = np.asarray(times, float)
    poses = np.asarray(poses, float)
    if len(times) == 0:
        raise ValueError("empty pose track")
    q = np.asarray(query_t, float)
    xy = np.stack([np.interp(q, times, poses[:, 0]), np.interp(q, times, poses[:, 1])], axis=-1)
    return to_ego_frame(xy, pose_now).astype(np.float32)


def past_points(times, poses, t_now: float, pose_now, step: float = 0.2, count: int = 10) -> np.ndarray:
    """(count, 2): positions at t_now - k*step, k = 1..count (row 0 is the most recent), in the ego
    frame of pose_now; before the track's first sample its first pose repeats."""
    return points_at(times, poses, t_now - step * np.arange(1, count + 1), pose_now)


def future_points(times, poses, t_now: float, pose_now, step: float = 0.2, count: int = 30) -> np.ndarray:
    """(count, 2): positions at t_now + k*step, k = 1..count, in the ego frame of pose_now; past the
    track's end its last pose repeats (padding with the final pose)."""
    return points_at(times, poses, t_now + step * np.arange(1, count + 1), pose_now)


def resample_plan(points: np.ndarray, plan_step: float, step: float = 0.2, count: int = 30) -> np.ndarray:
    """A timed plan (P, 2) at k * plan_step, k = 1..P, in the ego frame it starts from (0 at t; the
    expert's label, drivers/plan_label.py) resampled to k * step, k = 1..count: (count, 2) float32; past
    its end the last point repeats."""
    pts = np.asarray(points, float).reshape(-1, 2)
    q = float(plan_step) * np.arange(0, len(pts) + 1)
    xs, ys = np.concatenate([[0.0], pts[:, 0]]), np.concatenate([[0.0], pts[:, 1]])
    k = step * np.arange(1, count + 1)
    return np.stack([np.interp(k, q, xs), np.interp(k, q, ys)], axis=-1).astype(np.float32)


class PoseHistory:
    """The inference-time side of past_points: a bounded history of estimated poses.

        history.append(ego.t, ego)                      # every tick (or every planning step)
        past = history.past(ego.t, ego, step, count)    # same numbers the dataset computes

    Keeps `horizon_s` seconds (plus one sample so interpolation at the oldest query is exact). A time
    that does not increase is ignored (np.interp needs increasing times)."""

    def __init__(self, horizon_s: float = 2.0):
        self.horizon_s = float(horizon_s)
        self._t: deque[float] = deque()
        self._p: deque[np.ndarray] = deque()

    def append(self, t: float, pose) -> None:
        if self._t and t <= self._t[-1]:
            return
        self._t.append(float(t))
        self._p.append(pose_array(pose))
        while len(self._t) > 2 and self._t[1] < t - self.horizon_s - 1e-9:
            self._t.popleft()
            self._p.popleft()

    def clear(self) -> None:
        self._t.clear()
        self._p.clear()

    def past(self, t_now: float, pose_now, step: float = 0.2, count: int = 10) -> np.ndarray:
        if not self._t:
            return np.zeros((count, 2), np.float32)    # no history yet: every past pose = now
        return past_points(np.fromiter(self._t, float), np.stack(self._p), t_now, pose_now, step, count)

    def __len__(self) -> int:
        return len(self._t)
