"""Surround-view camera renderer: flat-shaded polygons drawn with OpenCV, painter's algorithm, no depth
buffer. Fast enough (a few ms for all four 160x120 views on one core, see benchmarks/camera_speed.py) to
run at the cameras' 10 Hz inside headless data generation, and exact enough that what it draws lands where
`project_points` says.

Per frame, for all cameras together: move each camera's frustum planes (near, far, image sides) into
the world and cull whole faces whose corners all lie outside one of them, plus backfaces, in a few
whole-array operations; move only the surviving faces into each camera's frame; clip the few that reach
behind the camera or far past the image (a guard band) in 3D, so no point behind the camera is ever
projected and fixed-point pixel coordinates stay small. Then per camera paint the ground layer in order,
then solids far to near. Most of a frame's time is the cv2 calls themselves (about 1 us each plus the
anti-aliased edges), so the Python around them is kept to a bare loop over prepared lists. The world's
geometry and each camera's sky/horizon background are built once per episode.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from functools import lru_cache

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
    proj: tuple                          # fx, fy, cx, cy in fixed point as floats, for clipped faces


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
        # cv2 parses a float colour a little faster than an int one; the painted value is the same.
        self._colors = [tuple(float(v) for v in col) for col in m.colors]
        self._cams = [self._make_camera(cal) for cal in self.rig]
        self._q = m.quads.reshape(3, -1)
        self._side = np.empty((6 * len(self._cams), self._q.shape[1]))   # per frame: corners vs cull planes
        # Per camera: guard band (a, b, c, e), fx, fy, cx, cy in fixed point; (8, cameras).
        self._cam_consts = np.array([(*cam.guard, *cam.fscale, *cam.cscale) for cam in self._cams]).T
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
                       np.array([cal.cx, cal.cy]) * _SCALE + 0.5,
                       (cal.fx * _SCALE, cal.fy * _SCALE, cal.cx * _SCALE, cal.cy * _SCALE))

    def _background(self, cal: CameraCalibration) -> np.ndarray:
        """Sky gradient above the horizon, hazy verge below. The car stays level, so this depends only on
        the camera's mounting and can be computed once."""
        app = self.appearance
        sky_mask, t, fog = _background_terms(cal)
        hor, zen = np.array(app.sky_horizon), np.array(app.sky_zenith)
        sky = hor + (zen - hor) * t
        ground = np.array(app.flat(app.outside_ground), dtype=float) * (1.0 - fog) + hor * fog
        img = np.where(sky_mask, sky * app.exposure, ground)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    # --- per frame ----------------------------------------------------------------------------------
    def render(self, pose_rear_axle: Pose2) -> dict[str, np.ndarray]:
        """All views at this rear-axle pose (world frame): name -> (H, W, 3) uint8 BGR.

        The per-face array work runs once for all cameras (one set of numpy calls over every camera's
        faces: the arrays are small, so call overhead, not arithmetic, is what costs); only the painter's
        sort and the cv2 calls are per camera."""
        cams, m, near = self._cams, self.mesh, self.config.near
        n_cam, F = len(cams), m.n_faces
        if not cams:
            return {}
        c, s = math.cos(pose_rear_axle.yaw), math.sin(pose_rear_axle.yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ego = np.array([pose_rear_axle.x, pose_rear_axle.y, 0.0])
        r_wc = [rz @ cam.rot for cam in cams]
        t_wc = [ego + rz @ cam.pos for cam in cams]
        # Frustum culling in the world frame: planes moved by the camera pose instead of moving every
        # vertex; a face is culled when all its corners lie outside one plane.
        side = self._side
        dw = np.empty(6 * n_cam)
        for i, cam in enumerate(cams):
            nw = cam.cull_n.T @ r_wc[i].T                      # (6, 3)
            dw[6 * i:6 * i + 6] = cam.cull_d - nw @ t_wc[i]
            np.matmul(nw, self._q, out=side[6 * i:6 * i + 6])
        out = (side < -dw[:, None]).reshape(n_cam, 6, 4, F)
        culled = (out[:, :, 0] & out[:, :, 1] & out[:, :, 2] & out[:, :, 3]).any(axis=1)
        # Backface: the normal must point towards the camera (walls carry one face per side).
        t = np.array(t_wc).T[:, :, None]                       # (3, cameras, 1)
        nrm, cen = m.normal[:, None, :], m.centroid[:, None, :]
        facing = (nrm[0] * (cen[0] - t[0]) + nrm[1] * (cen[1] - t[1]) + nrm[2] * (cen[2] - t[2])) < 0.0
        vis = ~culled & facing
        flat_vis, solid_vis = vis & ~m.solid, vis & m.solid

        orders, pcs = [], []
        for i in range(n_cam):
            flat = np.flatnonzero(flat_vis[i])                 # build order = ground layer order
            solid = np.flatnonzero(solid_vis[i])
            if len(solid):
                obj = m.obj[solid]
                tx, ty, tz = t_wc[i]
                d = np.hypot(m.obj_center[obj, 0] - tx, m.obj_center[obj, 1] - ty)
                above = tz > m.obj_split[obj]
                # Camera above the belt line: body, then parts on its sides, then cabin on top. Below it
                # the body's sides hide the cabin's lower edge, so the cabin goes first.
                rank = np.where(above, m.tier[solid], (m.tier[solid] + 1) % 3)
                solid = solid[np.lexsort((rank, -d))]
            order = np.concatenate([flat, solid])
            # Camera frame for the visible faces only: (3, 4, k).
            rt = r_wc[i].T
            pcs.append((rt @ m.quads[:, :, order].reshape(3, -1) - (rt @ t_wc[i])[:, None]).reshape(3, 4, -1))
            orders.append(order)
        counts = [len(o) for o in orders]
        pc = np.concatenate(pcs, axis=2)                       # (3, 4, all cameras' faces)
        # Per-face copies of each camera's constants, so that one set of operations serves all cameras.
        gx, gw, gy, gh, fsx, fsy, csx, csy = np.repeat(self._cam_consts, counts, axis=1)
        x, y, z = pc[0], pc[1], pc[2]
        bad = (z < near) | (np.abs(x - gx * z) > gw * z) | (np.abs(y - gy * z) > gh * z)
        # Fixed-point pixels; faces that need clipping get theirs below, the clamp merely keeps the unused
        # values of corners behind the camera inside int32.
        inv = 1.0 / np.maximum(z, near)
        uv = np.empty((pc.shape[2], 4, 2), dtype=np.int32)     # per face a contiguous (4, 2) for cv2
        uv[:, :, 0] = np.floor(np.clip(x * inv * fsx + csx, -1e9, 1e9)).T
        uv[:, :, 1] = np.floor(np.clip(y * inv * fsy + csy, -1e9, 1e9)).T
        # (points, colour) per face in paint order; list items rather than array views are what cv2 takes
        # fastest, and the loop below is the per-face cost.
        pts = list(uv)
        cols = list(map(self._colors.__getitem__, np.concatenate(orders).tolist()))
        starts = np.cumsum([0] + counts).tolist()
        dropped = False
        for j in np.flatnonzero(bad[0] | bad[1] | bad[2] | bad[3]).tolist():
            cam = cams[bisect.bisect_right(starts, j) - 1]
            pts[j] = self._clip_project(pc[:, :, j].T.tolist(), cam)
            dropped |= pts[j] is None

        fill, line = cv2.fillConvexPoly, self._line
        views = {}
        for i, cam in enumerate(cams):
            img = cam.background.copy()
            calls = zip(pts[starts[i]:starts[i + 1]], cols[starts[i]:starts[i + 1]])
            if dropped:
                calls = [(p, col) for p, col in calls if p is not None]
            for p, col in calls:
                fill(img, p, col, line, _SHIFT)
            views[cam.cal.name] = img
        return views

    def _clip_project(self, poly_cam: list, cam: _Camera) -> np.ndarray | None:
        poly = clip_polygon(poly_cam, cam.clip_planes)
        if len(poly) < 3:
            return None
        # Plain floats: a handful of vertices, where numpy's per-call overhead would dominate; round()
        # rounds half to even like np.rint.
        fx, fy, cx, cy = cam.proj
        return np.array([(round(fx * p[0] / p[2] + cx), round(fy * p[1] / p[2] + cy)) for p in poly],
                        dtype=np.int32)


@lru_cache(maxsize=16)
def _background_terms(cal: CameraCalibration) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a camera's background takes from its mounting alone, (H, W, 1) each: the sky mask, the
    height in the sky gradient and the fog over the verge. Kept per calibration: only the colours change
    between episodes. (Read-only: the cache hands out the same arrays.)"""
    rz = pixel_rays(cal)[..., 2:3]
    t = np.clip(rz / 0.6, 0.0, 1.0) ** 0.6
    dist = cal.z / np.maximum(-rz, 1e-6)
    fog = 1.0 - np.exp(-dist / 250.0)
    terms = (rz > 0.0, t, fog)
    for a in terms:
        a.flags.writeable = False
    return terms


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
