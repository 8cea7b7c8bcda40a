"""Surround-view camera renderer: flat-shaded polygons drawn with OpenCV, painter's algorithm, no depth
buffer. Fast enough (a few ms for all four 160x120 views on one core, see benchmarks/camera_speed.py) to
run at the cameras' 10 Hz inside headless data generation, and exact enough that what it draws lands where
`project_points` says.

Per frame and camera: move the frustum planes (near, far, image sides) into the world and cull whole
faces whose corners all lie outside one of them, plus backfaces, in a few whole-array operations; move
only the surviving faces into the camera frame; clip the few that reach behind the camera or far past
the image (a guard band) in 3D, so no point behind the camera is ever projected and fixed-point pixel
coordinates stay small; paint the ground layer in order, then solids far to near. The world's geometry
and each camera's sky/horizon background are built once per episode.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from parkpilot.episode import Episode
from parkpilot.errors import ConfigError
from parkpilot.geometry import Pose2
from parkpilot.scene import Scene
from parkpilot.sim.camera_rig import camera_rotation, default_rig, pixel_rays
from parkpilot.sim.render_appearance import Appearance
from parkpilot.sim.render_mesh import Mesh, MeshConfig, build_mesh
from parkpilot.types import CameraCalibration

_SHIFT = 4                                # fixed-point fraction bits for cv2 polygon vertices
_SCALE = float(1 << _SHIFT)


@dataclass(frozen=True)
class RendererConfig:
    near: float = 0.05                   # near clipping plane, m in front of the camera
    max_distance: float = 80.0           # faces wholly farther than this (along the optical axis) are skipped
    guard_band: float = 1.0              # faces reaching more than this many image sizes past the edges
                                         # are clipped in 3D before projection
    antialias: bool = True               # cv2.LINE_AA edges: thin paint lines stay continuous, camera-like
                                         # softness; ~20% slower per call at 160x120
    appearance_variation: bool = True    # per-episode look from episode.rng("appearance")
    mesh: MeshConfig = field(default_factory=MeshConfig)

    def __post_init__(self):
        if not 0.0 < self.near < self.max_distance:
            raise ConfigError(f"expected 0 < near < max_distance, got near={self.near}, "
                              f"max_distance={self.max_distance}", field="renderer.near")
        if self.guard_band < 0.0:
            raise ConfigError(f"must be >= 0, got {self.guard_band}", field="renderer.guard_band")


@dataclass
class _Camera:
    cal: CameraCalibration
    rot: np.ndarray                      # (3, 3) camera -> ego
    pos: np.ndarray                      # (3,) in the ego frame
    cull_n: np.ndarray                   # (3, 6) plane normals (columns), camera frame
    cull_d: np.ndarray                   # (6,)
    clip_planes: list                    # [(a, b, c, d)] near + guard band, for Sutherland-Hodgman
    background: np.ndarray               # (H, W, 3) uint8 sky and distant ground
    guard: tuple                         # guard band as |x - a z| <= b z, |y - c z| <= e z: (a, b, c, e)
    fscale: np.ndarray                   # (2,) fx, fy in fixed point
    cscale: np.ndarray                   # (2,) cx, cy in fixed point (+0.5: floor then rounds)


class SurroundRenderer:
    """Renders the rig's views of one episode's world. `obstacles` are World.obstacles (None: built from
    the scene and episode the same way World does)."""

    def __init__(self, scene: Scene, episode: Episode, obstacles=None,
                 rig: list[CameraCalibration] | None = None, config: RendererConfig = RendererConfig()):
        self.scene, self.episode, self.config = scene, episode, config
        self.rig = list(rig) if rig is not None else default_rig()
        if obstacles is None:
            from parkpilot.sim.world import World     # pymunk only when the caller has no world yet
            obstacles = World(scene, episode).obstacles
        rng = episode.rng("appearance")
        self.appearance = Appearance.sample(rng) if config.appearance_variation else Appearance()
        self.mesh: Mesh = build_mesh(scene, obstacles, self.appearance, rng, config.mesh)
        m = self.mesh
        self._q = m.quads.reshape(3, -1)
        self._colors = m.colors
        self._cams = [self._make_camera(cal) for cal in self.rig]
        self._line = cv2.LINE_AA if config.antialias else cv2.LINE_8

    # --- setup --------------------------------------------------------------------------------------
    def _make_camera(self, cal: CameraCalibration) -> _Camera:
        cfg = self.config
        g = cfg.guard_band

        def side_planes(u0, u1, v0, v1):
            # u >= u0  <=>  x - a z >= 0 with a = (u0 - cx) / fx, and so on for the other three sides.
            a0, a1 = (u0 - cal.cx) / cal.fx, (u1 - cal.cx) / cal.fx
            b0, b1 = (v0 - cal.cy) / cal.fy, (v1 - cal.cy) / cal.fy
            return [(1.0, 0.0, -a0, 0.0), (-1.0, 0.0, a1, 0.0), (0.0, 1.0, -b0, 0.0), (0.0, -1.0, b1, 0.0)]

        w, h = cal.width, cal.height
        near = (0.0, 0.0, 1.0, -cfg.near)
        # Cull one pixel beyond the image: anti-aliased edges of a face just outside still bleed in.
        cull = [near, (0.0, 0.0, -1.0, cfg.max_distance)] + side_planes(-1.5, w + 0.5, -1.5, h + 0.5)
        clip = [near] + side_planes(-0.5 - g * w, w - 0.5 + g * w, -0.5 - g * h, h - 0.5 + g * h)
        cull_a = np.array(cull)
        # The same band as centre +- half-width of the slope range: two abs() tests per axis, vectorised.
        a0, a1 = -clip[1][2], clip[2][2]
        b0, b1 = -clip[3][2], clip[4][2]
        guard = (0.5 * (a0 + a1), 0.5 * (a1 - a0), 0.5 * (b0 + b1), 0.5 * (b1 - b0))
        return _Camera(cal, camera_rotation(cal), np.array([cal.x, cal.y, cal.z]),
                       np.ascontiguousarray(cull_a[:, :3].T), cull_a[:, 3].copy(), clip,
                       self._background(cal), guard, np.array([cal.fx, cal.fy]) * _SCALE,
                       np.array([cal.cx, cal.cy]) * _SCALE + 0.5)

    def _background(self, cal: CameraCalibration) -> np.ndarray:
        """Sky gradient above the horizon, hazy verge below. The car stays level, so this depends only on
        the camera's mounting and can be computed once."""
        app = self.appearance
        rz = pixel_rays(cal)[..., 2:3]
        hor, zen = np.array(app.sky_horizon), np.array(app.sky_zenith)
        t = np.clip(rz / 0.6, 0.0, 1.0) ** 0.6
        sky = hor + (zen - hor) * t
        dist = cal.z / np.maximum(-rz, 1e-6)
        fog = 1.0 - np.exp(-dist / 250.0)
        ground = np.array(app.flat(app.outside_ground), dtype=float) * (1.0 - fog) + hor * fog
        img = np.where(rz > 0.0, sky * app.exposure, ground)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    # --- per frame ----------------------------------------------------------------------------------
    def render(self, pose_rear_axle: Pose2) -> dict[str, np.ndarray]:
        """All views at this rear-axle pose (world frame): name -> (H, W, 3) uint8 BGR."""
        c, s = math.cos(pose_rear_axle.yaw), math.sin(pose_rear_axle.yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ego = np.array([pose_rear_axle.x, pose_rear_axle.y, 0.0])
        return {cam.cal.name: self._render_camera(cam, rz @ cam.rot, ego + rz @ cam.pos) for cam in self._cams}

    def _render_camera(self, cam: _Camera, r_wc: np.ndarray, t_wc: np.ndarray) -> np.ndarray:
        m, cal, near = self.mesh, cam.cal, self.config.near
        q = self._q                                            # (3, 4F) world corners
        # Frustum culling in the world frame: planes moved by the camera pose instead of moving every
        # vertex; a face is culled when all its corners lie outside one plane.
        nw = cam.cull_n.T @ r_wc.T                             # (6, 3)
        dw = cam.cull_d - nw @ t_wc
        out = ((nw @ q) < -dw[:, None]).reshape(6, 4, -1)
        culled = (out[:, 0] & out[:, 1] & out[:, 2] & out[:, 3]).any(axis=0)
        # Backface: the normal must point towards the camera (walls carry one face per side).
        nrm, cen = m.normal, m.centroid
        facing = (nrm[0] * (cen[0] - t_wc[0]) + nrm[1] * (cen[1] - t_wc[1])
                  + nrm[2] * (cen[2] - t_wc[2])) < 0.0
        vis = ~culled & facing
        flat = np.flatnonzero(vis & ~m.solid)                  # build order = ground layer order
        solid = np.flatnonzero(vis & m.solid)
        if len(solid):
            obj = m.obj[solid]
            d = np.hypot(m.obj_center[obj, 0] - t_wc[0], m.obj_center[obj, 1] - t_wc[1])
            above = t_wc[2] > m.obj_split[obj]
            # Camera above the belt line: body, then parts on its sides, then cabin on top. Below it the
            # body's sides hide the cabin's lower edge, so the cabin goes first.
            rank = np.where(above, m.tier[solid], (m.tier[solid] + 1) % 3)
            solid = solid[np.lexsort((rank, -d))]
        order = np.concatenate([flat, solid])
        k = len(order)
        img = cam.background.copy()
        if k == 0:
            return img

        # Camera frame for the visible faces only: (3, 4, k).
        rt = r_wc.T
        pc = (rt @ m.quads[:, :, order].reshape(3, -1) - (rt @ t_wc)[:, None]).reshape(3, 4, k)
        x, y, z = pc[0], pc[1], pc[2]
        gx, gw, gy, gh = cam.guard
        bad = (z < near) | (np.abs(x - gx * z) > gw * z) | (np.abs(y - gy * z) > gh * z)
        needs_clip = (bad[0] | bad[1] | bad[2] | bad[3]).tolist()
        # Fixed-point pixels; only faces without `needs_clip` use them, the clamp merely keeps the unused
        # values of corners behind the camera inside int32.
        inv = 1.0 / np.maximum(z, near)
        uv = np.empty((k, 4, 2), dtype=np.int32)               # per face a contiguous (4, 2) for cv2
        uv[:, :, 0] = np.floor(np.clip(x * inv * cam.fscale[0] + cam.cscale[0], -1e9, 1e9)).T
        uv[:, :, 1] = np.floor(np.clip(y * inv * cam.fscale[1] + cam.cscale[1], -1e9, 1e9)).T

        fill, line, colors = cv2.fillConvexPoly, self._line, self._colors
        for i, (f, clip) in enumerate(zip(order.tolist(), needs_clip)):
            if clip:
                pts = self._clip_project(pc[:, :, i].T, cam)
                if pts is None:
                    continue
                fill(img, pts, colors[f], line, _SHIFT)
            else:
                fill(img, uv[i], colors[f], line, _SHIFT)
        return img

    def _clip_project(self, poly_cam: np.ndarray, cam: _Camera) -> np.ndarray | None:
        poly = clip_polygon(poly_cam.tolist(), cam.clip_planes)
        if len(poly) < 3:
            return None
        cal = cam.cal
        p = np.asarray(poly)
        uv = np.empty((len(p), 2), dtype=np.int32)
        uv[:, 0] = np.rint((cal.fx * _SCALE) * p[:, 0] / p[:, 2] + cal.cx * _SCALE)
        uv[:, 1] = np.rint((cal.fy * _SCALE) * p[:, 1] / p[:, 2] + cal.cy * _SCALE)
        return uv


def clip_polygon(poly: list, planes: list) -> list:
    """Sutherland-Hodgman: clip a planar polygon (list of [x, y, z]) to the half-spaces
    a x + b y + c z + d >= 0. Pure Python: the polygons are small (4-9 vertices) and few per frame,
    where numpy's per-call overhead would cost more than the arithmetic."""
    for a, b, c, d in planes:
        dist = [a * p[0] + b * p[1] + c * p[2] + d for p in poly]
        if min(dist) >= 0.0:
            continue
        if max(dist) < 0.0:
            return []
        out = []
        n = len(poly)
        for i in range(n):
            p, q = poly[i], poly[(i + 1) % n]
            dp, dq = dist[i], dist[(i + 1) % n]
            if dp >= 0.0:
                out.append(p)
            if (dp >= 0.0) != (dq >= 0.0):
                t = dp / (dp - dq)
                out.append([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), p[2] + t * (q[2] - p[2])])
        poly = out
        if len(poly) < 3:
            return []
    return poly


def mosaic(images: dict[str, np.ndarray], order=("front", "rear", "left", "right"), scale: int = 1,
           labels: bool = True) -> np.ndarray:
    """2x2 grid of the views (front | rear over left | right), optionally upscaled, with names."""
    tiles = []
    for name in order:
        im = images[name]
        if scale != 1:
            im = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        im = im.copy()
        if labels:
            cv2.putText(im, name, (4, 14 * max(1, scale // 2) + 2), cv2.FONT_HERSHEY_SIMPLEX,
                        0.4 * max(1, scale // 2), (0, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    sep = np.full((tiles[0].shape[0], 2, 3), 255, np.uint8)
    rows = [np.hstack([tiles[0], sep, tiles[1]]), np.hstack([tiles[2], sep, tiles[3]])]
    hsep = np.full((2, rows[0].shape[1], 3), 255, np.uint8)
    return np.vstack([rows[0], hsep, rows[1]])
