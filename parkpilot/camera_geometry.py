"""Camera frame maths shared by every consumer of camera data: the simulator's renderer, the model's
PETR-style 3D position encoding, the real car's camera source and tests. It depends on the calibration
only, so `learning` (which never imports `sim`) uses it on simulator and real-car recordings alike.

Frames. Ego: rear-axle origin, x forward, y left, z up. Camera: OpenCV convention, z along the optical
axis, x right, y down (image u to the right, v down). Integer pixel coordinates are pixel centres, as in
OpenCV's drawing and remapping functions, so the principal point of a centred camera is (W-1)/2, (H-1)/2.

Mounting. A camera with yaw = pitch = roll = 0 looks along ego +x. Its orientation in the ego frame is
Rz(yaw) @ Ry(pitch) @ Rx(roll) applied to that forward-looking camera: yaw turns it to the left, pitch
(a right-handed turn about ego +y, the car's left axis) tilts the optical axis down, roll turns it about
its own optical (forward) axis. These are exactly the numbers stored in CameraCalibration, so a
recording's calibration reproduces the projection without any other state.
"""
from __future__ import annotations

import math

import numpy as np

from parkpilot.types import CameraCalibration

# Columns are the OpenCV camera axes (x right, y down, z forward) written in the ego frame of a camera
# that looks straight ahead: right = -y_ego, down = -z_ego, forward = +x_ego.
_R_FORWARD_CAM = np.array([[0.0, 0.0, 1.0],
                           [-1.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def camera_rotation(cal: CameraCalibration) -> np.ndarray:
    """3x3 rotation taking camera-frame (OpenCV) vectors into the ego frame."""
    return _rz(cal.yaw) @ _ry(cal.pitch) @ _rx(cal.roll) @ _R_FORWARD_CAM


def camera_to_ego(cal: CameraCalibration) -> np.ndarray:
    """4x4 homogeneous transform: p_ego = T @ p_cam."""
    t = np.eye(4)
    t[:3, :3] = camera_rotation(cal)
    t[:3, 3] = (cal.x, cal.y, cal.z)
    return t


def ego_to_camera(cal: CameraCalibration) -> np.ndarray:
    """4x4 inverse of camera_to_ego: p_cam = T @ p_ego."""
    r = camera_rotation(cal)
    t = np.eye(4)
    t[:3, :3] = r.T
    t[:3, 3] = -r.T @ np.array([cal.x, cal.y, cal.z])
    return t


def project_points(cal: CameraCalibration, pts_ego: np.ndarray,
                   near: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) ego-frame points to pixels. Returns uv (N, 2) and a mask that is True where the
    point lies at least `near` metres in front of the camera and inside the image (pixel areas
    [-0.5, W-0.5) x [-0.5, H-0.5)). uv is NaN for points at or behind the camera plane, so a caller that
    ignores the mask cannot mistake a mirrored point for a real one."""
    p = np.atleast_2d(np.asarray(pts_ego, dtype=float))
    r = camera_rotation(cal)
    pc = (p - np.array([cal.x, cal.y, cal.z])) @ r        # row form of r.T @ (p - t)
    z = pc[:, 2]
    front = z > near
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 1e-12, cal.fx * pc[:, 0] / z + cal.cx, np.nan)
        v = np.where(z > 1e-12, cal.fy * pc[:, 1] / z + cal.cy, np.nan)
        inside = (u >= -0.5) & (u < cal.width - 0.5) & (v >= -0.5) & (v < cal.height - 0.5)
    return np.stack([u, v], axis=1), front & inside


def pixel_rays(cal: CameraCalibration) -> np.ndarray:
    """(H, W, 3) unit viewing rays in the ego frame, one per pixel centre; they start at the camera
    position (cal.x, cal.y, cal.z). This is what a PETR-style 3D position encoding samples depths on."""
    u, v = np.meshgrid(np.arange(cal.width, dtype=float), np.arange(cal.height, dtype=float))
    d = np.stack([(u - cal.cx) / cal.fx, (v - cal.cy) / cal.fy, np.ones_like(u)], axis=-1)
    d = d @ camera_rotation(cal).T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)
