"""Parking aids for the drive app, as a parking-assist display has them (pure numpy, no pygame):

- `predict_guides`: the path the car drives with the steering wheel where it is now and the gear it is
  in, a few metres ahead in D or behind in R, from the kinematic bicycle model (the supervisor's
  `arc_poses`): both rear and front wheel tracks, the body's edges, distance marks and the swept footprint.
- `distance_bands`: one arc per ultrasonic sensor at its echo's range, coloured by distance.
- `project_guides`: the same guide lines on the ground, projected into a camera image (the rear view
  in R) with the calibration maths of `camera_geometry`.
- `route_to_target`: the driving route along the lot's road graph to the target slot, for long starts.

Everything here uses what the car itself knows (the steering angle, the gear, the ultrasonic ranges,
the camera calibration, the map and the goal slot), never the simulator's ground truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from parkpilot.safety.supervisor import arc_poses
from parkpilot.types import VehicleParams

NEAR_M, MID_M, FAR_M = 0.5, 1.0, 1.5     # distance bands: red below NEAR, amber below MID, yellow below FAR
BAND_RED = (40, 40, 255)                 # BGR (OpenCV images)
BAND_AMBER = (0, 150, 255)
BAND_YELLOW = (0, 230, 255)
BAND_GREEN = (80, 210, 80)
TRACK_REAR = (255, 220, 120)             # light blue: rear wheel tracks
TRACK_FRONT = (255, 255, 255)            # front wheel tracks
EDGE = (0, 230, 255)                     # body edges / camera guide lines
SWEPT = (0, 200, 255)


def band_colour(d: float) -> tuple[int, int, int]:
    """Colour (BGR) of a range `d` m: red < 0.5 m, amber < 1 m, yellow < 1.5 m, green beyond."""
    if d < NEAR_M:
        return BAND_RED
    if d < MID_M:
        return BAND_AMBER
    if d < FAR_M:
        return BAND_YELLOW
    return BAND_GREEN


@dataclass
class Guides:
    """Predicted path, all in the ego frame (rear-axle origin, x forward, y left), metres."""

    direction: int                        # +1 forward (D), -1 reverse (R)
    wheel_angle: float                    # road-wheel angle used, rad
    axle: np.ndarray                      # (K, 3) rear-axle poses x, y, yaw
    rear_tracks: tuple[np.ndarray, np.ndarray]    # left, right rear wheel (K, 2)
    front_tracks: tuple[np.ndarray, np.ndarray]   # left, right front wheel (K, 2)
    edges: tuple[np.ndarray, np.ndarray]  # left, right body edge at the leading bumper (K, 2)
    marks: list[tuple[float, np.ndarray]] = field(default_factory=list)   # (distance m, (2, 2) bar)
    swept: np.ndarray | None = None       # (M, 2) outline of the area the body sweeps

    def lines(self) -> list[np.ndarray]:
        return [*self.rear_tracks, *self.front_tracks, *self.edges]

    def to_world(self, pose) -> "Guides":
        f = pose.transform_points
        return Guides(self.direction, self.wheel_angle, self.axle, (f(self.rear_tracks[0]), f(self.rear_tracks[1])),
                      (f(self.front_tracks[0]), f(self.front_tracks[1])), (f(self.edges[0]), f(self.edges[1])),
                      [(d, f(b)) for d, b in self.marks], None if self.swept is None else f(self.swept))


def _offset(axle: np.ndarray, x: float, y: float) -> np.ndarray:
    """Ego-frame points at body offset (x, y) for each rear-axle pose (K, 3)."""
    c, s = np.cos(axle[:, 2]), np.sin(axle[:, 2])
    return np.stack([axle[:, 0] + c * x - s * y, axle[:, 1] + s * x + c * y], axis=1)


def predict_guides(params: VehicleParams, wheel_angle: float, direction: int, length: float = 4.0,
                   step: float = 0.1, marks: tuple[float, ...] = (1.0, 2.0, 3.0)) -> Guides:
    """The path the car drives with its road wheels held at `wheel_angle` (rad, + left) in `direction`
    (+1 D, -1 R), out to `length` m of rear-axle travel."""
    p = params
    direction = 1 if direction >= 0 else -1
    wa = float(np.clip(wheel_angle, -p.max_wheel_angle, p.max_wheel_angle))
    axle, _ = arc_poses(wa, direction, length, step, p.wheelbase)
    half_track = 0.5 * p.width - 0.15
    hw = 0.5 * p.width
    rear = (_offset(axle, 0.0, half_track), _offset(axle, 0.0, -half_track))
    front = (_offset(axle, p.wheelbase, half_track), _offset(axle, p.wheelbase, -half_track))
    lead = p.length - p.rear_overhang if direction > 0 else -p.rear_overhang   # the bumper that leads
    edges = (_offset(axle, lead, hw), _offset(axle, lead, -hw))
    bars = []
    s = np.arange(len(axle)) * step
    for d in marks:
        if d > length + 1e-9:
            continue
        k = int(np.argmin(np.abs(s - d)))
        bars.append((d, np.stack([edges[0][k], edges[1][k]])))
    return Guides(direction, wa, axle, rear, front, edges, bars, swept_outline(params, axle))


def swept_outline(params: VehicleParams, axle: np.ndarray, every: int = 4) -> np.ndarray | None:
    """Outline (M, 2) of the union of the body's footprints along the poses (every `every`-th)."""
    try:
        from shapely.geometry import Polygon
        from shapely.ops import unary_union
    except ImportError:             # pragma: no cover - shapely is a dependency
        return None
    p = params
    fx, rx, hw = p.length - p.rear_overhang, -p.rear_overhang, 0.5 * p.width
    polys = []
    idx = list(range(0, len(axle), every))
    if idx[-1] != len(axle) - 1:
        idx.append(len(axle) - 1)
    for k in idx:
        a = axle[k:k + 1]
        corners = [_offset(a, x, y)[0] for x, y in ((fx, hw), (rx, hw), (rx, -hw), (fx, -hw))]
        polys.append(Polygon(corners))
    u = unary_union(polys).buffer(0.0)
    if u.geom_type != "Polygon":
        u = u.convex_hull
    return np.asarray(u.exterior.coords)


def distance_bands(mounts, ranges, max_range: float = 2.5, half_angle: float = math.radians(15.0),
                   n: int = 7) -> list[tuple[float, np.ndarray, tuple[int, int, int]]]:
    """For each ultrasonic sensor with an echo within `max_range`: (range m, (n, 2) ego-frame arc at that
    range across the sensor's lobe, colour)."""
    out = []
    for m, r in zip(mounts, ranges):
        if not (math.isfinite(r) and r <= max_range):
            continue
        a = m.yaw + np.linspace(-half_angle, half_angle, n)
        pts = np.stack([m.x + r * np.cos(a), m.y + r * np.sin(a)], axis=1)
        out.append((float(r), pts, band_colour(r)))
    return out


def nearest(ranges) -> float:
    finite = [r for r in ranges if math.isfinite(r)]
    return min(finite) if finite else math.inf


def project_guides(cal, guides: Guides, near: float = 0.3) -> list[tuple[np.ndarray, str]]:
    """Guide lines on the ground (z = 0) projected into camera `cal`: a list of ((N, 2) pixel polyline,
    kind) with kind "edge", "rear_track", "front_track" or "mark:D" (a distance bar at D m). Points behind
    the camera or outside the image are cut off."""
    from parkpilot.camera_geometry import project_points

    def proj(pts: np.ndarray) -> list[np.ndarray]:
        p3 = np.column_stack([pts, np.zeros(len(pts))])
        uv, ok = project_points(cal, p3, near=near)
        # keep points in front of the camera; clip generously to the image so lines leave at its border
        w, h = cal.width, cal.height
        good = np.isfinite(uv).all(axis=1) & (uv[:, 0] > -w) & (uv[:, 0] < 2 * w) & (uv[:, 1] > -h) & \
            (uv[:, 1] < 2 * h)
        runs, cur = [], []
        for q, g in zip(uv, good):
            if g:
                cur.append(q)
            elif cur:
                runs.append(np.asarray(cur))
                cur = []
        if cur:
            runs.append(np.asarray(cur))
        return [r for r in runs if len(r) >= 2]

    out = []
    for kind, lines in (("edge", guides.edges), ("rear_track", guides.rear_tracks),
                        ("front_track", guides.front_tracks)):
        for line in lines:
            out += [(r, kind) for r in proj(line)]
    for d, bar in guides.marks:
        out += [(r, f"mark:{d:g}") for r in proj(np.linspace(bar[0], bar[1], 9))]
    return out


def route_to_target(scene, xy, target) -> tuple[np.ndarray, float] | None:
    """The driving route (N, 2 world points) from `xy` along the road graph to the target slot's centre,
    and its length, m. None where the car is off the graph or no route exists."""
    g = scene.graph
    try:
        here = g.locate(xy, kinds=("road", "aisle"), max_dist=3.0)
        access = g.slot_access(target)
        if here is None or access is None:
            return None
        pts, length = g.route(here, access)
    except (ValueError, KeyError):
        return None
    tail = np.array([[target.x, target.y]])
    head = np.asarray([xy], dtype=float)
    pts = np.vstack([head, pts, tail])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return pts, float(seg.sum())


def route_remaining(route: np.ndarray, xy) -> tuple[np.ndarray, float]:
    """The part of `route` still ahead of `xy` (projected onto the nearest segment) and its length."""
    pts = np.asarray(route, dtype=float)
    p = np.asarray(xy, dtype=float)
    best, best_k, best_q = math.inf, 0, pts[0]
    for k in range(len(pts) - 1):
        a, b = pts[k], pts[k + 1]
        ab = b - a
        t = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
        q = a + t * ab
        d = float(np.linalg.norm(p - q))
        if d < best:
            best, best_k, best_q = d, k, q
    rest = np.vstack([best_q, pts[best_k + 1:]])
    return rest, float(np.linalg.norm(np.diff(rest, axis=0), axis=1).sum()) if len(rest) > 1 else 0.0
