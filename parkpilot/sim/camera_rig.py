"""The surround camera rig: where the four pinhole cameras (front, rear, left, right) sit on the ego car.
The projection maths every consumer of camera data shares lives in `parkpilot.camera_geometry` (the
model reads recordings and may not import the simulator); it is re-exported here for the renderer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from parkpilot.camera_geometry import (camera_rotation, camera_to_ego, ego_to_camera,  # noqa: F401
                                       pixel_rays, project_points)
from parkpilot.errors import ConfigError
from parkpilot.types import CameraCalibration, VehicleParams

CAMERA_NAMES = ("front", "rear", "left", "right")

@dataclass(frozen=True)
class CameraRigConfig:
    """Where the four cameras sit and how wide they see. Defaults follow a production surround-view rig
    (grille, boot lid, under the mirrors), narrowed to pinhole optics (~110 deg instead of fisheye)."""

    width: int = 160
    height: int = 120
    hfov_deg: float = 110.0              # horizontal field of view of every camera
    bumper_inset: float = 0.05           # front/rear cameras sit this far inside the bumper line, m
    front_z: float = 0.70
    front_pitch_deg: float = 20.0
    rear_z: float = 0.95                 # boot-lid handle height
    rear_pitch_deg: float = 25.0
    side_setback: float = 0.80           # mirrors sit this far behind the front axle, m
    side_z: float = 1.00
    side_pitch_deg: float = 35.0

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"image size must be positive, got {self.width}x{self.height}",
                              field="camera_rig.width/height")
        if not 10.0 <= self.hfov_deg <= 170.0:
            raise ConfigError(f"expected 10-170 deg for a pinhole camera, got {self.hfov_deg}",
                              field="camera_rig.hfov_deg")


def default_rig(width: int | None = None, height: int | None = None,
                vehicle: VehicleParams = VehicleParams(),
                config: CameraRigConfig = CameraRigConfig()) -> list[CameraCalibration]:
    """The four calibrated cameras in the order front, rear, left, right. `width`/`height` override the
    config's resolution (focal length scales with the width so the field of view stays the same)."""
    w = int(width if width is not None else config.width)
    h = int(height if height is not None else config.height)
    if w <= 0 or h <= 0:
        raise ConfigError(f"image size must be positive, got {w}x{h}", field="camera_rig.width/height")
    f = 0.5 * w / math.tan(math.radians(0.5 * config.hfov_deg))   # square pixels: fy = fx
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    front_x = vehicle.length - vehicle.rear_overhang - config.bumper_inset
    rear_x = -vehicle.rear_overhang + config.bumper_inset
    side_x = vehicle.wheelbase - config.side_setback
    side_y = 0.5 * vehicle.width
    rad = math.radians

    def cam(name, x, y, z, yaw, pitch):
        return CameraCalibration(name, w, h, f, f, cx, cy, float(x), float(y), float(z), float(yaw),
                                 float(pitch), 0.0)

    return [
        cam("front", front_x, 0.0, config.front_z, 0.0, rad(config.front_pitch_deg)),
        cam("rear", rear_x, 0.0, config.rear_z, math.pi, rad(config.rear_pitch_deg)),
        cam("left", side_x, side_y, config.side_z, 0.5 * math.pi, rad(config.side_pitch_deg)),
        cam("right", side_x, -side_y, config.side_z, -0.5 * math.pi, rad(config.side_pitch_deg)),
    ]
