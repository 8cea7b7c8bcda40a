"""The simulated parking world: a pymunk space with the ego car, parked cars, walls, curbs, pillars and
islands. pymunk detects collisions (reported with what was hit and when); the ego's motion comes from
the kinematic bicycle in dynamics.py, so the physics engine never adds drift of its own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from parkpilot.episode import Episode
from parkpilot.geometry import rect_corners
from parkpilot.scene import Scene
from parkpilot.sim.dynamics import STANDSTILL_SPEED, VehicleDynamics, VehicleState
from parkpilot.types import Command, Gear, VehicleParams, VehicleTruth

# pymunk collision types
EGO, PARKED_CAR, WALL, CURB, PILLAR, ISLAND = 1, 2, 3, 4, 5, 6
KIND_NAMES = {PARKED_CAR: "parked_car", WALL: "wall", CURB: "curb", PILLAR: "pillar", ISLAND: "island"}
_EGO_CATEGORY = 0b1
_STATIC_ONLY = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ _EGO_CATEGORY)   # rays ignore the car


@dataclass(frozen=True)
class SimConfig:
    dt: float = 0.02                     # fixed physics step, s
    wall_radius: float = 0.1             # half-thickness of wall segments, m
    curb_radius: float = 0.05
    stop_on_collision: bool = True       # a crash stops the car where it is


@dataclass(frozen=True)
class Collision:
    t: float
    kind: str                            # parked_car | wall | curb | pillar | island
    name: str                            # e.g. "car in slot B3", "wall", "pillar P1"
    x: float                             # contact point, world frame
    y: float


@dataclass(frozen=True)
class Obstacle:
    """Static geometry for renderers and planners. `closed` polygons are solids (cars, pillars,
    islands); open polylines are thin vertical surfaces (walls, curbs)."""

    kind: str
    name: str
    points: np.ndarray                   # (N, 2)
    closed: bool
    height: float
    color: tuple[int, int, int]          # BGR


class World:
    def __init__(self, scene: Scene, episode: Episode, params: VehicleParams | None = None,
                 config: SimConfig | None = None):
        self.scene, self.episode = scene, episode
        self.params = params or VehicleParams()
        self.config = config or SimConfig()
        self.dynamics = VehicleDynamics(self.params)
        s = episode.start
        self.state = VehicleState(x=s.x, y=s.y, yaw=s.yaw, gear=Gear.P)
        self.steps = 0
        self.collisions: list[Collision] = []
        self._reported = 0                       # collisions already returned by step()
        self._labels: dict[pymunk.Shape, tuple[str, str]] = {}
        self.obstacles: list[Obstacle] = []
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        for ctype in KIND_NAMES:
            self.space.on_collision(EGO, ctype, begin=self._on_begin)
        self._build_static()
        self._build_ego()

    # --- construction -------------------------------------------------------------------------------
    def _add_static(self, shape: pymunk.Shape, ctype: int, name: str) -> None:
        shape.collision_type = ctype
        shape.filter = pymunk.ShapeFilter(categories=0b10)
        self._labels[shape] = (KIND_NAMES[ctype], name)
        self.space.add(shape)

    def _build_static(self) -> None:
        body = self.space.static_body
        scene, cfg = self.scene, self.config
        for line in scene.wall_lines():
            for a, b in zip(line[:-1], line[1:]):
                self._add_static(pymunk.Segment(body, tuple(a), tuple(b), cfg.wall_radius), WALL, "wall")
            self.obstacles.append(Obstacle("wall", "wall", line, False, scene.wall_height, (150, 150, 150)))
        for line in scene.curb_lines():
            for a, b in zip(line[:-1], line[1:]):
                self._add_static(pymunk.Segment(body, tuple(a), tuple(b), cfg.curb_radius), CURB, "curb")
            self.obstacles.append(Obstacle("curb", "curb", line, False, 0.15, (170, 170, 170)))
        for p in scene.pillars:
            corners = p.corners()
            self._add_static(pymunk.Poly(body, [tuple(c) for c in corners]), PILLAR, f"pillar {p.name}")
            self.obstacles.append(Obstacle("pillar", p.name, corners, True, p.height, (110, 110, 120)))
        for isl in scene.islands:
            ring = np.vstack([isl.polygon, isl.polygon[:1]])
            for a, b in zip(ring[:-1], ring[1:]):
                self._add_static(pymunk.Segment(body, tuple(a), tuple(b), cfg.curb_radius), ISLAND,
                                 f"island {isl.name}")
            self.obstacles.append(Obstacle("island", isl.name, isl.polygon, True, isl.height, (80, 140, 80)))
        for car in self.episode.parked:
            slot = scene.slots[car.slot_id]
            corners = car.corners()
            self._add_static(pymunk.Poly(body, [tuple(c) for c in corners]), PARKED_CAR,
                             f"car in slot {slot.row}{slot.index}")
            self.obstacles.append(Obstacle("parked_car", f"{slot.row}{slot.index}", corners, True,
                                           car.height, car.color))

    def _build_ego(self) -> None:
        p = self.params
        off = p.center_offset
        local = rect_corners(off, 0.0, 0.0, p.length, p.width)
        self.ego_body = pymunk.Body(1500.0, pymunk.moment_for_box(1500.0, (p.length, p.width)))
        self.ego_shape = pymunk.Poly(self.ego_body, [tuple(c) for c in local])
        self.ego_shape.collision_type = EGO
        self.ego_shape.filter = pymunk.ShapeFilter(categories=_EGO_CATEGORY)
        self.space.add(self.ego_body, self.ego_shape)
        self._place_ego()
        self.space.step(1e-9)   # register contacts at the start pose (a start inside something is a crash)

    def _place_ego(self) -> None:
        st = self.state
        self.ego_body.position = (st.x, st.y)
        self.ego_body.angle = st.yaw
        self.ego_body.velocity = (0.0, 0.0)
        self.ego_body.angular_velocity = 0.0

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        arbiter.process_collision = False
        other = arbiter.shapes[1] if arbiter.shapes[0] is self.ego_shape else arbiter.shapes[0]
        kind, name = self._labels.get(other, ("unknown", "unknown"))
        pts = arbiter.contact_point_set.points
        px, py = (pts[0].point_a.x, pts[0].point_a.y) if pts else (self.state.x, self.state.y)
        self.collisions.append(Collision(self.t, kind, name, px, py))

    # --- stepping -----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.steps * self.config.dt

    @property
    def collided(self) -> bool:
        return bool(self.collisions)

    def step(self, cmd: Command) -> list[Collision]:
        """One fixed physics step. Returns the collisions that began during it."""
        n_before = self._reported
        if self.collisions and self.config.stop_on_collision:
            self.state.v = 0.0
            self.state.accel = 0.0
            self.state.drive_accel = 0.0
            cmd = Command(cmd.steering_wheel_angle, 0.0, 1.0, cmd.gear)
        self.dynamics.step(self.state, cmd, self.config.dt)
        if self.collisions and self.config.stop_on_collision:
            # The car stays put after a crash; only the steering wheel still moves.
            x, y, yaw = self.ego_body.position.x, self.ego_body.position.y, self.ego_body.angle
            self.state.x, self.state.y, self.state.yaw, self.state.v = x, y, math.remainder(yaw, 2 * math.pi), 0.0
        self.steps += 1
        self._place_ego()
        self.space.step(self.config.dt)
        self._place_ego()      # undo any solver nudge: the bicycle model owns the pose
        self._reported = len(self.collisions)
        return self.collisions[n_before:]

    @property
    def stopped(self) -> bool:
        return abs(self.state.v) < STANDSTILL_SPEED

    def truth(self) -> VehicleTruth:
        st = self.state
        return VehicleTruth(self.t, st.x, st.y, st.yaw, st.v, self.dynamics.yaw_rate(st), st.accel,
                            st.wheel_angle, st.wheel_angle * self.params.steering_ratio, st.throttle,
                            st.brake, st.gear)

    # --- queries ------------------------------------------------------------------------------------
    def raycast(self, x: float, y: float, heading: float, max_range: float) -> float:
        """Distance to the first static surface along a ray (ultrasonic sensors); inf if none."""
        end = (x + max_range * math.cos(heading), y + max_range * math.sin(heading))
        hit = self.space.segment_query_first((x, y), end, 0.0, _STATIC_ONLY)
        return math.inf if hit is None else hit.alpha * max_range
