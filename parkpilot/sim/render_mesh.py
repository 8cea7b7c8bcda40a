"""Static world geometry for the camera renderer: every surface of the lot as a flat-coloured planar
polygon in world coordinates, built once per episode.

Two kinds of faces:
- flat faces lie on the ground (lot and road asphalt, stains, cast shadows, paint). The camera is always
  above the ground, so they never hide anything standing on it: they are painted first, in build order.
- solid faces belong to an object standing on the ground (a parked car, a pillar, a piece of wall). The
  renderer paints objects far to near (painter's algorithm); inside an object the faces carry a `tier`
  that fixes their order (see SurroundRenderer). Solids are made of convex pieces whose front-facing
  faces never overlap each other, so backface culling plus that order is exact inside an object.

Long walls and roads are cut into short pieces so that distance/frustum culling and the far-to-near sort
work per piece rather than per 58 m wall.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import substring

from parkpilot.scene import Scene
from parkpilot.sim.render_appearance import Appearance

# Fixed paint/part colours (BGR) that do not vary per car.
GLASS = (62.0, 50.0, 44.0)
TYRE = (24.0, 24.0, 26.0)
HEADLIGHT = (215.0, 225.0, 230.0)
TAILLIGHT = (40.0, 40.0, 175.0)
HAZARD_YELLOW = (20.0, 185.0, 225.0)
CURB_SIDE = (165.0, 165.0, 160.0)

_UP = (0.0, 0.0, 1.0)                    # a flat face's normal

# Tiers inside one object: body, parts stuck onto the body's sides, cabin (see SurroundRenderer).
BODY, DETAIL, CABIN = 0, 1, 2


@dataclass(frozen=True)
class MeshConfig:
    wall_piece_m: float = 2.5            # walls/curbs are cut into pieces this long for depth sorting
    ground_piece_m: float = 10.0         # road surface and long lines are cut for culling
    road_line_width: float = 0.15
    road_edge_inset: float = 0.3         # edge line distance from the asphalt edge
    dash_m: float = 3.0                  # centre line: 3 m paint, 6 m gap
    gap_m: float = 6.0
    shadows: bool = True
    car_details: bool = True             # windows, tyres and lights: makes boxes read as cars
    stains: bool = True


@dataclass
class Mesh:
    """Every face as a quad (triangles repeat a corner, larger polygons are split), stored corner-major
    as (3, 4, F): the renderer's per-frame work is then a few whole-array operations over long
    contiguous rows instead of numpy calls per face or reductions over tiny axes."""

    quads: np.ndarray                    # (3, 4, F) world frame
    colors: list                         # (F,) BGR int tuples, already shaded
    solid: np.ndarray                    # (F,) bool
    obj: np.ndarray                      # (F,) object id (solids), -1 for flat faces
    tier: np.ndarray                     # (F,) order inside the object
    normal: np.ndarray                   # (3, F) unit, pointing out of the visible side
    centroid: np.ndarray                 # (3, F)
    obj_center: np.ndarray               # (O, 2) xy of each object, the painter's sort key
    obj_split: np.ndarray                # (O,) body-top height: above it the cabin is painted last

    @property
    def n_faces(self) -> int:
        return self.quads.shape[2]


class MeshBuilder:
    def __init__(self, appearance: Appearance):
        self.app = appearance
        self._quads: list[np.ndarray] = []      # (4, 3) each
        self._faces: list[tuple] = []           # (color, solid, obj, tier, normal) per quad
        self._objs: list[tuple[float, float, float]] = []
        # Windows reflect some sky: tint the dark glass towards this episode's horizon colour.
        self._glass = tuple(0.75 * g + 0.25 * h for g, h in zip(GLASS, appearance.sky_horizon))
        self._shaded: dict[tuple, tuple[int, int, int]] = {}      # (base colour, normal) -> shade()

    # --- primitives -------------------------------------------------------------------------------
    def flat(self, pts2: np.ndarray, base) -> None:
        """A polygon painted on the ground, in the ground layer after everything added before it."""
        self.flat_quads(_flat_quads(pts2), base)

    def flat_quads(self, quads: list[np.ndarray], base) -> None:
        """`flat` for a polygon already split by _flat_quads (the lot's own ground and paint, which are
        the same in every episode: _static_flats)."""
        if quads:
            self._append(quads, self._shade(base, _UP), False, -1, 0, _UP)

    def new_object(self, x: float, y: float, split_z: float) -> int:
        self._objs.append((float(x), float(y), float(split_z)))
        return len(self._objs) - 1

    def solid(self, pts3: np.ndarray, base, obj: int, tier: int, normal=None, inside=None) -> None:
        """One planar face of object `obj`, shaded by its outward normal: given, or the plane's normal
        turned away from a point `inside` the solid."""
        pts3 = np.asarray(pts3, dtype=float)
        if normal is not None:
            n = np.asarray(normal, dtype=float)
        else:
            n = _newell(pts3)
            if np.dot(n, pts3.mean(0) - np.asarray(inside, dtype=float)) < 0:
                n = -n
        normal = tuple(float(v) for v in n)
        self._append(_split_quads(pts3, normal), self._shade(base, normal), True, obj, tier, normal)

    def _shade(self, base, normal: tuple) -> tuple[int, int, int]:
        # Appearance.shade, kept per (colour, normal): a lot has few distinct pairs (ground, walls, rows
        # of cars), and flat() is shade() with the normal up, so both share the one table.
        key = (tuple(base), normal)
        color = self._shaded.get(key)
        if color is None:
            color = self._shaded[key] = self.app.shade(base, normal)
        return color

    def _append(self, quads, color, solid, obj, tier, normal) -> None:
        for quad in quads:
            self._quads.append(quad)
            self._faces.append((color, solid, obj, tier, normal))

    # --- compound shapes --------------------------------------------------------------------------
    def prism(self, poly2: np.ndarray, z0: float, z1: float, side, top, obj: int, tier: int = BODY) -> None:
        """Vertical extrusion of a polygon: sides with outward normals plus the top."""
        p = _ccw(np.asarray(poly2, dtype=float))
        for a, b in zip(p, np.roll(p, -1, axis=0)):
            d = b - a
            ln = math.hypot(*d)
            if ln < 1e-9:
                continue
            normal = (d[1] / ln, -d[0] / ln, 0.0)          # right of a ccw edge = outside
            self.solid([[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1], [a[0], a[1], z1]],
                       side, obj, tier, normal=normal)
        if top is not None:
            self.solid(np.column_stack([p, np.full(len(p), z1)]), top, obj, tier, normal=(0.0, 0.0, 1.0))

    def wall(self, line: np.ndarray, height: float, color, piece: float, skirt: float = 0.0) -> None:
        """A thin vertical surface along a polyline, as two one-sided faces per piece (each side shaded
        by the sun separately; backface culling keeps the one the camera sees). A `skirt` paints the
        bottom that high in a darker shade, as the grime line along a real wall's foot."""
        colors = (tuple(0.7 * c for c in color), color)         # skirt, wall
        for (mx, my), faces in _wall_pieces(np.asarray(line, dtype=float), height, piece, skirt):
            obj = self.new_object(mx, my, height)
            for quads, band, normal in faces:
                self._append(quads, self._shade(colors[band], normal), True, obj, BODY, normal)

    def car(self, cx: float, cy: float, yaw: float, length: float, width: float, height: float,
            color, details: bool) -> None:
        """A parked car: body box, tapered glass cabin with a painted roof, tyres and lights."""
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s], [s, c]])

        def world(local):                      # (N, 3) car frame -> world
            local = np.asarray(local, dtype=float)
            xy = local[:, :2] @ rot.T + (cx, cy)
            return np.column_stack([xy, local[:, 2]])

        hl, hw = 0.5 * length, 0.5 * width
        zb = 0.58 * height                      # belt line: top of the body box
        obj = self.new_object(cx, cy, zb)
        body = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]) @ rot.T + (cx, cy)
        self.prism(body, 0.0, zb, color, color, obj, BODY)
        # Cabin: a frustum set back from the bonnet; its sides are glass, its top the roof.
        bot = [(0.20 * length, 0.46 * width), (-0.32 * length, 0.46 * width),
               (-0.32 * length, -0.46 * width), (0.20 * length, -0.46 * width)]
        top = [(0.06 * length, 0.39 * width), (-0.24 * length, 0.39 * width),
               (-0.24 * length, -0.39 * width), (0.06 * length, -0.39 * width)]
        inside = world([(-0.08 * length, 0.0, 0.5 * (zb + height))])[0]
        for i in range(4):
            j = (i + 1) % 4
            quad = world([(*bot[i], zb), (*bot[j], zb), (*top[j], height), (*top[i], height)])
            self.solid(quad, self._glass if details else color, obj, CABIN, inside=inside)
        self.solid(world([(*p, height) for p in top]), color, obj, CABIN, normal=(0.0, 0.0, 1.0))
        if not details:
            return
        eps = 0.01                               # stand parts off the body so they sit in front of it
        r = 0.33
        for side in (1.0, -1.0):
            y = side * (hw + eps)
            n = tuple(np.array([-s, c, 0.0]) * side)
            for ax in (hl - 0.85, -hl + 0.8):
                self.solid(world([(ax - r, y, 0.0), (ax + r, y, 0.0), (ax + r, y, 0.6), (ax - r, y, 0.6)]),
                           TYRE, obj, DETAIL, normal=n)
        for end, col in ((1.0, HEADLIGHT), (-1.0, TAILLIGHT)):
            x = end * (hl + eps)
            n = tuple(np.array([c, s, 0.0]) * end)
            for side in (1.0, -1.0):
                y0, y1 = side * 0.22 * width, side * 0.44 * width
                self.solid(world([(x, y0, zb - 0.22), (x, y1, zb - 0.22), (x, y1, zb - 0.06), (x, y0, zb - 0.06)]),
                           col, obj, DETAIL, normal=n)

    # --- result -----------------------------------------------------------------------------------
    def build(self) -> Mesh:
        q = np.array(self._quads, dtype=float).reshape(-1, 4, 3)               # (F, 4, 3)
        objs = np.array(self._objs, dtype=float).reshape(-1, 3)
        f = self._faces
        return Mesh(quads=np.ascontiguousarray(q.transpose(2, 1, 0)), colors=[x[0] for x in f],
                    solid=np.array([x[1] for x in f], dtype=bool),
                    obj=np.array([x[2] for x in f], dtype=np.int64),
                    tier=np.array([x[3] for x in f], dtype=np.int64),
                    normal=np.array([x[4] for x in f], dtype=float).reshape(-1, 3).T.copy(),
                    centroid=q.mean(axis=1).T.copy(), obj_center=objs[:, :2], obj_split=objs[:, 2])


# --- building the whole lot ---------------------------------------------------------------------------

def build_mesh(scene: Scene, obstacles, app: Appearance, rng: np.random.Generator,
               config: MeshConfig = MeshConfig()) -> Mesh:
    """The whole lot as faces: ground and paint from the scene, solids from World.obstacles (walls and
    kerbs as open polylines, cars, pillars and islands as closed footprints), stains from `rng`."""
    b = MeshBuilder(app)
    ground, paint = _static_flats(scene, config)
    # Ground, bottom layer first: roads, then the lot (it covers the road stubs inside the gates).
    for quads, base in ground:
        b.flat_quads(quads, getattr(app, base))
    if config.stains:
        _stains(b, scene, rng, app)
    solids = [o for o in obstacles if o.closed]
    if config.shadows:
        _shadows(b, scene, obstacles, app)
    for quads, base in paint:
        b.flat_quads(quads, getattr(app, base))
    # Solids.
    for o in obstacles:
        if not o.closed:
            # Walls are tall and stand right behind parked cars, so they need short pieces for the
            # far-to-near sort; kerbs are too low to hide much and can be long.
            tall = o.height > 0.5
            b.wall(o.points, o.height, app.wall if o.kind == "wall" else o.color,
                   config.wall_piece_m if tall else config.ground_piece_m, 0.35 if tall else 0.0)
    for o in solids:
        pts = np.asarray(o.points, dtype=float)
        if o.kind == "parked_car" and len(pts) == 4:
            # rect_corners order: front-left, rear-left, rear-right, front-right.
            center = pts.mean(0)
            fwd = pts[0] - pts[1]
            b.car(center[0], center[1], math.atan2(fwd[1], fwd[0]), float(np.hypot(*fwd)),
                  float(np.hypot(*(pts[1] - pts[2]))), o.height, o.color, config.car_details)
        elif o.kind == "island":
            center = pts.mean(0)
            obj = b.new_object(center[0], center[1], o.height)
            b.prism(pts, 0.0, o.height, CURB_SIDE, o.color, obj)
        else:                                   # pillars and anything else closed: a plain prism
            center = pts.mean(0)
            obj = b.new_object(center[0], center[1], o.height)
            b.prism(pts, 0.0, o.height, o.color, o.color, obj)
            if o.kind == "pillar" and config.car_details and o.height > 1.2:
                grown = center + (_ccw(pts) - center) * 1.02
                b.prism(grown, 0.15, 0.75, HAZARD_YELLOW, None, obj, DETAIL)
    return b.build()


_STATIC_FLATS: dict[tuple[str, MeshConfig], tuple[list, list]] = {}
_CACHED_SCENES = 8                        # per-process caches start over past this many scenes


def _static_flats(scene: Scene, config: MeshConfig) -> tuple[list, list]:
    """The lot's ground (roads, then the lot's asphalt) and paint (slot lines, road edge lines, centre
    dashes) as (split quads, Appearance colour name) in paint order. They depend on the scene alone, so
    they are built once per scene and process: shapely's line work and the polygon splitting were a
    large part of every episode's start; only their colours differ between episodes."""
    key = (scene.sha256, config)
    if key in _STATIC_FLATS:
        return _STATIC_FLATS[key]
    ground = [(_flat_quads(quad), "road_asphalt") for road in scene.roads
              for quad in _road_quads(road.points, road.width, config.ground_piece_m)]
    ground.append((_flat_quads(scene.boundary), "lot_asphalt"))
    paint = []
    for row in scene.rows:
        if row.markings == "lines" and getattr(row, "layout", "perpendicular") == "perpendicular":
            paint += [(_flat_quads(quad), "slot_paint")
                      for quad in _slot_lines(row, scene.marking_width, config.ground_piece_m)]
        elif row.markings == "lines":          # angled and parallel rows: each slot's own lines
            for slot in (s for s in scene.slots if s.row == row.name):
                for edge in scene.marking_lines(slot):
                    paint += [(_flat_quads(_strip(pa, pc, scene.marking_width)), "slot_paint")
                              for pa, pc in _pieces(edge, config.ground_piece_m)]
    for line in _road_edge_lines(scene, config):
        paint += [(_flat_quads(_strip(a, c, config.road_line_width)), "road_edge_paint")
                  for a, c in _pieces(line, config.ground_piece_m)]
    for dash in _centre_dashes(scene, config):
        paint += [(_flat_quads(_strip(a, c, config.road_line_width)), "centre_paint")
                  for a, c in _pieces(dash, config.ground_piece_m)]
    return _keep(_STATIC_FLATS, key, (ground, paint), _CACHED_SCENES, (quads for quads, _ in ground + paint))


_WALL_PIECES: dict[tuple, list] = {}


def _wall_pieces(line: np.ndarray, height: float, piece: float, skirt: float) -> list:
    """MeshBuilder.wall's geometry: per piece of the polyline its middle (x, y) and its faces as (split
    quads, band: 0 skirt / 1 wall, outward normal), two one-sided faces per band. The same in every
    episode (walls and kerbs come from the scene), so kept per process."""
    key = (line.tobytes(), line.shape, height, piece, skirt)
    if key in _WALL_PIECES:
        return _WALL_PIECES[key]
    out = []
    for a, b in _pieces(line, piece):
        d = b - a
        ln = math.hypot(*d)
        nrm = np.array([-d[1] / ln, d[0] / ln, 0.0])
        mid = 0.5 * (a + b)
        bands = [(0.0, skirt, 0), (skirt, height, 1)] if 0.0 < skirt < height else [(0.0, height, 1)]
        faces = []
        for z0, z1, band in bands:
            quad = np.array([[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1], [a[0], a[1], z1]])
            for q, n in ((quad, nrm), (quad[::-1], -nrm)):
                normal = tuple(float(v) for v in n)
                faces.append((_split_quads(q, normal), band, normal))
        out.append(((float(mid[0]), float(mid[1])), faces))
    return _keep(_WALL_PIECES, key, out, 64 * _CACHED_SCENES, (quads for _, faces in out for quads, _, _ in faces))


def _keep(cache: dict, key, value, limit: int, quad_lists):
    """Store `value` in a per-process cache, which starts over at `limit` entries (a process that loads
    scene after scene: the fuzzer). Its quads are made read-only: they go into every later mesh of the
    scene, and one edited in place would change them all."""
    for quads in quad_lists:
        for quad in quads:
            quad.flags.writeable = False
    if len(cache) >= limit:
        cache.clear()
    cache[key] = value
    return value


def _flat_quads(pts2) -> list[np.ndarray]:
    """A ground polygon (N, 2) as the convex (4, 3) quads it is painted as (none below 3 corners)."""
    pts2 = np.asarray(pts2, dtype=float)
    if len(pts2) < 3:
        return []
    return _split_quads(np.column_stack([pts2, np.zeros(len(pts2))]), _UP)


def _road_quads(points: np.ndarray, width: float, piece: float):
    """Road surface as rectangles per segment; inner segment ends are extended by half the width so
    the corners of the polyline are filled (exact for right angles)."""
    pts = np.asarray(points, dtype=float)
    n = len(pts) - 1
    for i in range(n):
        a, c = pts[i], pts[i + 1]
        d = c - a
        ln = math.hypot(*d)
        if ln < 1e-9:
            continue
        u = d / ln
        a = a - u * (0.5 * width if i > 0 else 0.0)
        c = c + u * (0.5 * width if i < n - 1 else 0.0)
        for pa, pc in _pieces(np.array([a, c]), piece):
            yield _strip(pa, pc, width)


def _slot_lines(row, line_width: float, piece: float):
    """Side lines between the slots of a row plus the line across their far ends."""
    h = np.array([math.cos(row.heading), math.sin(row.heading)])
    a = np.array([math.cos(row.along), math.sin(row.along)])
    first = np.asarray(row.first_center, dtype=float)
    half_l = 0.5 * row.slot_length
    for k in range(row.count + 1):
        c = first + (k - 0.5) * row.slot_width * a
        yield _strip(c - half_l * h, c + half_l * h, line_width)
    back0 = first + (half_l - 0.5 * line_width) * h - 0.5 * row.slot_width * a
    back1 = back0 + row.count * row.slot_width * a
    for pa, pc in _pieces(np.array([back0, back1]), piece):
        yield _strip(pa, pc, line_width)


def _road_edge_lines(scene: Scene, config: MeshConfig) -> list[np.ndarray]:
    if not scene.roads:
        return []
    area = shapely.union_all([LineString(r.points).buffer(0.5 * r.width, cap_style="flat", join_style="mitre")
                              for r in scene.roads])
    inner = area.buffer(-config.road_edge_inset, join_style="mitre")
    lines = inner.boundary.difference(scene.lot_polygon.buffer(0.5))
    return _coords_of(lines)


def _centre_dashes(scene: Scene, config: MeshConfig) -> list[np.ndarray]:
    """Dashed centre lines on the roads, stopped short of the lot and of junctions."""
    if not scene.roads:
        return []
    lines = [LineString(r.points) for r in scene.roads]
    ends = [Point(p) for r in scene.roads for p in (r.points[0], r.points[-1])]
    junctions = [e for e in ends if sum(ln.distance(e) < 0.5 for ln in lines) > 1]
    keep_out = scene.lot_polygon.buffer(1.0)
    wmax = max(r.width for r in scene.roads)
    if junctions:
        keep_out = keep_out.union(shapely.union_all([j.buffer(0.5 * wmax + 0.5) for j in junctions]))
    period = config.dash_m + config.gap_m
    dashes = []
    for ln in lines:
        for part in _coords_of(ln.difference(keep_out)):
            seg = LineString(part)
            s = 0.5 * config.gap_m
            while s < seg.length:
                d = substring(seg, s, min(s + config.dash_m, seg.length))
                if d.length > 0.2:
                    dashes.append(np.asarray(d.coords))
                s += period
    return dashes


def _stains(b: MeshBuilder, scene: Scene, rng: np.random.Generator, app: Appearance) -> None:
    """Worn patches and oil drips: per-episode texture on an otherwise uniform asphalt."""
    lot = scene.lot_polygon
    x0, y0, x1, y1 = lot.bounds
    for _ in range(app.stains):
        cx, cy = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if not lot.contains(Point(cx, cy)):
            continue
        k = rng.uniform(0.88, 1.08)
        b.flat(_ellipse(cx, cy, rng.uniform(0.6, 2.5), rng.uniform(0.4, 1.5), rng.uniform(0, math.pi)),
               tuple(c * k for c in app.lot_asphalt))
    for slot in scene.slots:
        if rng.random() < 0.3:
            off = rng.uniform(-0.8, 0.8)
            cx, cy = slot.x + off * math.cos(slot.yaw), slot.y + off * math.sin(slot.yaw)
            k = rng.uniform(0.7, 0.85)                       # one factor: darker, same hue
            b.flat(_ellipse(cx, cy, rng.uniform(0.3, 0.7), rng.uniform(0.2, 0.5), rng.uniform(0, math.pi)),
                   tuple(c * k for c in app.lot_asphalt))


def _shadows(b: MeshBuilder, scene: Scene, obstacles, app: Appearance) -> None:
    """Cast shadows as dark ground polygons (hull of the footprint and its sun-ward displacement)."""
    sun = app.sun
    horiz = math.hypot(sun[0], sun[1])
    if horiz < 1e-6:
        return
    away = -sun[:2] / horiz / math.tan(app.sun_elevation)       # ground shift per metre of height
    color = tuple(c * app.shadow for c in app.lot_asphalt)
    lot = scene.lot_polygon
    for o in obstacles:
        pts = np.asarray(o.points, dtype=float)
        if o.closed:
            h = o.height * (0.75 if o.kind == "parked_car" else 1.0)   # cars taper: shorter shadow
            b.flat(_hull(np.vstack([pts, pts + away * h])), color)
        elif o.kind == "wall":
            # Only the part on the lot's asphalt: the shadow colour is the lot's, not the verge's.
            for a, c in zip(pts[:-1], pts[1:]):
                quad = Polygon([a, c, c + away * o.height, a + away * o.height]).intersection(lot)
                for g in getattr(quad, "geoms", [quad]):
                    if isinstance(g, Polygon) and not g.is_empty and g.area > 1e-3:
                        b.flat(np.asarray(g.exterior.coords)[:-1], color)


# --- small geometry helpers ---------------------------------------------------------------------------

def _pieces(line: np.ndarray, max_len: float):
    """Segments of a polyline, each cut into pieces no longer than max_len."""
    for a, c in zip(line[:-1], line[1:]):
        ln = math.hypot(*(c - a))
        if ln < 1e-9:
            continue
        k = max(1, int(math.ceil(ln / max_len)))
        for i in range(k):
            yield a + (c - a) * (i / k), a + (c - a) * ((i + 1) / k)


def _strip(a: np.ndarray, c: np.ndarray, width: float) -> np.ndarray:
    d = c - a
    ln = math.hypot(*d)
    nrm = np.array([-d[1], d[0]]) / ln * 0.5 * width
    return np.array([a - nrm, c - nrm, c + nrm, a + nrm])


def _ellipse(cx, cy, rx, ry, yaw, n: int = 8) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = rx * np.cos(t), ry * np.sin(t)
    return np.column_stack([cx + c * x - s * y, cy + s * x + c * y])


def _ccw(p: np.ndarray) -> np.ndarray:
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    return p if area >= 0 else p[::-1].copy()


def _hull(p: np.ndarray) -> np.ndarray:
    return np.asarray(shapely.MultiPoint(p).convex_hull.exterior.coords)[:-1]


def _split_quads(p: np.ndarray, normal) -> list[np.ndarray]:
    """A planar polygon as convex quads: as is (4 convex corners), padded (triangle: last corner
    repeated), fanned (convex n-gon) or triangulated (non-convex, via shapely's constrained Delaunay)."""
    n = len(p)
    if n == 3:
        return [np.vstack([p, p[2:]])]
    # Drop the dominant axis (the first of equals, as np.argmax): a faithful 2D view. Plain floats, for
    # the same reason as in _convex.
    ax, ay, az = (abs(float(v)) for v in normal)
    axis = 0 if ax >= ay and ax >= az else (1 if ay >= az else 2)
    keep = [k for k in range(3) if k != axis]
    if _convex([(q[keep[0]], q[keep[1]]) for q in p.tolist()]):
        if n == 4:
            return [p]
        quads = []
        for i in range(1, n - 1, 2):
            idx = [0, i, i + 1, min(i + 2, n - 1)]
            quads.append(p[idx])
        return quads
    p2 = p[:, keep]
    tris = shapely.constrained_delaunay_triangles(Polygon(p2))
    out = []
    for t in getattr(tris, "geoms", [tris]):
        t2 = np.asarray(t.exterior.coords)[:3]
        # Lift back to 3D through the polygon's plane (flat faces: z from the nearest corner is exact).
        idx = [int(np.argmin(np.sum((p2 - v) ** 2, axis=1))) for v in t2]
        out.append(p[idx + idx[2:]])
    return out


def _convex(pts: list) -> bool:
    """Is the polygon `pts` (a list of (x, y)) convex? Plain floats: a mesh has thousands of these
    few-corner faces, and numpy's per-call cost dominates."""
    pts = list(pts)
    d = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:] + pts[:1])]
    cross = [u[0] * v[1] - u[1] * v[0] for u, v in zip(d, d[1:] + d[:1])]
    return all(c >= -1e-9 for c in cross) or all(c <= 1e-9 for c in cross)


def _newell(p: np.ndarray) -> np.ndarray:
    q = np.roll(p, -1, axis=0)
    n = np.array([np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
                  np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
                  np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1]))])
    ln = np.linalg.norm(n)
    return n / ln if ln > 0 else np.array([0.0, 0.0, 1.0])


def _coords_of(geom) -> list[np.ndarray]:
    if geom.is_empty:
        return []
    if hasattr(geom, "geoms"):
        return [np.asarray(g.coords) for g in geom.geoms if not g.is_empty and hasattr(g, "coords")]
    return [np.asarray(geom.coords)]
