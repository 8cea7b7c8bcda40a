"""Scene files: a parking lot and the roads around it, as data (TOML), validated on load.

A scene has a lot (boundary walls, rows of slots, aisles, pillars, islands, entrances) and roads
(centre-lines with widths) that connect to the entrances. Road and aisle centre-lines form the drivable
graph (see roadgraph.py); a `one_way` centre-line is driven only in the order of its points. Every error
names the file, the field and what was expected.

A row is perpendicular (`angle_deg = 90`, the default: every slot's axis along `heading_deg`), angled
(30..89 deg: the slot axis leans from `heading_deg` towards `along_deg`, so a car arriving along
`along_deg` turns in nose-first by `angle_deg`), or parallel (`angle_deg = 0`: the long side on the
aisle; a car arriving along `along_deg` passes the slot and reverses in, so the slot's nose-in heading
points against `along_deg`). Perpendicular rows are built exactly as before angles existed, so scenes
written before then load to the same slots.
"""
from __future__ import annotations

import hashlib
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon

from parkpilot.errors import SceneError
from parkpilot.geometry import rect_corners, wrap_angle
from parkpilot.paths import check_name
from parkpilot.types import Slot

SCHEMA_VERSION = 1

# Limits (documented in the README, "Scenes"): far above any real lot, low enough that a hostile file
# cannot make loading slow, huge or numerically meaningless.
MAX_FILE_BYTES = 1024 * 1024          # the file
MAX_DEPTH = 8                         # nesting of tables and arrays
MAX_COORD_M = 10_000.0                # |x|, |y| of every point
MAX_POINTS = 1000                     # points per polygon or centre-line
MAX_ITEMS = {"rows": 100, "aisles": 200, "pillars": 500, "islands": 200, "entrances": 50, "roads": 200}
MAX_SLOTS = 2000                      # over all rows (and per row)
SLOT_WIDTH_M = (1.5, 10.0)
SLOT_LENGTH_M = (3.0, 20.0)
LANE_WIDTH_M = (2.5, 50.0)            # aisles, roads, entrances: a car (1.9 m) must fit
HEIGHT_M = (0.01, 50.0)               # walls, pillars, islands
SIZE_M = (0.05, 100.0)                # pillar sides
MARKING_WIDTH_M = (0.01, 1.0)
ANGLE_DEG = (-720.0, 720.0)
SLOT_ANGLE_DEG = (30.0, 90.0)         # an angled row's slot angle to the aisle (0: parallel)
SLOT_KINDS = ("regular", "narrow", "disabled", "ev")
PARK_MODES = ("reverse", "forward", "either")   # a row's parking direction for the expert
SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
DEFAULT_SCENE = SCENES_DIR / "default.toml"


@dataclass(frozen=True)
class Row:
    name: str
    first_center: tuple[float, float]
    heading: float                    # rad, from the aisle into the slot
    along: float                      # rad, direction in which slot centres step
    count: int
    slot_width: float
    slot_length: float
    markings: str
    angle: float = math.pi / 2        # rad, slot axis to the aisle: pi/2 perpendicular, 0 parallel
    stall: float | None = None        # distance between slot centres along the row (None: slot_width)
    kinds: tuple[str, ...] = ()       # per slot (empty: all "regular")
    park: str | None = None           # how the expert parks here (None: its own setting)

    @property
    def layout(self) -> str:
        if self.angle == 0.0:
            return "parallel"
        return "perpendicular" if self.angle == math.pi / 2 else "angled"

    @property
    def axis(self) -> float:
        """Nose-in heading of the row's slots (see the module docstring)."""
        if self.layout == "perpendicular":
            return self.heading
        turn = math.copysign(1.0, math.sin(self.along - self.heading))     # towards `along`
        if self.layout == "parallel":
            return self.along + math.pi
        return self.heading + turn * (math.pi / 2 - self.angle)


@dataclass(frozen=True)
class SlotInfo:
    """What a Slot (types.py, stored in recordings) does not carry: its label, kind and layout, the
    heading from its aisle into it (its axis, except for parallel slots, entered from the long side) and
    the row's parking direction for the expert."""

    label: str
    kind: str
    layout: str
    entry_yaw: float
    park: str | None = None


@dataclass(frozen=True)
class Polyline:
    name: str
    points: np.ndarray                # (N, 2)
    width: float
    kind: str                         # "road" | "aisle"
    one_way: bool = False             # driven only from points[0] towards points[-1]

    @cached_property
    def line(self) -> LineString:
        return LineString(self.points)

    @cached_property
    def area(self) -> Polygon:
        return self.line.buffer(0.5 * self.width, cap_style="flat", join_style="round")


@dataclass(frozen=True)
class Pillar:
    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    height: float

    def corners(self) -> np.ndarray:
        return rect_corners(self.center[0], self.center[1], self.yaw, self.size[0], self.size[1])


@dataclass(frozen=True)
class Island:
    name: str
    polygon: np.ndarray
    height: float


@dataclass(frozen=True)
class Entrance:
    name: str
    position: tuple[float, float]
    width: float
    road: str


@dataclass(frozen=True)
class Scene:
    name: str
    source: str
    text: str                         # the file's contents, stored verbatim in recordings
    boundary: np.ndarray              # (N, 2) lot wall polygon
    wall_height: float
    rows: tuple[Row, ...]
    slots: tuple[Slot, ...]
    aisles: tuple[Polyline, ...]
    roads: tuple[Polyline, ...]
    pillars: tuple[Pillar, ...]
    islands: tuple[Island, ...]
    entrances: tuple[Entrance, ...]
    description: str = ""
    marking_width: float = 0.12
    extras: dict[str, Any] = field(default_factory=dict)
    slot_info: tuple[SlotInfo, ...] = ()   # one per slot (empty for scenes built by hand: defaults)

    @cached_property
    def sha256(self) -> str:        # cached: the per-scene caches of episode sampling key on it
        return hashlib.sha256(self.text.encode()).hexdigest()

    @cached_property
    def lot_polygon(self) -> Polygon:
        return Polygon(self.boundary)

    @cached_property
    def drivable(self) -> Polygon:
        """Lot interior plus road surfaces (islands and pillars not removed)."""
        return shapely.union_all([self.lot_polygon] + [r.area for r in self.roads])

    @cached_property
    def graph(self):
        from parkpilot.roadgraph import RoadGraph
        return RoadGraph.from_scene(self)

    def slot(self, slot_id: int) -> Slot:
        return self.slots[slot_id]

    def info(self, slot: Slot) -> SlotInfo:
        """Label, kind, layout and entry of a slot of this scene."""
        if self.slot_info and 0 <= slot.id < len(self.slot_info):
            return self.slot_info[slot.id]
        return SlotInfo(f"{slot.row}{slot.index}", "regular", "perpendicular", slot.yaw)

    def marking_lines(self, slot: Slot) -> list[np.ndarray]:
        """Painted edges of a slot, each (2, 2): every side but the one it is entered from (the aisle
        side: an angled slot's short end, a parallel slot's long side)."""
        c = slot.corners()                  # front-left, rear-left, rear-right, front-right
        edges = [c[[1, 0]], c[[0, 3]], c[[3, 2]], c[[2, 1]]]
        yaw = self.info(slot).entry_yaw
        d = np.array([math.cos(yaw), math.sin(yaw)])
        open_side = int(np.argmin([float(np.dot(e.mean(0), d)) for e in edges]))
        return [e for i, e in enumerate(edges) if i != open_side]

    def slot_by_label(self, label: str) -> Slot | None:
        return next((s for s in self.slots if self.info(s).label == label), None)

    def wall_lines(self) -> list[np.ndarray]:
        """Lot boundary with the entrance gaps cut out, as polylines (each (N, 2))."""
        ring = LineString(np.vstack([self.boundary, self.boundary[:1]]))
        for e in self.entrances:
            ring = ring.difference(Point(e.position).buffer(0.5 * e.width))
        return _lines_of(ring)

    def curb_lines(self) -> list[np.ndarray]:
        """Road edges outside the lot: the curbs a car leaving the road would hit."""
        if not self.roads:
            return []
        roads = shapely.union_all([r.area for r in self.roads])
        edges = roads.boundary.difference(self.lot_polygon.buffer(0.05))
        return _lines_of(edges)

    def bounds(self) -> tuple[float, float, float, float]:
        return self.drivable.bounds

    def summary(self) -> dict:
        road_len = sum(r.line.length for r in self.roads)
        return {
            "name": self.name,
            "file": self.source,
            "sha256": self.sha256,
            "slots": len(self.slots),
            "rows": len(self.rows),
            "aisles": len(self.aisles),
            "entrances": len(self.entrances),
            "roads": len(self.roads),
            "pillars": len(self.pillars),
            "islands": len(self.islands),
            "road_length_m": round(road_len, 2),
            "aisle_length_m": round(sum(a.line.length for a in self.aisles), 2),
            "lot_area_m2": round(self.lot_polygon.area, 2),
            "reachable_slots": len(self.slots),
            "layouts": _counts(self.info(s).layout for s in self.slots),
            "kinds": _counts(self.info(s).kind for s in self.slots),
            "one_way_lanes": sum(p.one_way for p in (*self.aisles, *self.roads)),
        }


def _counts(items) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in items:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def _lines_of(geom) -> list[np.ndarray]:
    if geom.is_empty:
        return []
    if isinstance(geom, LineString):
        return [np.asarray(geom.coords)]
    if isinstance(geom, MultiLineString):
        return [np.asarray(g.coords) for g in geom.geoms]
    return [np.asarray(g.coords) for g in getattr(geom, "geoms", []) if isinstance(g, LineString)]


# --- loading ----------------------------------------------------------------------------------------

class _Reader:
    """Typed access to a TOML table that records which keys were used, so unknown keys are errors."""

    def __init__(self, table: Any, path: str, source: str):
        if not isinstance(table, dict):
            raise SceneError(f"expected a table, got {_tname(table)}", source=source, field=path)
        self.t, self.path, self.source = table, path, source
        self.used: set[str] = set()

    def _f(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _get(self, key: str, default: Any):
        self.used.add(key)
        if key not in self.t:
            if default is _REQUIRED:
                raise SceneError("missing required field", source=self.source, field=self._f(key))
            return default
        return self.t[key]

    def str(self, key: str, default: Any = None) -> str:
        v = self._get(key, default)
        if not isinstance(v, str):
            raise SceneError(f"expected a string, got {_tname(v)}", source=self.source, field=self._f(key))
        return v

    def num(self, key: str, default: Any = None, *, positive: bool = False,
            bounds: tuple[float, float] | None = None, unit: str = "m") -> float:
        v = self._get(key, default)
        if not _isnum(v):
            raise SceneError(f"expected a finite number, got {_short(v) if _isnum_type(v) else _tname(v)}",
                             source=self.source, field=self._f(key))
        if positive and v <= 0:
            raise SceneError(f"must be positive, got {v}", source=self.source, field=self._f(key))
        if bounds is not None and not bounds[0] <= v <= bounds[1]:
            raise SceneError(f"expected {bounds[0]:g}..{bounds[1]:g} {unit}, got {v:g}", source=self.source,
                             field=self._f(key))
        return float(v)

    def int(self, key: str, default: Any = None, *, positive: bool = False, maximum: int | None = None) -> int:
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"expected an integer, got {_tname(v)}", source=self.source, field=self._f(key))
        if positive and v <= 0:
            raise SceneError(f"must be positive, got {v}", source=self.source, field=self._f(key))
        if maximum is not None and v > maximum:
            raise SceneError(f"at most {maximum}, got {v}", source=self.source, field=self._f(key))
        return v

    def bool(self, key: str, default: Any = None) -> bool:
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise SceneError(f"expected true or false, got {_tname(v)}", source=self.source, field=self._f(key))
        return v

    def choice(self, key: str, options: tuple[str, ...], default: Any = None) -> str:
        v = self.str(key, default)
        if v not in options:
            raise SceneError(f"expected one of {', '.join(options)}, got {_short(v)}", source=self.source,
                             field=self._f(key))
        return v

    def point(self, key: str, default: Any = None) -> tuple[float, float]:
        v = self._get(key, default)
        if not (isinstance(v, list) and len(v) == 2 and all(_isnum(c) for c in v)):
            raise SceneError(f"expected [x, y] in metres, got {_short(v)}", source=self.source,
                             field=self._f(key))
        if max(abs(v[0]), abs(v[1])) > MAX_COORD_M:
            raise SceneError(f"coordinates must lie within +-{MAX_COORD_M:g} m, got {_short(v)}",
                             source=self.source, field=self._f(key))
        return (float(v[0]), float(v[1]))

    def points(self, key: str, min_points: int) -> np.ndarray:
        v = self._get(key, _REQUIRED)
        ok = isinstance(v, list) and all(
            isinstance(p, list) and len(p) == 2 and all(_isnum(c) for c in p) for p in v)
        if not ok:
            raise SceneError("expected a list of [x, y] points", source=self.source, field=self._f(key))
        if len(v) < min_points:
            raise SceneError(f"expected at least {min_points} points, got {len(v)}",
                             source=self.source, field=self._f(key))
        if len(v) > MAX_POINTS:
            raise SceneError(f"at most {MAX_POINTS} points, got {len(v)}", source=self.source,
                             field=self._f(key))
        if any(abs(c) > MAX_COORD_M for p in v for c in p):
            raise SceneError(f"coordinates must lie within +-{MAX_COORD_M:g} m", source=self.source,
                             field=self._f(key))
        return np.asarray(v, dtype=float)

    def tables(self, key: str) -> list["_Reader"]:
        v = self._get(key, [])
        if not isinstance(v, list):
            raise SceneError(f"expected an array of tables ([[{self._f(key)}]]), got {_tname(v)}",
                             source=self.source, field=self._f(key))
        limit = MAX_ITEMS.get(key)
        if limit is not None and len(v) > limit:
            raise SceneError(f"at most {limit} entries, got {len(v)}", source=self.source, field=self._f(key))
        return [_Reader(item, f"{self._f(key)}[{i}]", self.source) for i, item in enumerate(v)]

    def sub(self, key: str) -> "_Reader":
        return _Reader(self._get(key, _REQUIRED), self._f(key), self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.t) - self.used)
        if unknown:
            raise SceneError(f"unknown field (expected one of: {', '.join(sorted(self.used))})",
                             source=self.source, field=self._f(unknown[0]))


_REQUIRED = object()


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _depth(v: Any, limit: int, level: int = 0) -> int:
    """Nesting depth of parsed TOML data, stopping once past `limit` (iterative: no recursion limit)."""
    deepest, stack = 0, [(v, 0)]
    while stack:
        item, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > limit:
            return deepest
        if isinstance(item, dict):
            stack.extend((x, d + 1) for x in item.values())
        elif isinstance(item, list):
            stack.extend((x, d + 1) for x in item)
    return deepest


def _isnum_type(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _isnum(v: Any) -> bool:
    """A finite number (an integer too large for a float is not: math.isfinite would overflow)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    if isinstance(v, int):
        return abs(v) <= 1e300
    return math.isfinite(v)


def _tname(v: Any) -> str:
    return {str: "a string", bool: "a boolean", int: "an integer", float: "a number", list: "a list",
            dict: "a table"}.get(type(v), type(v).__name__) if v is not None else "nothing"


def load_scene(path: str | Path) -> Scene:
    """Load and validate a scene file; raises SceneError naming the file and field on any problem."""
    p = Path(path)
    source = str(path)
    try:
        if p.exists() and not p.is_file():       # a FIFO would block, a device never end
            raise SceneError("not a regular file", source=source)
        if p.exists() and p.stat().st_size > MAX_FILE_BYTES:
            raise SceneError(f"larger than {MAX_FILE_BYTES // 1024} KiB; a scene file is far smaller",
                             source=source)
        text = p.read_text()
    except FileNotFoundError:
        raise SceneError("file not found", source=source) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"cannot read file ({exc})", source=source) from None
    return parse_scene(text, source)


def parse_scene(text: str, source: str = "<scene>", *, check_drivable: bool = True) -> Scene:
    """Parse and validate scene text. `check_drivable=False` skips only the footprint check
    (parkpilot/drivability.py), for tests that need a deliberately blocked lot; nothing else uses it."""
    if not isinstance(text, str):
        raise SceneError(f"expected scene text, got {type(text).__name__}", source=source)
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise SceneError(f"larger than {MAX_FILE_BYTES // 1024} KiB; a scene file is far smaller", source=source)
    # warnings of the geometry libraries (shapely, numpy) must not reach the user as extra lines: a
    # numeric one means the scene is degenerate and becomes the error; others are dropped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = _parse_scene(text, source, check_drivable)
    numeric = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    if numeric:
        raise SceneError(f"the geometry cannot be computed reliably ({str(numeric[0].message)[:80]})",
                         source=source)
    return scene


def _parse_scene(text: str, source: str, check_drivable: bool = True) -> Scene:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"not valid TOML ({str(exc)[:120]})", source=source) from None
    except RecursionError:
        raise SceneError(f"not valid TOML (nested deeper than {MAX_DEPTH} levels)", source=source) from None
    if _depth(data, MAX_DEPTH) > MAX_DEPTH:
        raise SceneError(f"tables and arrays nested deeper than {MAX_DEPTH} levels", source=source)
    root = _Reader(data, "", source)
    meta = root.sub("scene")
    name = meta.str("name", _REQUIRED)
    check_name(name, error=SceneError, source=source, field="scene.name")   # it becomes a file name
    version = meta.int("schema_version", _REQUIRED)
    if version != SCHEMA_VERSION:
        raise SceneError(f"unsupported schema_version {version} (this parkpilot reads {SCHEMA_VERSION})",
                         source=source, field="scene.schema_version")
    description = meta.str("description", "")
    meta.finish()

    lot = root.sub("lot")
    boundary = lot.points("boundary", 3)
    wall_height = lot.num("wall_height", 2.5, positive=True, bounds=HEIGHT_M)
    marking_width = lot.num("marking_width", 0.12, positive=True, bounds=MARKING_WIDTH_M)
    rows: list[Row] = []
    for r in lot.tables("rows"):
        rows.append(_row(r, source))
        r.finish()
        if sum(row.count for row in rows) > MAX_SLOTS:
            raise SceneError(f"at most {MAX_SLOTS} slots in all rows together", source=source,
                             field=f"{r.path}.count")
    aisles = []
    for a in lot.tables("aisles"):
        aisles.append(Polyline(a.str("name", _REQUIRED), a.points("points", 2),
                               a.num("width", _REQUIRED, positive=True, bounds=LANE_WIDTH_M), "aisle",
                               a.bool("one_way", False)))
        a.finish()
    pillars = []
    for i, pl in enumerate(lot.tables("pillars")):
        size = pl.point("size", _REQUIRED)
        if min(size) <= 0:
            raise SceneError(f"must be positive, got {list(size)}", source=source, field=f"{pl.path}.size")
        if not all(SIZE_M[0] <= v <= SIZE_M[1] for v in size):
            raise SceneError(f"expected sides of {SIZE_M[0]:g}..{SIZE_M[1]:g} m, got {list(size)}",
                             source=source, field=f"{pl.path}.size")
        pillars.append(Pillar(pl.str("name", f"pillar{i}"), pl.point("center", _REQUIRED), size,
                              math.radians(pl.num("yaw_deg", 0.0, bounds=ANGLE_DEG, unit="deg")),
                              pl.num("height", 3.0, positive=True, bounds=HEIGHT_M)))
        pl.finish()
    islands = []
    for i, isl in enumerate(lot.tables("islands")):
        islands.append(Island(isl.str("name", f"island{i}"), isl.points("polygon", 3),
                              isl.num("height", 0.15, positive=True, bounds=HEIGHT_M)))
        isl.finish()
    entrances = []
    for e in lot.tables("entrances"):
        entrances.append(Entrance(e.str("name", _REQUIRED), e.point("position", _REQUIRED),
                                  e.num("width", _REQUIRED, positive=True, bounds=LANE_WIDTH_M),
                                  e.str("road", _REQUIRED)))
        e.finish()
    lot.finish()
    roads = []
    for rd in root.tables("roads"):
        roads.append(Polyline(rd.str("name", _REQUIRED), rd.points("points", 2),
                              rd.num("width", _REQUIRED, positive=True, bounds=LANE_WIDTH_M), "road",
                              rd.bool("one_way", False)))
        rd.finish()
    root.finish()

    slots, info = _slots(rows)
    scene = Scene(name, source, text, boundary, wall_height, tuple(rows), tuple(slots), tuple(aisles),
                  tuple(roads), tuple(pillars), tuple(islands), tuple(entrances), description,
                  marking_width, slot_info=tuple(info))
    validate_geometry(scene, check_drivable=check_drivable)
    return scene


def _row(r: _Reader, source: str) -> Row:
    """One [[lot.rows]] table (see the module docstring for the layouts)."""
    heading = math.radians(r.num("heading_deg", _REQUIRED, bounds=ANGLE_DEG, unit="deg"))
    along_deg = r.num("along_deg", math.degrees(heading) + 90.0, bounds=ANGLE_DEG, unit="deg")
    markings = r.str("markings", "lines")
    if markings not in ("lines", "none"):
        raise SceneError(f"expected 'lines' or 'none', got {markings!r}", source=source,
                         field=f"{r.path}.markings")
    name = r.str("name", _REQUIRED)
    first = r.point("first_center", _REQUIRED)
    count = r.int("count", _REQUIRED, positive=True, maximum=MAX_SLOTS)
    width = r.num("slot_width", _REQUIRED, positive=True, bounds=SLOT_WIDTH_M)
    length = r.num("slot_length", _REQUIRED, positive=True, bounds=SLOT_LENGTH_M)
    angle_deg = r.num("angle_deg", 90.0, unit="deg")
    if angle_deg != 0.0 and not SLOT_ANGLE_DEG[0] <= angle_deg <= SLOT_ANGLE_DEG[1]:
        raise SceneError(f"expected 0 (parallel) or {SLOT_ANGLE_DEG[0]:g}..{SLOT_ANGLE_DEG[1]:g} deg "
                         f"(90: perpendicular), got {angle_deg:g}", source=source, field=f"{r.path}.angle_deg")
    angle = math.pi / 2 if angle_deg == 90.0 else math.radians(angle_deg)
    # Slots of a row lie side by side: centres a slot's width apart across their axes, which along the
    # aisle is width / sin(angle) (a slot's length for parallel slots). A larger stall leaves gaps.
    least = length if angle == 0.0 else width / math.sin(angle)
    stall = None
    if "stall_width" in r.t:
        stall = r.num("stall_width", _REQUIRED, positive=True, bounds=(SLOT_WIDTH_M[0], SLOT_LENGTH_M[1] + 10.0))
        if stall < least - 1e-6:
            raise SceneError(f"expected at least {least:.3g} m (slots of {width:g} m at {angle_deg:g} deg would "
                             f"overlap), got {stall:g}", source=source, field=f"{r.path}.stall_width")
    elif angle != math.pi / 2:
        stall = least
    r.used.add("stall_width")
    kind = r.choice("kind", SLOT_KINDS, "regular")
    kinds = [kind] * count
    per_slot = r._get("slot_kinds", {})
    if not isinstance(per_slot, dict):
        raise SceneError(f"expected a table of slot index = kind, got {_tname(per_slot)}", source=source,
                         field=f"{r.path}.slot_kinds")
    for key, value in per_slot.items():
        f = f"{r.path}.slot_kinds.{key}"
        if not (key.isascii() and key.isdigit() and int(key) < count):
            raise SceneError(f"expected a slot index 0..{count - 1}, got {_short(key)}", source=source, field=f)
        if value not in SLOT_KINDS:
            raise SceneError(f"expected one of {', '.join(SLOT_KINDS)}, got {_short(value)}", source=source,
                             field=f)
        kinds[int(key)] = value
    park = r.choice("park", PARK_MODES, "") if "park" in r.t else None
    r.used.add("park")
    return Row(name, first, heading, math.radians(along_deg), count, width, length, markings, angle, stall,
               tuple(kinds), park)


def _slots(rows: list[Row]) -> tuple[list[Slot], list[SlotInfo]]:
    """The slots of every row, in row order, and what a Slot does not carry (SlotInfo)."""
    slots, info = [], []
    for row in rows:
        yaw = wrap_angle(row.axis) if row.layout != "perpendicular" else row.heading
        spacing = row.slot_width if row.stall is None else row.stall
        step = np.array([math.cos(row.along), math.sin(row.along)]) * spacing
        entry = row.heading if row.layout == "parallel" else yaw     # parallel: in from the long side
        for k in range(row.count):
            cx, cy = np.asarray(row.first_center) + k * step
            slots.append(Slot(len(slots), row.name, k, float(cx), float(cy), yaw, row.slot_width,
                              row.slot_length))
            info.append(SlotInfo(f"{row.name}{k}", row.kinds[k] if row.kinds else "regular", row.layout, entry,
                                 row.park))
    return slots, info


def validate_geometry(scene: Scene, *, check_drivable: bool = True) -> None:
    """Checks beyond the schema: overlaps, containment, entrances on roads, reachability, and (unless
    `check_drivable` is False) that a car fits along every aisle and road and into every slot."""
    src = scene.source
    for kind, items in (("lot.rows", scene.rows), ("lot.aisles", scene.aisles), ("roads", scene.roads),
                        ("lot.entrances", scene.entrances), ("lot.pillars", scene.pillars)):
        seen: set[str] = set()
        for i, it in enumerate(items):
            if it.name in seen:
                raise SceneError(f"duplicate name {it.name!r}", source=src, field=f"{kind}[{i}].name")
            seen.add(it.name)
    labels: dict[str, int] = {}
    row_index = {r.name: i for i, r in enumerate(scene.rows)}
    for s in scene.slots:
        label = scene.info(s).label
        if label in labels:
            o = scene.slots[labels[label]]
            raise SceneError(f"slot label {label!r} is ambiguous: slot {s.index} of row {s.row!r} and slot "
                             f"{o.index} of row {o.row!r} both have it (rename a row)", source=src,
                             field=f"lot.rows[{row_index[s.row]}].name")
        labels[label] = s.id
    lot = scene.lot_polygon
    if not lot.is_valid or lot.area <= 0:
        raise SceneError("boundary polygon is self-intersecting or has no area", source=src,
                         field="lot.boundary")
    if not scene.slots:
        raise SceneError("a lot needs at least one row of slots", source=src, field="lot.rows")
    if not scene.aisles:
        raise SceneError("a lot needs at least one aisle", source=src, field="lot.aisles")
    if not scene.entrances:
        raise SceneError("a lot needs at least one entrance", source=src, field="lot.entrances")

    row_index = {r.name: i for i, r in enumerate(scene.rows)}
    polys = [Polygon(s.corners()) for s in scene.slots]
    tree = shapely.STRtree(polys)
    lot_in = lot.buffer(1e-6)
    for s, poly in zip(scene.slots, polys):
        f = f"lot.rows[{row_index[s.row]}]"
        if not lot_in.contains(poly):
            raise SceneError(f"slot {s.row}{s.index} lies (partly) outside the lot boundary", source=src,
                             field=f)
        for j in tree.query(poly):
            other = scene.slots[int(j)]
            if other.id != s.id and poly.intersection(polys[int(j)]).area > 1e-6:
                raise SceneError(f"slot {s.row}{s.index} overlaps slot {other.row}{other.index}",
                                 source=src, field=f)
    for i, pl in enumerate(scene.pillars):
        pp = Polygon(pl.corners())
        for j in tree.query(pp):
            if pp.intersection(polys[int(j)]).area > 1e-6:
                s = scene.slots[int(j)]
                raise SceneError(f"pillar {pl.name!r} overlaps slot {s.row}{s.index}", source=src,
                                 field=f"lot.pillars[{i}]")
        if not lot_in.contains(pp):
            raise SceneError(f"pillar {pl.name!r} lies outside the lot", source=src, field=f"lot.pillars[{i}]")
    for i, isl in enumerate(scene.islands):
        ip = Polygon(isl.polygon)
        if not ip.is_valid or ip.area <= 0:
            raise SceneError("island polygon is self-intersecting or has no area", source=src,
                             field=f"lot.islands[{i}].polygon")
        if not lot_in.contains(ip):
            raise SceneError(f"island {isl.name!r} lies outside the lot", source=src, field=f"lot.islands[{i}]")
        for j in tree.query(ip):
            if ip.intersection(polys[int(j)]).area > 1e-6:
                s = scene.slots[int(j)]
                raise SceneError(f"island {isl.name!r} overlaps slot {s.row}{s.index}", source=src,
                                 field=f"lot.islands[{i}]")
    for i, a in enumerate(scene.aisles):
        if not lot.buffer(0.5).contains(a.line):
            raise SceneError(f"aisle {a.name!r} leaves the lot", source=src, field=f"lot.aisles[{i}].points")
    roads = {r.name: r for r in scene.roads}
    for i, e in enumerate(scene.entrances):
        f = f"lot.entrances[{i}]"
        if e.road not in roads:
            raise SceneError(f"names road {e.road!r}, which the scene does not define "
                             f"(roads: {', '.join(roads) or 'none'})", source=src, field=f"{f}.road")
        road = roads[e.road]
        if road.line.distance(Point(e.position)) > 0.5 * road.width:
            raise SceneError(f"entrance {e.name!r} is not on road {e.road!r} "
                             f"({road.line.distance(Point(e.position)):.1f} m from its centre-line)",
                             source=src, field=f"{f}.position")
        if lot.exterior.distance(Point(e.position)) > 0.5:
            raise SceneError(f"entrance {e.name!r} is not on the lot boundary", source=src,
                             field=f"{f}.position")
    graph = scene.graph
    for s in scene.slots:
        if graph.slot_access(s) is None:
            raise SceneError(f"slot {s.row}{s.index} does not open onto any aisle", source=src,
                             field=f"lot.rows[{row_index[s.row]}]")
        if not graph.reachable_from_entrance(s):
            raise SceneError(f"slot {s.row}{s.index} is unreachable: its aisle is not connected to an "
                             f"entrance", source=src, field=f"lot.rows[{row_index[s.row]}]")
        if graph.one_way and not graph.reachable_with_the_flow(s):
            raise SceneError(f"slot {s.row}{s.index} is unreachable without driving against a one-way aisle "
                             f"or road", source=src, field=f"lot.rows[{row_index[s.row]}]")
    if check_drivable:
        from parkpilot.drivability import check_drivable as _check_drivable
        _check_drivable(scene)
