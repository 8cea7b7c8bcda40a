"""The drivable graph: road and aisle centre-lines, noded where they meet, as a weighted networkx graph.

Used to validate reachability, measure driving distances for episode sampling, and route the expert.

One-way centre-lines (`one_way = true` in the scene) make their edges directed, from the line's first
point towards its last. The undirected graph `g` keeps every edge (for geometry, reachability and the
drivability check); `dg` is the directed graph routes are searched on. A scene without one-way lines has
`one_way` False and every query takes the undirected code path it always took.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
from shapely.geometry import LineString, Point
from shapely.ops import nearest_points, substring

from parkpilot.types import Slot

SNAP_TOL = 1.0        # endpoints this close to another centre-line are joined to it, m
SLOT_ACCESS_TOL = 1.0  # a slot's entry may lie this far beyond its aisle's half-width, m


@dataclass(frozen=True)
class Location:
    """A point on the graph: on edge (u, v), `s` metres from u along the edge's geometry."""

    u: int
    v: int
    s: float
    x: float
    y: float
    yaw: float          # tangent direction, from u towards v
    kind: str           # "road" | "aisle"
    name: str


class RoadGraph:
    def __init__(self, graph: nx.Graph, nodes: dict[int, tuple[float, float]], entrances: list[Location]):
        self.g = graph
        self.nodes = nodes
        self.entrances = entrances
        self._components = {n: i for i, comp in enumerate(nx.connected_components(graph)) for n in comp}
        self.one_way = any(d.get("one_way") for _, _, d in graph.edges(data=True))
        self.dg = nx.DiGraph()
        for u, v, d in graph.edges(data=True):
            for a, b in ((u, v), (v, u)):
                if self.allowed(a, b):
                    self.dg.add_edge(a, b, length=d["length"])
        self.side_entries: dict[Slot, float] = {}      # parallel slots: heading from the aisle into them
        # slot_access per slot: episode sampling asks it for every candidate start (hundreds an episode)
        self._access: dict[Slot, Location | None] = {}

    def allowed(self, a: int, b: int) -> bool:
        """May a car drive along edge (a, b) from a to b?"""
        d = self.g.edges[a, b]
        return not d.get("one_way") or d["start"] == a

    # --- construction -------------------------------------------------------------------------------
    @staticmethod
    def from_scene(scene) -> "RoadGraph":
        items = [(p.name, p.kind, p.width, LineString(p.points)) for p in (*scene.roads, *scene.aisles)]
        one_way = {(p.kind, p.name) for p in (*scene.roads, *scene.aisles) if getattr(p, "one_way", False)}
        items = _snap_endpoints(items)
        graph = nx.Graph()
        keys: dict[tuple[int, int], int] = {}

        def node(pt) -> int:
            key = (round(pt[0] * 100), round(pt[1] * 100))
            if key not in keys:
                keys[key] = len(keys)
            return keys[key]

        for i, (name, kind, width, line) in enumerate(items):
            # Cutting at every vertex too keeps two routes between the same junctions as separate
            # edges (a plain Graph would keep only the shorter one).
            cuts = {round(line.project(Point(c)), 6) for c in line.coords}
            for j, (_, _, _, other) in enumerate(items):
                if i == j:
                    continue
                inter = line.intersection(other.buffer(1e-6))
                for geom in getattr(inter, "geoms", [inter]):
                    if geom.is_empty:
                        continue
                    for c in geom.coords:
                        cuts.add(round(line.project(Point(c)), 6))
            cuts_sorted = sorted(cuts)
            for a, b in zip(cuts_sorted[:-1], cuts_sorted[1:]):
                if b - a < 1e-3:
                    continue
                piece = substring(line, a, b)
                coords = np.asarray(piece.coords)
                u, v = node(coords[0]), node(coords[-1])
                if u == v:
                    continue
                if graph.has_edge(u, v) and graph.edges[u, v]["length"] <= piece.length:
                    continue
                graph.add_edge(u, v, length=piece.length, coords=coords, start=u, kind=kind, name=name,
                               width=width)
                if (kind, name) in one_way:      # pieces keep the line's direction: coords run u -> v
                    graph.edges[u, v]["one_way"] = True
        nodes = {idx: (k[0] / 100.0, k[1] / 100.0) for k, idx in keys.items()}
        rg = RoadGraph(graph, nodes, [])
        for slot, info in zip(scene.slots, getattr(scene, "slot_info", ())):
            if info.layout == "parallel":
                rg.side_entries[slot] = info.entry_yaw
        for e in scene.entrances:
            loc = rg.locate(e.position, kinds=("road",))
            if loc is not None:
                rg.entrances.append(loc)
        return rg

    # --- queries ------------------------------------------------------------------------------------
    def edge_coords(self, u: int, v: int) -> np.ndarray:
        """Geometry of edge (u, v), oriented from u to v."""
        d = self.g.edges[u, v]
        return d["coords"] if d["start"] == u else d["coords"][::-1]

    def locate(self, xy, kinds: tuple[str, ...] = ("road", "aisle"), max_dist: float | None = None
               ) -> Location | None:
        """Nearest graph point to xy on an edge of one of `kinds` (within the edge's half-width plus
        `max_dist` if given)."""
        best = None
        p = Point(xy)
        for u, v, d in self.g.edges(data=True):
            if d["kind"] not in kinds:
                continue
            line = LineString(self.edge_coords(u, v))
            dist = line.distance(p)
            limit = 0.5 * d["width"] + (max_dist if max_dist is not None else math.inf)
            if dist <= limit and (best is None or dist < best[0]):
                best = (dist, u, v, line)
        if best is None:
            return None
        _, u, v, line = best
        return self._location(u, v, line.project(p))

    def locate_all(self, xy, tie_m: float, kinds: tuple[str, ...] = ("road", "aisle")) -> list[Location]:
        """Graph points on every edge of `kinds` whose distance from xy is within `tie_m` of the nearest
        edge's (which must be within its half-width, as for `locate`); nearest first. At a junction or
        a corner several edges qualify."""
        p = Point(xy)
        found = []
        for u, v, d in self.g.edges(data=True):
            if d["kind"] not in kinds:
                continue
            line = LineString(self.edge_coords(u, v))
            found.append((line.distance(p), u, v, line, d["width"]))
        if not found:
            return []
        found.sort(key=lambda f: f[0])
        if found[0][0] > 0.5 * found[0][4]:
            nearest = self.locate(xy, kinds)
            return [nearest] if nearest is not None else []
        return [self._location(u, v, line.project(p)) for dist, u, v, line, w in found
                if dist <= found[0][0] + tie_m and dist <= 0.5 * w]

    def _location(self, u: int, v: int, s: float) -> Location:
        coords = self.edge_coords(u, v)
        line = LineString(coords)
        s = min(max(s, 0.0), line.length)
        pt = line.interpolate(s)
        a = line.interpolate(max(s - 0.05, 0.0))
        b = line.interpolate(min(s + 0.05, line.length))
        d = self.g.edges[u, v]
        return Location(u, v, s, pt.x, pt.y, math.atan2(b.y - a.y, b.x - a.x), d["kind"], d["name"])

    def slot_access(self, slot: Slot) -> Location | None:
        """Point on an aisle centre-line in front of the slot's entry edge (a parallel slot's entry is its
        long side, and it may lie along a road through the lot as well as an aisle)."""
        if slot not in self._access:
            self._access[slot] = self._slot_access(slot)
        return self._access[slot]

    def _slot_access(self, slot: Slot) -> Location | None:
        side = self.side_entries.get(slot)
        if side is not None:
            entry = (slot.x - 0.5 * slot.width * math.cos(side), slot.y - 0.5 * slot.width * math.sin(side))
            return self.locate(entry, kinds=("aisle", "road"), max_dist=SLOT_ACCESS_TOL)
        entry = (slot.x - 0.5 * slot.length * math.cos(slot.yaw),
                 slot.y - 0.5 * slot.length * math.sin(slot.yaw))
        return self.locate(entry, kinds=("aisle",), max_dist=SLOT_ACCESS_TOL)

    def reachable_from_entrance(self, slot: Slot) -> bool:
        loc = self.slot_access(slot)
        if loc is None:
            return False
        comp = self._components.get(loc.u)
        return any(self._components.get(e.u) == comp for e in self.entrances)

    def reachable_with_the_flow(self, slot: Slot) -> bool:
        """Can a car from an entrance reach the slot's access point without driving against a one-way
        edge? (Always as `reachable_from_entrance` on a graph without one-way edges.)"""
        loc = self.slot_access(slot)
        if loc is None:
            return False
        if not self.one_way:
            return self.reachable_from_entrance(slot)
        if not hasattr(self, "_from_entrances"):
            seen: set[int] = set()
            for e in self.entrances:
                for a, b in ((e.u, e.v), (e.v, e.u)):
                    if self.allowed(a, b):
                        seen |= nx.descendants(self.dg, b) | {b}
            self._from_entrances = seen
        return (loc.u in self._from_entrances and self.allowed(loc.u, loc.v)) or \
            (loc.v in self._from_entrances and self.allowed(loc.v, loc.u))

    def distance_field(self, loc: Location) -> dict[int, float]:
        """Driving distance along the graph from `loc` to every node."""
        length = self.g.edges[loc.u, loc.v]["length"]
        du = nx.single_source_dijkstra_path_length(self.g, loc.u, weight="length")
        dv = nx.single_source_dijkstra_path_length(self.g, loc.v, weight="length")
        out: dict[int, float] = {}
        for n in set(du) | set(dv):
            out[n] = min(loc.s + du.get(n, math.inf), (length - loc.s) + dv.get(n, math.inf))
        return out

    def distance_to(self, loc: Location) -> dict[int, float]:
        """Driving distance from every node to `loc`, respecting one-way edges."""
        rev = self.dg.reverse(copy=False)
        length = self.g.edges[loc.u, loc.v]["length"]
        out: dict[int, float] = {}
        for node, tail, ok in ((loc.u, loc.s, self.allowed(loc.u, loc.v)),
                               (loc.v, length - loc.s, self.allowed(loc.v, loc.u))):
            if not ok:
                continue
            for n, dist in nx.single_source_dijkstra_path_length(rev, node, weight="length").items():
                out[n] = min(out.get(n, math.inf), dist + tail)
        return out

    def route(self, a: Location, b: Location) -> tuple[np.ndarray, float]:
        """Shortest polyline along the graph from a to b, and its length (never against a one-way)."""
        best: tuple[float, list] | None = None
        if self.one_way:
            return self._route_directed(a, b)
        if {a.u, a.v} == {b.u, b.v}:
            sb = b.s if (a.u, a.v) == (b.u, b.v) else self.g.edges[a.u, a.v]["length"] - b.s
            best = (abs(sb - a.s), [("direct", sb)])
        la = self.g.edges[a.u, a.v]["length"]
        lb = self.g.edges[b.u, b.v]["length"]
        for na, ca in ((a.u, a.s), (a.v, la - a.s)):
            dist, paths = nx.single_source_dijkstra(self.g, na, weight="length")
            for nb, cb in ((b.u, b.s), (b.v, lb - b.s)):
                if nb in dist and (best is None or ca + dist[nb] + cb < best[0]):
                    best = (ca + dist[nb] + cb, [("path", na, paths[nb], nb)])
        if best is None:
            raise ValueError("no route between the two locations")
        total, plan = best
        line_a = LineString(self.edge_coords(a.u, a.v))
        if plan[0][0] == "direct":
            return np.asarray(substring(line_a, a.s, plan[0][1]).coords), total
        _, na, path, nb = plan[0]
        return self._via_nodes(a, b, line_a, la, lb, na, path, nb), total

    def _route_directed(self, a: Location, b: Location) -> tuple[np.ndarray, float]:
        best: tuple[float, tuple] | None = None
        la = self.g.edges[a.u, a.v]["length"]
        lb = self.g.edges[b.u, b.v]["length"]
        if {a.u, a.v} == {b.u, b.v}:
            sb = b.s if (a.u, a.v) == (b.u, b.v) else la - b.s
            if self.allowed(*((a.u, a.v) if sb >= a.s else (a.v, a.u))):
                best = (abs(sb - a.s), ("direct", sb))
        for na, ca, ok_a in ((a.u, a.s, self.allowed(a.v, a.u)), (a.v, la - a.s, self.allowed(a.u, a.v))):
            if not ok_a:
                continue
            dist, paths = nx.single_source_dijkstra(self.dg, na, weight="length")
            for nb, cb, ok_b in ((b.u, b.s, self.allowed(b.u, b.v)), (b.v, lb - b.s, self.allowed(b.v, b.u))):
                if ok_b and nb in dist and (best is None or ca + dist[nb] + cb < best[0]):
                    best = (ca + dist[nb] + cb, ("path", na, paths[nb], nb))
        if best is None:
            raise ValueError("no route between the two locations")
        total, plan = best
        line_a = LineString(self.edge_coords(a.u, a.v))
        if plan[0] == "direct":
            return np.asarray(substring(line_a, a.s, plan[1]).coords), total
        _, na, path, nb = plan
        return self._via_nodes(a, b, line_a, la, lb, na, path, nb), total

    def _via_nodes(self, a: Location, b: Location, line_a, la: float, lb: float, na, path, nb) -> np.ndarray:
        """The polyline from a, off its edge at node na, along the node path to nb, onto b's edge to b."""
        parts = [np.asarray(substring(line_a, a.s, 0.0 if na == a.u else la).coords)]
        for n0, n1 in zip(path[:-1], path[1:]):
            parts.append(self.edge_coords(n0, n1))
        line_b = LineString(self.edge_coords(b.u, b.v))
        parts.append(np.asarray(substring(line_b, 0.0 if nb == b.u else lb, b.s).coords))
        pts = np.vstack([p for p in parts if len(p)])
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-3
        return pts[keep]

    def samples(self, spacing: float = 1.0) -> list[Location]:
        """Points every `spacing` metres along every edge."""
        out = []
        for u, v, d in self.g.edges(data=True):
            n = max(int(d["length"] // spacing), 1)
            for k in range(n + 1):
                out.append(self._location(u, v, d["length"] * k / n))
        return out

    def total_length(self, kind: str | None = None) -> float:
        return sum(d["length"] for _, _, d in self.g.edges(data=True) if kind in (None, d["kind"]))


def _snap_endpoints(items):
    """Join endpoints that stop just short of (or just past) another centre-line onto that line."""
    out = []
    for i, (name, kind, width, line) in enumerate(items):
        coords = [tuple(c) for c in line.coords]
        for end in (0, -1):
            p = Point(coords[end])
            best = None
            for j, (_, _, _, other) in enumerate(items):
                if i == j:
                    continue
                d = other.distance(p)
                if 1e-9 < d <= SNAP_TOL and (best is None or d < best[0]):
                    best = (d, other)
            if best is not None:
                q = nearest_points(best[1], p)[0]
                coords[end] = (q.x, q.y)
        out.append((name, kind, width, LineString(coords)))
    return out
