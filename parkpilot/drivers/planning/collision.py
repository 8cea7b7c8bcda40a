"""Collision checking of the car's footprint along a path against everything static in an episode:
parked cars, walls (lot boundary less the entrances), curbs (road edges), pillars and islands.

Footprints for all poses of a path are built at once (numpy corners -> vectorised shapely polygons) and
queried against an STRtree of the obstacles, so checking a 20 m manoeuvre at 0.1 m steps costs well
under a millisecond per metre.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from parkpilot.episode import Episode, ParkedCar
from parkpilot.scene import Scene
from parkpilot.types import VehicleParams

WALL_HALF_THICKNESS = 0.1    # the simulator's wall segments have this radius
CURB_HALF_THICKNESS = 0.05


@dataclass(frozen=True)
class Hit:
    index: int               # pose index along the path
    kind: str                # parked_car | wall | curb | pillar | island
    name: str


def footprint_corners(poses: np.ndarray, params: VehicleParams, margin: float) -> np.ndarray:
    """(N, 4, 2) corners of the body (grown by `margin`) for (N, 3) rear-axle poses."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    front = params.length - params.rear_overhang + margin
    rear = -params.rear_overhang - margin
    hw = 0.5 * params.width + margin
    local = np.array([[front, hw], [rear, hw], [rear, -hw], [front, -hw]])     # (4, 2)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x = poses[:, None, 0] + c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
    y = poses[:, None, 1] + s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
    return np.stack([x, y], axis=-1)


class CollisionChecker:
    """Static obstacles of one episode. `extra` adds polygons (N, 2) e.g. for tests or blocked areas."""

    def __init__(self, scene: Scene, parked: tuple[ParkedCar, ...] | list[ParkedCar], params: VehicleParams,
                 extra: list[np.ndarray] = ()):
        self.params = params
        geoms, labels = [], []
        for car in parked:
            slot = scene.slots[car.slot_id]
            geoms.append(Polygon(car.corners()))
            labels.append(("parked_car", f"car in slot {slot.row}{slot.index}"))
        # Walls and curbs one segment at a time: a whole ring's bounding box would cover every pose.
        for kind, lines, half in (("wall", scene.wall_lines(), WALL_HALF_THICKNESS),
                                  ("curb", scene.curb_lines(), CURB_HALF_THICKNESS)):
            for line in lines:
                for a, b in zip(line[:-1], line[1:]):
                    if np.hypot(*(b - a)) < 1e-9:
                        continue
                    geoms.append(LineString([a, b]).buffer(half, cap_style="square"))
                    labels.append((kind, kind))
        for p in scene.pillars:
            geoms.append(Polygon(p.corners()))
            labels.append(("pillar", f"pillar {p.name}"))
        for isl in scene.islands:
            geoms.append(Polygon(isl.polygon))
            labels.append(("island", f"island {isl.name}"))
        for i, poly in enumerate(extra):
            geoms.append(Polygon(np.asarray(poly, dtype=float)))
            labels.append(("extra", f"extra {i}"))
        self.geoms = geoms
        self.labels = labels
        self.tree = shapely.STRtree(geoms)

    @staticmethod
    def for_episode(scene: Scene, episode: Episode, params: VehicleParams, extra=()) -> "CollisionChecker":
        return CollisionChecker(scene, episode.parked, params, extra)

    def colliding(self, poses: np.ndarray, margin: float) -> np.ndarray:
        """(N,) bool: footprint at pose i (grown by margin) touches an obstacle."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        out = np.zeros(len(poses), dtype=bool)
        if not len(poses) or not self.geoms:
            return out
        polys = shapely.polygons(footprint_corners(poses, self.params, margin))
        idx, _ = self.tree.query(polys, predicate="intersects")
        out[idx] = True
        return out

    def free(self, poses: np.ndarray, margin: float) -> bool:
        """True if no footprint along the poses touches anything."""
        return not self.first_hit(poses, margin)

    def first_hit(self, poses: np.ndarray, margin: float) -> Hit | None:
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        if not len(poses) or not self.geoms:
            return None
        polys = shapely.polygons(footprint_corners(poses, self.params, margin))
        idx, obs = self.tree.query(polys, predicate="intersects")
        if not len(idx):
            return None
        k = int(np.argmin(idx))
        kind, name = self.labels[int(obs[k])]
        return Hit(int(idx[k]), kind, name)

    def clearance(self, poses: np.ndarray, max_dist: float = 2.0) -> np.ndarray:
        """(N,) distance from the (unmargined) footprint to the nearest obstacle, capped at max_dist."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        polys = shapely.polygons(footprint_corners(poses, self.params, 0.0))
        out = np.full(len(poses), max_dist)
        idx, obs = self.tree.query(polys, predicate="dwithin", distance=max_dist)
        if len(idx):
            d = shapely.distance(polys[idx], np.asarray(self.geoms, dtype=object)[obs])
            np.minimum.at(out, idx, d)
        return out


def densify_poses(poses: np.ndarray, max_step: float) -> np.ndarray:
    """Insert poses so consecutive ones are at most `max_step` apart (interpolating heading)."""
    poses = np.asarray(poses, dtype=float)
    if len(poses) < 2:
        return poses
    d = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    n = np.maximum(np.ceil(d / max_step).astype(int), 1)
    if np.all(n == 1):
        return poses
    out = [poses[:1]]
    for i in range(len(poses) - 1):
        t = np.arange(1, n[i] + 1)[:, None] / n[i]
        a, b = poses[i], poses[i + 1]
        dyaw = math.remainder(b[2] - a[2], 2 * math.pi)
        seg = np.column_stack([a[0] + t[:, 0] * (b[0] - a[0]), a[1] + t[:, 0] * (b[1] - a[1]),
                               a[2] + t[:, 0] * dyaw])
        out.append(seg)
    return np.vstack(out)
