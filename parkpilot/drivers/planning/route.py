"""The cruise part of the expert's path: a route along the road and aisle centre-lines from the car to
its target slot (and a little past it, where the parking manoeuvre may start), smoothed into a path the
car can drive.

Routing is directed: the car goes the way it faces (no U-turns at junctions or on the spot), so the
first edge is the one ahead of it and the edge it stands on is not used backwards. At a junction or a
corner the edge it stands on is the one it faces along (locate_along), not merely the nearest. On a
scene with one-way lines (RoadGraph.one_way) the search runs on the directed graph: a route never drives
an edge against its direction, and a car facing against a one-way edge gets no route (the planner then
plans from its pose alone).

Smoothing is a bounded least-squares problem on lateral offsets d_i from a reference line c_i (the
route, lightly pre-smoothed so it has normals n_i everywhere): the points p_i = c_i + d_i n_i minimise
bending (squared second and third differences, i.e. curvature and its rate) plus a little offset, with
each d_i bounded so that p_i stays inside the road/aisle corridor shrunk by the car's half-width and a
margin. The first two points are pinned to the car's pose, so the path starts where the car is,
pointing where it points. Corners come out as wide, clothoid-like turns that use the corridor's width;
`max_curvature` tells the caller whether the result is drivable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
import shapely
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.linalg import solveh_banded
from shapely.geometry import LineString, Point
from shapely.ops import substring

from parkpilot.drivers.planning.path import CRUISE_LOT, CRUISE_ROAD, Path, resample_polyline
from parkpilot.geometry import Pose2, angle_diff
from parkpilot.roadgraph import Location, RoadGraph
from parkpilot.scene import Scene


@dataclass(frozen=True)
class RouteConfig:
    grid_m: float = 0.5                  # spacing of the smoothing problem
    out_step_m: float = 0.25             # spacing of the returned path
    corridor_margin_m: float = 0.3       # the rear-axle line keeps half-width + this from corridor edges
    extension_m: float = 14.0            # route continues this far past the slot's access point
    lead_in_m: float = 3.0               # route points closer than this to the start are dropped
    w_curvature: float = 1.0
    w_jerk: float = 0.3                  # curvature-rate term
    w_offset: float = 0.002
    max_lateral_m: float = 6.0           # search range for the corridor bounds
    reference_sigma_m: float = 3.0       # Gaussian pre-smoothing of the route polyline
    rounds: int = 3                      # offset problems solved, each around the last result


@dataclass
class Route:
    """A smoothed route: the path (forward, cruise phases), the arc length along it of the slot's access
    point, and the raw graph polyline it came from."""

    path: Path
    s_access: float
    raw: np.ndarray
    max_curvature: float


class Corridor:
    """Where the rear-axle centre may be while cruising: roads and aisles, shrunk by the car's
    half-width and a margin."""

    def __init__(self, scene: Scene, half_width: float, margin: float):
        # Square caps: where two centre-lines meet at an end (an L-junction) the corner between them is
        # drivable too. Aisles are clipped to the lot (a square cap at a dead end would poke through
        # the wall).
        lot = scene.lot_polygon
        areas = [p.line.buffer(0.5 * p.width, cap_style="square", join_style="round") for p in scene.roads]
        areas += [p.line.buffer(0.5 * p.width, cap_style="square", join_style="round").intersection(lot)
                  for p in scene.aisles]
        union = shapely.union_all(areas)
        self.area = union
        self.free = union.buffer(-(half_width + margin))
        shapely.prepare(self.free)
        self.lot = scene.lot_polygon
        shapely.prepare(self.lot)

    def inside(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return shapely.contains_xy(self.free, xy[:, 0], xy[:, 1])

    def in_lot(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return shapely.contains_xy(self.lot, xy[:, 0], xy[:, 1])


# --- routing ----------------------------------------------------------------------------------------

def directed_route(graph: RoadGraph, pose: Pose2, access: Location, extension_m: float,
                   inside=None) -> tuple[np.ndarray, float] | None:
    """Polyline from the graph point nearest the car, going the way the car faces, to the slot's access
    point and `extension_m` beyond it (along the aisle in the direction of arrival, then straight on).
    Returns (points, arc length of the access point), or None if the access can't be reached without
    turning round. `inside(points) -> bool array` (e.g. Corridor.inside) cuts the extension where it
    leaves the drivable corridor."""
    loc = locate_along(graph, pose)
    if loc is None:
        return None
    g = graph.g
    u, v = loc.u, loc.v
    length = g.edges[u, v]["length"]
    line = LineString(graph.edge_coords(u, v))
    fwd = math.cos(angle_diff(pose.yaw, loc.yaw)) >= 0.0
    a_len = g.edges[access.u, access.v]["length"]
    if graph.one_way:
        return _directed_one_way(graph, loc, fwd, access, extension_m, inside)
    parts: list[np.ndarray]
    if {u, v} == {access.u, access.v}:
        s_a = access.s if (u, v) == (access.u, access.v) else length - access.s
        if (fwd and s_a >= loc.s - 1e-6) or (not fwd and s_a <= loc.s + 1e-6):
            parts = [np.asarray(substring(line, loc.s, s_a).coords)]
            arrive_towards = v if fwd else u              # direction of travel along the edge
            return _finish(graph, parts, access, arrive_towards, extension_m, inside)
    ahead = v if fwd else u
    first = np.asarray(substring(line, loc.s, length if fwd else 0.0).coords)
    view = nx.restricted_view(g, [], [(u, v)])
    try:
        dist, paths = nx.single_source_dijkstra(view, ahead, weight="length")
    except nx.NodeNotFound:
        return None
    best = None
    for nb, cb in ((access.u, access.s), (access.v, a_len - access.s)):
        if nb in dist and (best is None or dist[nb] + cb < best[0]):
            best = (dist[nb] + cb, nb)
    if best is None:
        return None
    return _via(graph, first, paths[best[1]], best[1], access, a_len, extension_m, inside)


def _via(graph: RoadGraph, first: np.ndarray, path_nodes: list, nb, access: Location, a_len: float,
         extension_m: float, inside) -> tuple[np.ndarray, float] | None:
    """The route: the rest of the start edge, the graph path to node nb, then onto the access edge."""
    parts = [first]
    for n0, n1 in zip(path_nodes[:-1], path_nodes[1:]):
        parts.append(graph.edge_coords(n0, n1))
    from_u = nb == access.u
    s_on = access.s if from_u else a_len - access.s
    a_oriented = LineString(graph.edge_coords(nb, access.v if from_u else access.u))
    parts.append(np.asarray(substring(a_oriented, 0.0, s_on).coords))
    return _finish(graph, parts, access, access.v if from_u else access.u, extension_m, inside)


def _directed_one_way(graph: RoadGraph, loc: Location, fwd: bool, access: Location, extension_m: float,
                      inside) -> tuple[np.ndarray, float] | None:
    """directed_route on a graph with one-way edges (the same steps, on graph.dg)."""
    g = graph.g
    u, v = loc.u, loc.v
    if not graph.allowed(*((u, v) if fwd else (v, u))):
        return None
    length = g.edges[u, v]["length"]
    line = LineString(graph.edge_coords(u, v))
    a_len = g.edges[access.u, access.v]["length"]
    if {u, v} == {access.u, access.v}:
        s_a = access.s if (u, v) == (access.u, access.v) else length - access.s
        if (fwd and s_a >= loc.s - 1e-6) or (not fwd and s_a <= loc.s + 1e-6):
            parts = [np.asarray(substring(line, loc.s, s_a).coords)]
            return _finish(graph, parts, access, v if fwd else u, extension_m, inside)
    ahead = v if fwd else u
    first = np.asarray(substring(line, loc.s, length if fwd else 0.0).coords)
    view = nx.restricted_view(graph.dg, [], [(u, v), (v, u)])
    try:
        dist, paths = nx.single_source_dijkstra(view, ahead, weight="length")
    except nx.NodeNotFound:
        return None
    best = None
    for nb, cb, ok in ((access.u, access.s, graph.allowed(access.u, access.v)),
                       (access.v, a_len - access.s, graph.allowed(access.v, access.u))):
        if ok and nb in dist and (best is None or dist[nb] + cb < best[0]):
            best = (dist[nb] + cb, nb)
    if best is None:
        return None
    return _via(graph, first, paths[best[1]], best[1], access, a_len, extension_m, inside)


def locate_along(graph: RoadGraph, pose: Pose2, tie_m: float = 1.0) -> Location | None:
    """The graph point the car is on, the way it faces: at a junction or a corner several edges are
    (nearly) as close as the nearest one, and the nearest alone may run across the car (a car at the
    corner of a road facing up its next leg, or at a T facing along the side street); among the edges
    within `tie_m` of the nearest, the one whose tangent is best aligned with the car's heading (either
    way along it) wins."""
    near = graph.locate_all((pose.x, pose.y), tie_m)
    if not near:
        return None
    # Alignment first; between edges about as well aligned (collinear pieces), the nearer.
    return max(near, key=lambda loc: abs(math.cos(angle_diff(pose.yaw, loc.yaw)))
               - 0.05 * math.hypot(loc.x - pose.x, loc.y - pose.y))


def _finish(graph: RoadGraph, parts: list[np.ndarray], access: Location, towards: int, extension_m: float,
            inside=None):
    pts = np.vstack([p for p in parts if len(p)])
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-3])
    pts = pts[keep]
    s_access = float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0
    # Extension: the rest of the access edge in the direction of travel, then straight on.
    other = access.u if towards == access.v else access.v
    line = LineString(graph.edge_coords(other, towards))
    s0 = line.project(Point(access.x, access.y))
    rest = min(extension_m, line.length - s0)
    ext = [np.asarray(substring(line, s0, s0 + rest).coords)[1:]] if rest > 1e-3 else []
    last = np.vstack([pts] + ext)
    left = extension_m - max(rest, 0.0)
    if left > 1e-3 and len(last) >= 2:
        d = last[-1] - last[-2]
        d = d / max(np.hypot(*d), 1e-9)
        ext.append(last[-1] + d * left)
    ext_pts = [np.atleast_2d(e) for e in ext if len(np.atleast_2d(e))]
    if ext_pts and inside is not None:
        e = resample_polyline(np.vstack([pts[-1:]] + ext_pts), 0.25)[1:]
        ok = inside(e)
        cut = int(np.argmin(ok)) if not ok.all() else len(e)
        ext_pts = [e[:cut]] if cut else []
    out = np.vstack([pts] + ext_pts)
    keep = np.concatenate([[True], np.hypot(*np.diff(out, axis=0).T) > 1e-3])
    return out[keep], s_access


# --- smoothing --------------------------------------------------------------------------------------

def smooth_route(raw: np.ndarray, start: Pose2, corridor: Corridor, config: RouteConfig = RouteConfig()
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Smooth a raw route polyline that begins near `start` into points every `config.grid_m`, pinned
    to the start pose. Returns (points (N, 2), lateral offsets of the last round (N,))."""
    h = config.grid_m
    raw = np.asarray(raw, dtype=float)
    heading = np.array([math.cos(start.yaw), math.sin(start.yaw)])
    p0 = np.array([start.x, start.y])
    # Drop the route's first few metres: the car joins the centre-line smoothly instead.
    s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
    lead = min(config.lead_in_m, 0.5 * s_raw[-1])
    rest = _cut(raw, s_raw, lead)
    ref = np.vstack([p0, p0 + heading * h, rest])
    c = resample_polyline(ref, h)
    n = len(c)
    if n < 4:
        return c, np.zeros(n)
    # A smooth reference first (a raw corner has no normal, and offsets along the fanned normals of a
    # tight corner can't open it into a wide turn), then a few rounds of offsets, each from the last
    # result resampled evenly.
    sigma = config.reference_sigma_m / h
    c = c.copy()
    c[2:] = np.column_stack([gaussian_filter1d(c[2:, 0], sigma, mode="nearest"),
                             gaussian_filter1d(c[2:, 1], sigma, mode="nearest")])
    d = np.zeros(len(c))
    for _ in range(config.rounds):
        c = resample_polyline(np.vstack([p0, p0 + heading * h, c[2:]]), h)
        c[0], c[1] = p0, p0 + heading * h
        t = np.gradient(c, axis=0)
        t /= np.maximum(np.hypot(*t.T), 1e-9)[:, None]
        nrm = np.column_stack([-t[:, 1], t[:, 0]])
        lo, hi = _bounds(c, nrm, corridor, config)
        eps = 1e-6
        lo[:2], hi[:2] = -eps, eps
        lo = np.minimum(lo, hi - 2 * eps)
        d = _solve_offsets(c, nrm, lo, hi, config)
        c = c + d[:, None] * nrm
    return c, d


def _diff_matrix(n: int, coeffs: tuple[float, ...]) -> sparse.csr_matrix:
    k = len(coeffs)
    return sparse.diags([np.full(n - k + 1, cf) for cf in coeffs], list(range(k)), shape=(n - k + 1, n),
                        format="csr")


def _solve_offsets(c: np.ndarray, nrm: np.ndarray, lo: np.ndarray, hi: np.ndarray, config: RouteConfig,
                   max_iter: int = 60) -> np.ndarray:
    """argmin_d  w_k |D2 p|^2 / h^4 + w_j |D3 p|^2 / h^6 + w_d |d|^2,  p = c + d n,  lo <= d <= hi.

    The Hessian is banded (bandwidth 3), so each solve is O(N); bounds are handled by an active set
    (active bounds held by a stiff penalty, released when their multiplier changes sign)."""
    n = len(c)
    h = config.grid_m
    H = sparse.identity(n, format="csr") * config.w_offset
    g = np.zeros(n)
    for coeffs, scale, w in (((1.0, -2.0, 1.0), h ** 2, config.w_curvature),
                             ((-1.0, 3.0, -3.0, 1.0), h ** 3, config.w_jerk)):
        D = _diff_matrix(n, coeffs) / scale
        for dim in (0, 1):
            A = D @ sparse.diags(nrm[:, dim])
            r = -(D @ c[:, dim])
            H = H + w * (A.T @ A)
            g = g + w * (A.T @ r)
    H = H.tocsr()
    u = 3
    ab = np.zeros((u + 1, n))
    for k in range(u + 1):
        ab[u - k, k:] = H.diagonal(k)
    big = 1e6 * max(float(ab[u].max()), 1.0)
    act_lo = np.zeros(n, bool)
    act_hi = np.zeros(n, bool)
    d = np.zeros(n)
    for _ in range(max_iter):
        m = ab.copy()
        act = act_lo | act_hi
        m[u] += big * act
        rhs = g + big * (act_lo * lo + act_hi * hi)
        d = solveh_banded(m, rhs, check_finite=False)
        new_lo = (act_lo & (d <= lo)) | (~act & (d < lo - 1e-6))
        new_hi = (act_hi & (d >= hi)) | (~act & (d > hi + 1e-6))
        if np.array_equal(new_lo, act_lo) and np.array_equal(new_hi, act_hi):
            break
        act_lo, act_hi = new_lo, new_hi
    return np.clip(d, lo, hi)


def _cut(raw: np.ndarray, s_raw: np.ndarray, s0: float) -> np.ndarray:
    """The part of a polyline from arc length s0 on."""
    if s0 <= 0:
        return raw
    i = int(np.searchsorted(s_raw, s0))
    if i >= len(raw):
        return raw[-1:]
    a, b_ = raw[i - 1], raw[i]
    f = (s0 - s_raw[i - 1]) / max(s_raw[i] - s_raw[i - 1], 1e-9)
    return np.vstack([a + f * (b_ - a), raw[i:]])


def _bounds(c: np.ndarray, nrm: np.ndarray, corridor: Corridor, config: RouteConfig):
    """Lateral range [lo, hi] around each reference point inside the corridor: the contiguous run of
    inside samples along the normal nearest to the reference point."""
    step = 0.1
    ts = np.arange(-config.max_lateral_m, config.max_lateral_m + 1e-9, step)
    pts = c[:, None, :] + ts[None, :, None] * nrm[:, None, :]
    inside = corridor.inside(pts.reshape(-1, 2)).reshape(len(c), len(ts))
    lo = np.zeros(len(c))
    hi = np.zeros(len(c))
    mid = len(ts) // 2
    for i in range(len(c)):
        row = inside[i]
        if not row.any():
            continue
        if row[mid]:
            j0 = mid
        else:
            idx = np.flatnonzero(row)
            j0 = int(idx[np.argmin(np.abs(idx - mid))])
        a = j0
        while a > 0 and row[a - 1]:
            a -= 1
        z = j0
        while z < len(ts) - 1 and row[z + 1]:
            z += 1
        lo[i], hi[i] = ts[a], ts[z]
    return lo, hi


def cruise_path(scene: Scene, start: Pose2, access: Location, corridor: Corridor,
                config: RouteConfig = RouteConfig()) -> Route | None:
    """Route + smoothing + phases, or None if no forward route exists."""
    found = directed_route(scene.graph, start, access, config.extension_m, corridor.inside)
    if found is None:
        return None
    raw, s_access_raw = found
    if len(raw) < 2:
        return None
    pts, _ = smooth_route(raw, start, corridor, config)
    # Finer, interpolated output.
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    m = max(int(math.ceil(s[-1] / config.out_step_m)), 1)
    from scipy.interpolate import CubicSpline
    keep = np.concatenate([[True], seg > 1e-6])
    spl = CubicSpline(s[keep], pts[keep], axis=0)
    ss = np.linspace(0.0, s[keep][-1], m + 1)
    xy = spl(ss)
    d1 = spl(ss, 1)
    d2 = spl(ss, 2)
    yaw = np.arctan2(d1[:, 1], d1[:, 0])
    speed2 = np.maximum(np.hypot(*d1.T), 1e-9)
    curv = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed2 ** 3
    phase = np.where(corridor.in_lot(xy), CRUISE_LOT, CRUISE_ROAD).astype(np.int8)
    path = Path(xy, yaw, np.ones(len(xy), np.int8), curv, phase)
    # The access point on the smoothed path: nearest point to it, searched around the raw arc length.
    ax, ay = _point_at(raw, s_access_raw)
    window = np.flatnonzero(np.abs(ss - s_access_raw) <= 15.0)
    if not len(window):
        window = np.arange(len(ss))
    i_acc = int(window[np.argmin(np.hypot(xy[window, 0] - ax, xy[window, 1] - ay))])
    return Route(path, float(path.s[i_acc]), raw, float(np.max(np.abs(curv[2:]))) if len(curv) > 2 else 0.0)


def _point_at(raw: np.ndarray, s: float) -> tuple[float, float]:
    p = LineString(raw).interpolate(s)
    return p.x, p.y


__all__ = ["RouteConfig", "Route", "Corridor", "directed_route", "smooth_route", "cruise_path"]
