"""Episodes: from a scene and a seed, which slots are occupied (and by what car), the target slot, and the
start pose in a distance class. One numpy Generator per episode, made from its seed: a seed reproduces
the episode exactly. Sub-systems (sensor noise, appearance) draw from `episode.rng(name)`, an independent
stream per name, so adding a stream never changes the others."""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import Polygon

from parkpilot.errors import ConfigError
from parkpilot.geometry import Pose2, footprint, wrap_angle
from parkpilot.roadgraph import Location
from parkpilot.scene import Scene
from parkpilot.types import Slot, VehicleParams

DISTANCE_CLASSES = ("short", "long")

# Car paint colours (BGR), jittered per car.
_PALETTE = [(40, 40, 40), (200, 200, 200), (235, 235, 235), (60, 60, 160), (150, 90, 40),
            (70, 120, 70), (120, 120, 120), (30, 30, 110), (160, 150, 130), (40, 80, 160)]


@dataclass(frozen=True)
class EpisodeConfig:
    occupancy: float = 0.6               # fraction of the non-target slots holding a parked car
    distance_class: str = "short"        # "short" | "long"
    short_min_m: float = 6.0
    short_max_m: float = 20.0            # reference: short range <= 20 m of driving
    long_min_m: float = 50.0             # reference: long range 50-300 m
    long_max_m: float = 300.0
    lateral_sigma_m: float = 0.2         # start offset from the lane centre
    yaw_sigma_deg: float = 3.0
    start_margin_m: float = 0.3          # clearance of the start footprint from everything
    target_slot: int | None = None       # force a target (tests, reproductions)
    # Slot kinds (scene.SLOT_KINDS) a target may have; None: any slot. A filter changes which slots
    # the seed draws from, so it is part of what a seed reproduces.
    target_kinds: tuple[str, ...] | None = None

    def __post_init__(self):
        if self.target_kinds is not None:
            from parkpilot.scene import SLOT_KINDS
            bad = [k for k in self.target_kinds if k not in SLOT_KINDS]
            if bad or not self.target_kinds:
                raise ConfigError(f"expected one or more of {', '.join(SLOT_KINDS)}, got "
                                  f"{bad[0] if bad else 'none'!r}", field="target_kinds")
        if not 0.0 <= self.occupancy <= 1.0:
            raise ConfigError(f"must be in [0, 1], got {self.occupancy}", field="occupancy")
        if self.distance_class not in DISTANCE_CLASSES:
            raise ConfigError(f"expected one of {DISTANCE_CLASSES}, got {self.distance_class!r}",
                              field="distance_class")


@dataclass(frozen=True)
class ParkedCar:
    slot_id: int
    x: float                             # geometric centre
    y: float
    yaw: float
    length: float
    width: float
    height: float
    color: tuple[int, int, int]          # BGR

    def corners(self) -> np.ndarray:
        from parkpilot.geometry import rect_corners
        return rect_corners(self.x, self.y, self.yaw, self.length, self.width)


@dataclass(frozen=True)
class Episode:
    seed: int
    scene_name: str
    scene_sha256: str
    target: Slot
    parked: tuple[ParkedCar, ...]
    start: Pose2                         # rear-axle pose
    distance_class: str
    route_distance_m: float
    config: EpisodeConfig = field(default_factory=EpisodeConfig)

    @property
    def occupied(self) -> tuple[int, ...]:
        return tuple(c.slot_id for c in self.parked)

    def rng(self, stream: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, zlib.crc32(stream.encode())])

    def to_dict(self) -> dict:
        return {"seed": self.seed, "scene": self.scene_name, "scene_sha256": self.scene_sha256,
                "target_slot": self.target.id, "target_label": f"{self.target.row}{self.target.index}",
                "occupied": list(self.occupied), "start": [self.start.x, self.start.y, self.start.yaw],
                "distance_class": self.distance_class, "route_distance_m": self.route_distance_m}


def sample_episode(scene: Scene, seed: int, config: EpisodeConfig = EpisodeConfig(),
                   vehicle: VehicleParams = VehicleParams()) -> Episode:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"a seed is a non-negative integer, got {seed!r}", field="seed")
    rng = np.random.default_rng(seed)
    n = len(scene.slots)
    if config.target_slot is not None:
        if not 0 <= config.target_slot < n:
            raise ConfigError(f"slot {config.target_slot} does not exist (scene has {n})", field="target_slot")
        target = scene.slots[config.target_slot]
        rng.integers(n)                          # keep the stream aligned with the unforced case
    elif config.target_kinds is not None:
        eligible = [s for s in scene.slots if scene.info(s).kind in config.target_kinds]
        if not eligible:
            have = sorted({scene.info(s).kind for s in scene.slots})
            raise ConfigError(f"scene {scene.name!r} has no slot of kind {', '.join(config.target_kinds)} "
                              f"(it has {', '.join(have)})", field="target_kinds")
        target = eligible[int(rng.integers(len(eligible)))]
    else:
        target = scene.slots[int(rng.integers(n))]
    others = [s.id for s in scene.slots if s.id != target.id]
    k = int(round(config.occupancy * len(others)))
    occupied = sorted(int(i) for i in rng.choice(others, size=k, replace=False)) if k else []
    parked = tuple(_parked_car(scene.slots[i], rng) for i in occupied)
    start, dist = _sample_start(scene, target, parked, rng, config, vehicle)
    return Episode(seed, scene.name, scene.sha256, target, parked, start, config.distance_class, dist, config)


def _parked_car(slot: Slot, rng: np.random.Generator) -> ParkedCar:
    length = float(rng.uniform(4.2, max(min(5.0, slot.length - 0.2), 4.25)))
    width = float(rng.uniform(1.7, max(min(1.95, slot.width - 0.35), 1.72)))
    height = float(rng.uniform(1.4, 1.9))
    flip = math.pi if rng.random() < 0.5 else 0.0
    yaw = wrap_angle(slot.yaw + flip + math.radians(float(rng.normal(0.0, 1.0))))
    lat = float(np.clip(rng.normal(0.0, 0.06), -0.12, 0.12))
    lon = float(np.clip(rng.normal(0.0, 0.08), -0.1, 0.1))
    c, s = math.cos(slot.yaw), math.sin(slot.yaw)
    x = slot.x + lon * c - lat * s
    y = slot.y + lon * s + lat * c
    base = _PALETTE[int(rng.integers(len(_PALETTE)))]
    jitter = rng.integers(-15, 16, size=3)
    color = tuple(int(np.clip(b + j, 0, 255)) for b, j in zip(base, jitter))
    return ParkedCar(slot.id, x, y, yaw, length, width, height, color)


def route_distance(scene: Scene, loc: Location, target: Slot) -> tuple[float, float]:
    """Driving distance from a graph location to the target slot, and the heading that starts that route."""
    g = scene.graph
    access = g.slot_access(target)
    tail = math.hypot(target.x - access.x, target.y - access.y)
    if g.one_way:
        return _route_distance_one_way(scene, loc, access, target, tail)
    if {loc.u, loc.v} == {access.u, access.v}:
        s_a = access.s if (loc.u, loc.v) == (access.u, access.v) else g.g.edges[loc.u, loc.v]["length"] - access.s
        return abs(s_a - loc.s) + tail, loc.yaw if s_a >= loc.s else wrap_angle(loc.yaw + math.pi)
    field_ = _distance_field(scene, target)
    length = g.g.edges[loc.u, loc.v]["length"]
    via_u = loc.s + field_.get(loc.u, math.inf)
    via_v = (length - loc.s) + field_.get(loc.v, math.inf)
    return _facing(g, loc, via_u, via_v, tail)


def _facing(g, loc: Location, via_u: float, via_v: float, tail: float) -> tuple[float, float]:
    """The shorter way on and the heading that faces it. At a dead end the way on is back along this
    edge: a start there (s = length at a dead-end v) ties, and must face away from the dead end, along
    the route that exists (a car can't U-turn)."""
    if g.g.degree(loc.v) == 1:
        via_v = math.inf
    if g.g.degree(loc.u) == 1:
        via_u = math.inf
    if via_v <= via_u:
        return via_v + tail, loc.yaw
    return via_u + tail, wrap_angle(loc.yaw + math.pi)


def _route_distance_one_way(scene: Scene, loc: Location, access: Location, target: Slot, tail: float
                            ) -> tuple[float, float]:
    """route_distance on a graph with one-way edges: a start faces a way it may drive, and the distance is
    the directed one (the long way round where the short way is against a one-way)."""
    g = scene.graph
    length = g.g.edges[loc.u, loc.v]["length"]
    fwd_ok, back_ok = g.allowed(loc.u, loc.v), g.allowed(loc.v, loc.u)
    if {loc.u, loc.v} == {access.u, access.v}:
        s_a = access.s if (loc.u, loc.v) == (access.u, access.v) else length - access.s
        if s_a >= loc.s and fwd_ok:
            return s_a - loc.s + tail, loc.yaw
        if s_a < loc.s and back_ok:
            return loc.s - s_a + tail, wrap_angle(loc.yaw + math.pi)
    key = (scene.sha256, target.id, "to")
    if key not in _FIELDS:
        _FIELDS[key] = g.distance_to(access)
    field_ = _FIELDS[key]
    via_v = (length - loc.s) + field_.get(loc.v, math.inf) if fwd_ok else math.inf
    via_u = loc.s + field_.get(loc.u, math.inf) if back_ok else math.inf
    return _facing(g, loc, via_u, via_v, tail)


_FIELDS: dict[tuple, dict[int, float]] = {}


def _distance_field(scene: Scene, target: Slot) -> dict[int, float]:
    key = (scene.sha256, target.id)
    if key not in _FIELDS:
        _FIELDS[key] = scene.graph.distance_field(scene.graph.slot_access(target))
    return _FIELDS[key]


def _sample_start(scene: Scene, target: Slot, parked, rng, config: EpisodeConfig, vehicle: VehicleParams):
    if config.distance_class == "short":
        lo, hi, kinds = config.short_min_m, config.short_max_m, ("aisle",)
    else:
        lo, hi, kinds = config.long_min_m, config.long_max_m, ("road", "aisle")
    candidates = []
    for loc in _samples(scene):
        if loc.kind not in kinds:
            continue
        d, yaw = route_distance(scene, loc, target)
        if lo <= d <= hi:
            candidates.append((loc, d, yaw))
    if not candidates:
        raise ConfigError(f"scene {scene.name!r} has no start {lo:.0f}-{hi:.0f} m of driving from slot "
                          f"{target.row}{target.index}", field="distance_class")
    blockers = [Polygon(c.corners()) for c in parked] + [Polygon(p.corners()) for p in scene.pillars]
    blockers += [Polygon(i.polygon) for i in scene.islands]
    blocked = shapely.union_all(blockers) if blockers else None
    free = scene.drivable.buffer(-config.start_margin_m)
    target_poly = Polygon(target.corners())
    for _ in range(200):
        loc, d, yaw = candidates[int(rng.integers(len(candidates)))]
        width = scene.graph.g.edges[loc.u, loc.v]["width"]
        lat_lim = max(0.5 * width - 0.5 * vehicle.width - 0.4, 0.0)
        lat = float(np.clip(rng.normal(0.0, config.lateral_sigma_m), -lat_lim, lat_lim))
        dyaw = math.radians(float(rng.normal(0.0, config.yaw_sigma_deg)))
        pose = Pose2(loc.x - lat * math.sin(yaw), loc.y + lat * math.cos(yaw), wrap_angle(yaw + dyaw))
        body = Polygon(footprint(pose, vehicle.length, vehicle.width, vehicle.rear_overhang))
        if not free.contains(body) or body.intersects(target_poly):
            continue
        if blocked is not None and body.buffer(config.start_margin_m).intersects(blocked):
            continue
        return pose, round(d, 3)
    raise ConfigError(f"no collision-free start found for slot {target.row}{target.index} in scene "
                      f"{scene.name!r}", field="distance_class")


_SAMPLES: dict[str, list[Location]] = {}


def _samples(scene: Scene) -> list[Location]:
    if scene.sha256 not in _SAMPLES:
        _SAMPLES[scene.sha256] = scene.graph.samples(1.0)
    return _SAMPLES[scene.sha256]
