"""SE(2) poses, angle wrapping, frame transforms and vehicle footprints.

World frame: x east, y north, yaw counter-clockwise from x. Ego frame: origin at the rear-axle centre,
x forward, y left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def wrap_angles(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % TWO_PI - np.pi


def angle_diff(a: float, b: float) -> float:
    """Smallest signed difference a - b, in [-pi, pi)."""
    return wrap_angle(a - b)


@dataclass(frozen=True, slots=True)
class Pose2:
    """A rigid transform in the plane (or a pose: the transform from body to world)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def compose(self, other: "Pose2") -> "Pose2":
        """self * other: `other` expressed in self's frame, returned in self's parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                     wrap_angle(self.yaw + other.yaw))

    def inverse(self) -> "Pose2":
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.yaw))

    def relative_to(self, frame: "Pose2") -> "Pose2":
        """This pose expressed in `frame` (frame^-1 * self)."""
        return frame.inverse().compose(self)

    def transform_points(self, pts: np.ndarray) -> np.ndarray:
        """Map (N, 2) points from this pose's frame into the parent frame."""
        pts = np.asarray(pts, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s], [s, c]])
        return pts @ rot.T + np.array([self.x, self.y])

    def inverse_transform_points(self, pts: np.ndarray) -> np.ndarray:
        """Map (N, 2) points from the parent frame into this pose's frame."""
        pts = np.asarray(pts, dtype=float) - np.array([self.x, self.y])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, s], [-s, c]])
        return pts @ rot.T

    def distance_to(self, other: "Pose2") -> float:
        return math.hypot(self.x - other.x, self.y - other.y)

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])

    @property
    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


def rect_corners(cx: float, cy: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle centred at (cx, cy), counter-clockwise, starting front-left."""
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return Pose2(cx, cy, yaw).transform_points(local)


def vehicle_center(rear_axle: Pose2, center_offset: float) -> Pose2:
    """Geometric centre of a car whose rear-axle pose is given; the centre lies `center_offset` ahead."""
    return rear_axle.compose(Pose2(center_offset, 0.0, 0.0))


def footprint(rear_axle: Pose2, length: float, width: float, rear_overhang: float,
              margin: float = 0.0) -> np.ndarray:
    """Corners (4, 2) of the car body, grown by `margin` on every side."""
    offset = 0.5 * length - rear_overhang
    c = vehicle_center(rear_axle, offset)
    return rect_corners(c.x, c.y, c.yaw, length + 2 * margin, width + 2 * margin)


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons given as (N, 2) corner arrays.

    Hand-written rather than shapely because the planner calls it on thousands of candidate poses and
    a 4x4 SAT in numpy is ~10x cheaper than building shapely geometries each time.
    """
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa = a @ normals.T
        pb = b @ normals.T
        if np.any(pa.max(axis=0) < pb.min(axis=0)) or np.any(pb.max(axis=0) < pa.min(axis=0)):
            return False
    return True


def point_in_polygon(pt: tuple[float, float], poly: np.ndarray) -> bool:
    """Even-odd rule point-in-polygon (boundary counts as inside within floating error)."""
    x, y = pt
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if xc >= x:
                inside = not inside
    return inside
