"""Surround cameras for the simulator: the calibrated rig, projection helpers and the renderer.

One import site for everything camera-related (SimVehicle, the recorder, the model's position encoding,
tests); the pieces live in small modules beside it:
  camera_rig.py           rig layout (CameraRigConfig, default_rig) and projection maths
  render_appearance.py    per-episode look (asphalt, paint, sky, sun)
  render_mesh.py          the lot as world-frame polygons, built once per episode
  render3d.py             per-frame culling, clipping, painter's sort and OpenCV fills
"""
from parkpilot.sim.camera_rig import (CAMERA_NAMES, CameraRigConfig, camera_rotation, camera_to_ego,
                                      default_rig, ego_to_camera, pixel_rays, project_points)
from parkpilot.sim.render3d import RendererConfig, SurroundRenderer, clip_polygon, mosaic
from parkpilot.sim.render_appearance import Appearance
from parkpilot.sim.render_mesh import MeshConfig

__all__ = ["CAMERA_NAMES", "CameraRigConfig", "default_rig", "camera_rotation", "camera_to_ego",
           "ego_to_camera", "project_points", "pixel_rays", "SurroundRenderer", "RendererConfig",
           "MeshConfig", "Appearance", "clip_polygon", "mosaic"]
