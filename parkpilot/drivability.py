"""Drivability: can a car actually use the scene? Checked with the car's footprint on every scene load.

The rule (documented in the README, "Scenes"), for a car of `VehicleParams` size grown by `MARGIN_M` on
every side:

1. Every road and aisle edge of the drivable graph (roadgraph.py; each edge is a straight piece of a
   centre-line between two vertices or junctions) can be driven along its centre-line: the footprint swept
   along the edge, heading along it, stays inside the drivable area (lot and road surfaces), crosses the
   lot wall only through an entrance gap, and touches no pillar, island or slot. Along a straight edge the
   swept footprint is exactly a corridor of the car's width (plus margins) over the edge's length, so
   that is what is tested, once per edge, instead of footprints at fixed steps.
2. Aisles and roads are not drawn over slots: an aisle or road surface may reach at most `INTO_SLOT_M`
   into a slot (its painted entry); a slot is entered from its aisle, not driven over.
3. Every slot holds the car (width with margins, length without) and can be entered from its aisle: the
   footprint driven straight along the slot's axis from the aisle's centre-line to the slot centre
   touches no pillar, island, wall or other slot. A parallel slot is entered from its long side, so
   there the footprint, aligned with the slot, is moved sideways from the centre-line into it (the
   manoeuvre that really puts it there needs the turning circle, like every swing into a slot).
4. Every entrance's road reaches at least a car length outside the lot, so a car can arrive from outside.

With every edge drivable, a slot whose aisle is connected to an entrance (checked in scene.py) is
reachable through edges that passed.

Limits: turns are not checked (corners, junctions and the swing into a slot need the car's turning
circle, which the planner handles, or fails on); only the centre-line is tested, so an obstacle beside
the centre-line that a car could steer around still refuses the scene, and a gap next to the line that
is too narrow is not noticed if the line itself is free; parked cars are not part of the scene.
"""
from __future__ import annotations

import hashlib
import math

import networkx as nx
import numpy as np
import shapely
import shapely.errors
from shapely.geometry import LineString, MultiLineString, Polygon

from parkpilot.errors import SceneError
from parkpilot.types import VehicleParams

MARGIN_M = 0.1          # clearance around the car's footprint on every side
INTO_SLOT_M = 0.5       # how far an aisle's or road's surface may reach into a slot
TOUCH_M = 0.01          # slots are shrunk by this much, so that merely touching one is not hitting it
_EPS = 1e-6

_PASSED: dict[str, None] = {}    # scenes already found drivable, by text and car (insertion-ordered)
_CACHE_SIZE = 64


def check_drivable(scene, vehicle: VehicleParams | None = None) -> None:
    """Raise SceneError (naming the file, the field and the first failing edge or slot) unless a car of
    `vehicle`'s size can use every aisle, road and slot of `scene` (see the module docstring)."""
    vehicle = vehicle or VehicleParams()
    what = f"{vehicle.length!r} {vehicle.width!r} {MARGIN_M!r}\n{scene.text}"
    key = hashlib.sha256(what.encode("utf-8", "surrogatepass")).hexdigest()
    if key in _PASSED:
        return
    try:
        _Checker(scene, vehicle).run()
    except shapely.errors.GEOSException as exc:       # degenerate geometry the checks above let through
        raise SceneError(f"the drivable area cannot be computed ({str(exc)[:80]})", source=scene.source) from None
    _PASSED[key] = None
    while len(_PASSED) > _CACHE_SIZE:
        _PASSED.pop(next(iter(_PASSED)))


def _xy(geom) -> str:
    if geom.is_empty:
        return "(somewhere)"
    p = geom.representative_point()
    return f"({p.x:.1f}, {p.y:.1f})"


class _Checker:
    def __init__(self, scene, vehicle: VehicleParams):
        self.scene, self.v, self.src = scene, vehicle, scene.source
        self.half = 0.5 * vehicle.width + MARGIN_M
        self.car = f"a car {vehicle.width:g} m wide (+{MARGIN_M:g} m each side)"
        self.drivable = scene.drivable.buffer(_EPS)
        self.walls = MultiLineString([ln for ln in scene.wall_lines() if len(ln) >= 2])
        # obstacles: (label, polygon); slots shrunk so that a corridor along a slot's edge does not hit it
        self.slot_polys = [Polygon(s.corners()) for s in scene.slots]
        labels, polys, self.slot_of = [], [], []
        for p in scene.pillars:
            labels.append(f"pillar {p.name!r}"); polys.append(Polygon(p.corners())); self.slot_of.append(None)
        for isl in scene.islands:
            labels.append(f"island {isl.name!r}"); polys.append(Polygon(isl.polygon)); self.slot_of.append(None)
        for s, poly in zip(scene.slots, self.slot_polys):
            labels.append(f"slot {s.row}{s.index}"); polys.append(poly.buffer(-TOUCH_M, join_style="mitre"))
            self.slot_of.append(s.id)
        self.labels, self.polys = labels, polys
        self.tree = shapely.STRtree(polys)
        self.slot_tree = shapely.STRtree(self.slot_polys)
        self.index = {("aisle", a.name): f"lot.aisles[{i}]" for i, a in enumerate(scene.aisles)}
        self.index.update({("road", r.name): f"roads[{i}]" for i, r in enumerate(scene.roads)})

    def fail(self, message: str, field: str | None) -> None:
        raise SceneError(message, source=self.src, field=field)

    def run(self) -> None:
        self.lanes_over_slots()
        self.edges()
        self.slots()
        self.entrances()

    # 2. aisles and roads are not drawn over slots
    def lanes_over_slots(self) -> None:
        for lane in (*self.scene.aisles, *self.scene.roads):
            inner = lane.area.buffer(-INTO_SLOT_M)
            if inner.is_empty:
                continue
            hits = [int(j) for j in self.slot_tree.query(inner, predicate="intersects")
                    if inner.intersection(self.slot_polys[int(j)]).area > _EPS]
            if hits:
                s = self.scene.slots[min(hits)]
                self.fail(f"{lane.kind} {lane.name!r} ({lane.width:g} m wide) is drawn over slot {s.row}{s.index}; "
                          f"an aisle or road may reach at most {INTO_SLOT_M:g} m into a slot",
                          self.index[(lane.kind, lane.name)])

    # 1. every edge can be driven along its centre-line
    def edges(self) -> None:
        g = self.scene.graph
        for u, v, d in g.g.edges(data=True):
            coords = g.edge_coords(u, v)
            line = LineString(coords)
            corridor = line.buffer(self.half, cap_style="flat", join_style="round")
            what = f"{d['kind']} {d['name']!r}"
            where = f"between ({coords[0][0]:.1f}, {coords[0][1]:.1f}) and ({coords[-1][0]:.1f}, {coords[-1][1]:.1f})"
            field = self.index.get((d["kind"], d["name"]))
            hit = self._first_obstacle(corridor, line)
            if hit is not None:
                label, poly = hit
                self.fail(f"{what} is blocked by {label} at {_xy(poly)}: {self.car} cannot drive along its "
                          f"centre-line {where}", field)
            if not self.drivable.contains(corridor):
                out = corridor.difference(self.drivable)
                self.fail(f"{what} leaves the lot and road surfaces near {_xy(out)}: {self.car} cannot drive "
                          f"along its centre-line {where}", field)
            if corridor.intersects(self.walls):
                self.fail(f"{what} crosses the lot wall near {_xy(corridor.intersection(self.walls))} outside an "
                          f"entrance (or through an entrance too narrow for {self.car})", field)

    def _first_obstacle(self, corridor, line, skip_slot: int | None = None):
        """The obstacle the corridor hits first along `line` (label, polygon), or None."""
        hits = []
        for j in self.tree.query(corridor, predicate="intersects"):
            j = int(j)
            if skip_slot is not None and self.slot_of[j] == skip_slot:
                continue
            hits.append((line.project(self.polys[j].centroid), j))
        if not hits:
            return None
        _, j = min(hits)
        return self.labels[j], self.polys[j]

    # 3. every slot holds the car and can be entered from its aisle
    def slots(self) -> None:
        g = self.scene.graph
        rows = {r.name: i for i, r in enumerate(self.scene.rows)}
        for s, poly in zip(self.scene.slots, self.slot_polys):
            field = f"lot.rows[{rows[s.row]}]"
            name = f"slot {s.row}{s.index}"
            if s.width < self.v.width + 2 * MARGIN_M or s.length < self.v.length:
                self.fail(f"{name} ({s.width:g} x {s.length:g} m) cannot hold the car ({self.v.length:g} m long, "
                          f"{self.v.width:g} m wide + {MARGIN_M:g} m each side)", field)
            loc = g.slot_access(s)
            if loc is None:                       # scene.py reports this one
                continue
            info = self.scene.info(s)
            side = info.layout == "parallel"
            yaw = info.entry_yaw if side else s.yaw
            axis = np.array([math.cos(yaw), math.sin(yaw)])
            centre = np.array([s.x, s.y])
            t = float(np.dot(centre - np.array([loc.x, loc.y]), axis))
            start = centre - max(t, 0.0) * axis
            # (the parked car itself lies inside its slot: the size check above and scene.py's)
            line = LineString([start, centre]) if t > _EPS else LineString([centre - 1e-3 * axis, centre])
            corridor = line.buffer(0.5 * self.v.length + MARGIN_M if side else self.half, cap_style="flat")
            hit = self._first_obstacle(corridor, line, skip_slot=s.id)
            if hit is not None:
                label, obstacle = hit
                self.fail(f"{name} cannot be entered from {loc.kind} {loc.name!r}: {label} at {_xy(obstacle)} is in "
                          f"the way of {self.car} driving straight in", field)
            if corridor.intersects(self.walls) or not self.drivable.contains(corridor):
                self.fail(f"{name} cannot be entered from {loc.kind} {loc.name!r}: the way straight in leaves the "
                          f"drivable area or crosses the lot wall", field)

    # 4. every entrance can be reached from outside the lot
    def entrances(self) -> None:
        g = self.scene.graph
        lot = self.scene.lot_polygon
        # the road network outside the lot: road edges with a part outside, joined where they meet
        outside = nx.Graph()
        for u, v, d in g.g.edges(data=True):
            if d["kind"] == "road":
                length = LineString(d["coords"]).difference(lot).length
                if length > _EPS:
                    outside.add_edge(u, v, length=length)
        for i, e in enumerate(self.scene.entrances):
            loc = g.locate(e.position, kinds=("road",))
            reach = 0.0
            if loc is not None and outside.has_edge(loc.u, loc.v):
                comp = nx.node_connected_component(outside, loc.u)
                reach = sum(d["length"] for _, _, d in outside.subgraph(comp).edges(data=True))
            if reach < self.v.length:
                self.fail(f"entrance {e.name!r}: its road reaches only {reach:.2f} m outside the lot; a car "
                          f"({self.v.length:g} m long) arriving from outside needs at least {self.v.length:g} m",
                          f"lot.entrances[{i}].road")
