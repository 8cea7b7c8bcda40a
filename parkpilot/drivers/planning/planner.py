"""The expert's planner: from the car's pose to its target slot.

1. Cruise: a directed route along the road/aisle graph to the slot's access point and a little past it,
   smoothed within the corridors (route.py). If the car starts too close to a corner to take it at its
   turning radius, a Reeds-Shepp join takes it onto the route a few metres on. A car that faces away
   from a much shorter way on behind it turns round on the spot first (a multi-point turn,
   turn_round.py) and joins the route the other way.
2. Manoeuvre: from a hand-over pose on the cruise path (many of them, every `handover_step_m` from
   `handover_back_m` before the access point to the end of the route, plus the car's own pose), a
   Reeds-Shepp path (every family, several turning radii) to a pre-goal pose, then a straight runway
   (several lengths) into the slot, reversing in by default. The goal is the rear-axle pose that puts
   the car's geometric centre on the slot centre, heading along the slot.
3. Selection: candidates are ranked by cost (distance driven + penalties for cusps and reversing, a
   bonus for a long straight runway) and collision-checked in that order with the car's footprint grown
   by a margin; the first free one wins. Margins are tried from generous to tight, so a tight slot
   still gets a path, and a generous margin is never given up for a slightly shorter path.

A car that starts closer to something than the margins (by a wall) is not blocked by it: the first
`start_grace_m` of a path from its own pose are checked with at most half its clearance there.

Parallel slots (scene.py, `angle_deg = 0`) are entered from the long side, where no straight runway
along the slot axis leads in from the aisle: their runways are short (PARALLEL_RUNWAYS_M), and besides
reversing straight onto the goal, a candidate may reverse in behind it and finish with a short straight
forward (mode "reverse_settle", the last move of the usual three-move parallel park). Other slots never
see these, so their plans are as before.

No free candidate at any margin raises PlanningError.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from parkpilot.drivers.planning import reeds_shepp as rs
import shapely

from parkpilot.drivers.planning.collision import CollisionChecker, footprint_corners
from parkpilot.drivers.planning.path import (CRUISE_LOT, CRUISE_ROAD, FINAL, MANOEUVRE, Path, concat,
                                             polyline_curvature, straight)
from parkpilot.drivers.planning.route import Corridor, RouteConfig, cruise_path, directed_route
from parkpilot.drivers.planning.turn_round import multi_point_turn
from parkpilot.drivers.planning.speed import SpeedConfig, speed_profile
from parkpilot.errors import PlanningError
from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.scene import Scene
from parkpilot.types import Slot, VehicleParams

PARK_MODES = ("reverse", "forward", "either")
SETTLE = "reverse_settle"        # parallel slots: reverse in behind the goal, then straight forward onto it
# Runways into a parallel slot, m: it leaves the car ~1 m to move along its axis, so the usual runways
# can't fit. A constant, not a PlannerConfig field: the planner's settings are part of collect's
# resolved configuration, and a new field would stop older run folders from resuming.
PARALLEL_RUNWAYS_M = (1.0, 0.7, 0.5)
# Turning round (_turn_round), constants for the same reason: a turn on the spot is planned only where the
# way on behind the car is this much shorter than the way it faces, m; and its radii, gentle first
# (x VehicleParams.min_turn_radius).
TURN_ROUND_SAVING_M = 30.0
TURN_ROUND_RADII = ((1.2, 0.0), (1.08, 4.0))       # (factor, extra cost in m)
TURN_ROUND_LEVEL_COST_M = 4.0                      # per margin level tighter than the first
JOIN_MAX_M = 35.0                                  # _join meets the route at most this far along it, m


@dataclass(frozen=True)
class Margins:
    cruise: float          # footprint growth while cruising, m
    manoeuvre: float       # ... along the Reeds-Shepp part
    final: float           # ... sideways on the straight into the slot
    final_lon: float       # ... lengthways there (the slot's ends are close to the car's)


@dataclass(frozen=True)
class PlannerConfig:
    park: str = "reverse"                                  # reverse-in, forward-in, or either
    # Turning radii as (factor x VehicleParams.min_turn_radius, extra cost in m). Near full lock the
    # MPC has no steering left to correct with, so tight radii cost extra.
    radii: tuple[tuple[float, float], ...] = ((1.35, 0.0), (1.6, 0.0), (1.2, 2.5), (1.08, 6.0))
    runways: tuple[float, ...] = (3.5, 3.0, 2.5, 2.0, 1.5, 1.0)   # straight final approach, m
    handover_step_m: float = 0.5
    coarse: tuple[float, int, int] = (1.0, 3, 4)           # first pass: hand-over step, radii, runways used
    handover_back_m: float = 10.0                          # hand-overs from this far before the access
    margins: tuple[Margins, ...] = (Margins(0.3, 0.25, 0.15, 0.05), Margins(0.2, 0.17, 0.10, 0.04),
                                    Margins(0.12, 0.1, 0.06, 0.03))
    cusp_penalty_m: float = 4.0
    reverse_weight: float = 0.3                            # extra cost per metre reversed
    runway_bonus: float = 1.5                              # cost saved per metre of runway
    max_checks: int = 500                                  # collision checks per margin level
    step_m: float = 0.1                                    # manoeuvre sampling
    start_join_radius_factor: float = 1.1                  # the start curvature the route may need
    max_manoeuvre_m: float = 60.0
    # A car that starts closer to something than the margins (a start by a wall) is not blocked by it:
    # along the first `start_grace_m` of a path from its pose the margin is at most half its clearance.
    start_grace_m: float = 1.5
    route: RouteConfig = field(default_factory=RouteConfig)
    speed: SpeedConfig = field(default_factory=SpeedConfig)

    def __post_init__(self):
        if self.park not in PARK_MODES:
            raise ValueError(f"PlannerConfig.park must be one of {PARK_MODES}, got {self.park!r}")


@dataclass
class Plan:
    path: Path
    speeds: np.ndarray               # (N,) signed m/s
    goal: Pose2                      # rear-axle pose at the end
    handover_index: int              # first point of the manoeuvre
    margin: Margins
    info: dict

    @property
    def xy(self) -> np.ndarray:
        return self.path.xy


def goal_pose(slot: Slot, params: VehicleParams, direction: str) -> Pose2:
    """Rear-axle pose with the car's centre on the slot centre; nose in (`forward`) or tail in
    (`reverse`)."""
    yaw = slot.yaw if direction == "forward" else wrap_angle(slot.yaw + math.pi)   # (SETTLE: as reverse)
    off = params.center_offset
    return Pose2(slot.x - off * math.cos(yaw), slot.y - off * math.sin(yaw), yaw)


@dataclass(order=True)
class _Cand:
    cost: float
    k: int                                          # tie-break (stable order)
    handover: int = field(compare=False)            # index on the cruise path (-1: the car's pose)
    rs: rs.RsCandidate = field(compare=False)
    runway: float = field(compare=False)
    park: str = field(compare=False)


class ParkingPlanner:
    def __init__(self, scene: Scene, parked, params: VehicleParams | None = None,
                 config: PlannerConfig = PlannerConfig(), extra_obstacles=()):
        self.scene = scene
        self.params = params or VehicleParams()
        self.config = config
        self.checker = CollisionChecker(scene, tuple(parked), self.params, list(extra_obstacles))
        self.corridor = Corridor(scene, 0.5 * self.params.width, config.route.corridor_margin_m)

    # --- public -------------------------------------------------------------------------------------
    def plan(self, start: Pose2, target: Slot, v_start: float = 0.0) -> Plan:
        """Full plan: cruise to a hand-over pose, then the manoeuvre into the slot."""
        t0 = time.perf_counter()
        self._set_start(start)
        access = self.scene.graph.slot_access(target)
        if access is None:
            raise PlanningError(f"slot {target.row}{target.index} opens onto no aisle", field="target_slot")
        turned = self._turn_round(start, access)
        cruise, s_access = turned or self._cruise(start, access)
        try:
            plan = self._search(start, target, cruise, s_access, v_start)
        except PlanningError:
            if turned is None:
                raise
            # no manoeuvre from the turned route: the way the car faces, however long
            cruise, s_access = self._cruise(start, access)
            plan = self._search(start, target, cruise, s_access, v_start)
        plan.info["turned_round"] = turned is not None
        plan.info["plan_s"] = time.perf_counter() - t0
        plan.info["route_m"] = cruise.length if cruise is not None else 0.0
        return plan

    def plan_manoeuvre(self, start: Pose2, target: Slot, v_start: float = 0.0, *,
                       first_direction: int | None = None, max_cusps: int | None = None,
                       park: str | None = None) -> Plan:
        """Only the manoeuvre, straight from the car's pose (replanning near the slot). The options
        restrict the candidates: the direction it must set off in, the most cusps it may have (the
        runway's start counts), reverse- or forward-in."""
        t0 = time.perf_counter()
        self._set_start(start)
        limits = {"first_direction": first_direction, "max_cusps": max_cusps, "park": park}
        plan = self._search(start, target, None, 0.0, v_start, limits)
        plan.info["plan_s"] = time.perf_counter() - t0
        return plan

    # --- collision checks that know where the car starts --------------------------------------------
    def _set_start(self, start: Pose2) -> None:
        self._start = start
        self._start_clear = float(self.checker.clearance(np.array([[start.x, start.y, start.yaw]]))[0])

    def _hits(self, poses: np.ndarray, margin: float) -> np.ndarray:
        """checker.colliding, except that a path leaving from the car's pose is checked with at most
        half the car's clearance there along its first `start_grace_m` (see PlannerConfig)."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        start = getattr(self, "_start", None)
        m0 = 0.5 * getattr(self, "_start_clear", math.inf)
        if (start is None or m0 >= margin or not len(poses)
                or math.hypot(poses[0, 0] - start.x, poses[0, 1] - start.y) > 0.01):
            return self.checker.colliding(poses, margin)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
        near = s <= self.config.start_grace_m
        out = np.zeros(len(poses), dtype=bool)
        out[near] = self.checker.colliding(poses[near], m0)
        if (~near).any():
            out[~near] = self.checker.colliding(poses[~near], margin)
        return out

    def _free(self, poses: np.ndarray, margin: float) -> bool:
        return not self._hits(poses, margin).any()

    # --- cruise ---------------------------------------------------------------------------------------
    def _cruise(self, start: Pose2, access) -> tuple[Path | None, float]:
        """The cruise path the way the car faces and the arc length of the access point on it. A car that
        starts too close to a corner to take it (the smoothed route would need more than full lock, or clips
        a curb) first backs up straight a little; failing that, a Reeds-Shepp join takes it onto the route.
        (A car facing away from a much shorter way on turns round instead: _turn_round.)"""
        route = cruise_path(self.scene, start, access, self.corridor, self.config.route)
        if route is None:
            return None, 0.0
        if self._start_ok(route.path):
            return route.path, route.s_access
        margin = self.config.margins[-1].cruise
        for back in (1.5, 3.0, 4.5, 6.0):
            rev = straight(start, back, -1, 0.1, CRUISE_LOT)
            if not self._free(rev.poses, margin):
                break
            pose = rev.end_pose()
            r2 = cruise_path(self.scene, pose, access, self.corridor, self.config.route)
            if r2 is None or not self._start_ok(r2.path):
                continue
            rev = self._phase_by_place(rev)
            path = concat([rev, r2.path])
            return path, r2.s_access + (path.length - r2.path.length)
        # no free join: drive the route as well as the car can; the tracker will cut what it must
        path = self._join(route.path, start) or route.path
        return path, route.s_access + (path.length - route.path.length)

    def _start_ok(self, path: Path) -> bool:
        kmax = 1.0 / (self.params.min_turn_radius * self.config.start_join_radius_factor)
        near = path.s <= 20.0
        if np.any(np.abs(path.curvature[near]) > kmax):
            return False
        return self._free(path.poses[near], self.config.margins[-1].cruise)

    def _phase_by_place(self, p: Path) -> Path:
        inside = self.corridor.in_lot(p.xy)
        return Path(p.xy, p.yaw, p.direction, p.curvature, np.where(inside, CRUISE_LOT, CRUISE_ROAD).astype(np.int8))

    def _turn_round(self, start: Pose2, access) -> tuple[Path, float] | None:
        """A car facing away from its route (the way on behind it is TURN_ROUND_SAVING_M shorter than the
        way it faces, or the only one): a multi-point turn on the spot (turn_round.py), then a Reeds-Shepp
        join onto the route the other way. Of the turns that fit (every margin level, radius and side),
        the cheapest: its length, its stops, and a cost for each tighter margin and radius. None where the
        way it faces is about as short, no route leads the other way (a one-way lane), or no turn fits (the
        car then takes the way it faces, however long)."""
        cfg = self.config
        graph, ext, inside = self.scene.graph, cfg.route.extension_m, self.corridor.inside
        flipped = Pose2(start.x, start.y, wrap_angle(start.yaw + math.pi))
        ahead = directed_route(graph, start, access, ext, inside)          # graph distances only: cheap
        behind = directed_route(graph, flipped, access, ext, inside)
        if behind is None or behind[1] + TURN_ROUND_SAVING_M >= (ahead[1] if ahead is not None else math.inf):
            return None
        back = cruise_path(self.scene, flipped, access, self.corridor, cfg.route)
        if back is None:
            return None
        target_yaw = float(back.path.yaw[back.path.index_at(3.0)])
        best = None
        for level, margin in enumerate(cfg.margins):
            for factor, radius_cost in TURN_ROUND_RADII:
                for side in (1, -1):
                    turn = multi_point_turn(start, target_yaw, self.params.min_turn_radius * factor,
                                            lambda p: self._hits(p, margin.cruise), side, step=cfg.step_m,
                                            phase=CRUISE_LOT)
                    if turn is None:
                        continue
                    # a cost no join can undercut (it meets the route at most JOIN_MAX_M along): skip the
                    # costly join search for a turn that cannot win
                    floor = (turn.length + back.path.length - JOIN_MAX_M - 0.1 + cfg.cusp_penalty_m * len(turn.cusps)
                             + TURN_ROUND_LEVEL_COST_M * level + radius_cost)
                    if best is not None and floor >= best[0]:
                        continue
                    join = self._join(back.path, turn.end_pose())
                    if join is None:
                        continue
                    path = concat([self._phase_by_place(turn), join])
                    # every stop costs (the wheel swings across at a standstill), and so do a tighter
                    # margin and radius: a turn in fewer moves is worth some of both
                    cost = (path.length + cfg.cusp_penalty_m * len(path.cusps) + TURN_ROUND_LEVEL_COST_M * level
                            + radius_cost)
                    if best is None or cost < best[0]:
                        best = (cost, path)
        if best is None:
            return None
        path = best[1]
        return path, back.s_access + (path.length - back.path.length)

    def _join(self, path: Path, start: Pose2) -> Path | None:
        """The route `path` joined from `start` a little further on (6-35 m) with a Reeds-Shepp path: the
        cheapest free join, or None. For a car that starts too close to a corner to take it at its
        turning radius (the smoothed route would need more curvature near the start than the car has),
        and for one that has just turned round."""
        kmax = 1.0 / (self.params.min_turn_radius * self.config.start_join_radius_factor)
        s = path.s
        r = self.params.min_turn_radius * min(f for f, _ in self.config.radii)
        m = self.config.margins[-1].cruise
        best = None
        for s_join in np.arange(6.0, min(JOIN_MAX_M, s[-1]), 1.0):
            j = path.index_at(s_join)
            if np.any(np.abs(path.curvature[j:j + 40]) > kmax):
                continue
            goal = Pose2(float(path.xy[j, 0]), float(path.xy[j, 1]), float(path.yaw[j]))
            for cand in rs.candidates(start, goal, r):
                cost = cand.length + self.config.cusp_penalty_m * cand.n_cusps + 2.0 * cand.reverse_length
                if cand.first_direction < 0:
                    cost += self.config.cusp_penalty_m
                if best is not None and cost >= best[0]:
                    continue
                p = rs.sample(start, cand, 0.1, CRUISE_ROAD)
                if not rs.ends_at(p, goal) or not self._free(p.poses, m):
                    continue
                best = (cost, p, j)
        if best is None:
            return None
        _, p, j = best
        return concat([self._phase_by_place(p), path.slice(j, len(path) - 1)])

    # --- manoeuvre search ---------------------------------------------------------------------------
    def _search(self, start: Pose2, target: Slot, cruise: Path | None, s_access: float, v_start: float,
                limits: dict | None = None) -> Plan:
        """A coarse pass (fewer hand-overs, radii and runways) and, if it finds nothing, the full one."""
        cfg = self.config
        step, n_r, n_l = cfg.coarse
        passes = [(step, cfg.radii[:n_r], cfg.runways[:n_l]),
                  (cfg.handover_step_m, cfg.radii, cfg.runways)]
        err = None
        for k, (st, rf, rw) in enumerate(passes):
            try:
                plan = self._search_pass(start, target, cruise, s_access, v_start, st, rf, rw, limits or {})
                plan.info["pass"] = k
                return plan
            except PlanningError as e:
                err = e
        raise err

    def _search_pass(self, start: Pose2, target: Slot, cruise: Path | None, s_access: float, v_start: float,
                     handover_step: float, radius_table, runways, limits: dict) -> Plan:
        cfg, params = self.config, self.params
        # A row may say how cars park there (scene.py `park`: angled rows nose-in); it overrides the
        # expert's own setting. Rows without one (every row of the older scenes) leave it unchanged.
        park = limits.get("park") or self.scene.info(target).park or cfg.park
        modes = ("reverse", "forward") if park == "either" else (park,)
        parallel = self.scene.info(target).layout == "parallel"
        if parallel:
            runways = PARALLEL_RUNWAYS_M[:len(runways)]
            if "reverse" in modes:
                modes = modes + (SETTLE,)
        first_dir, max_cusps = limits.get("first_direction"), limits.get("max_cusps")
        goals = {m: goal_pose(target, params, m) for m in modes}
        radii = [(params.min_turn_radius * f, pen) for f, pen in radius_table]
        # Hand-over poses: indices on the cruise path (-1 = the car's own pose). Where one-way lanes
        # make the route go round (far longer than the way as the crow flies), a manoeuvre straight from
        # the car's pose would be a shortcut against the flow: the car's own pose is left out then.
        against_flow = False
        if self.scene.graph.one_way and cruise is not None and s_access > cfg.handover_back_m:
            access = self.scene.graph.slot_access(target)
            crow = math.hypot(access.x - start.x, access.y - start.y)
            against_flow = s_access > 1.5 * crow + cfg.handover_back_m
        handovers: list[tuple[int, Pose2, float]] = [] if against_flow else [(-1, start, 0.0)]
        if cruise is not None and len(cruise) > 1:
            s = cruise.s
            first_fwd = 0
            for s_h in np.arange(max(s_access - cfg.handover_back_m, handover_step), s[-1] + 1e-9,
                                 handover_step):
                i = cruise.index_at(s_h)
                if i <= first_fwd:
                    continue
                handovers.append((i, Pose2(float(cruise.xy[i, 0]), float(cruise.xy[i, 1]),
                                           float(cruise.yaw[i])), float(s[i])))
        moving = abs(v_start) > 0.1
        cands: list[_Cand] = []
        k = 0
        for h_idx, pose, s_h in handovers:
            # A hand-over on the cruise path arrives driving forward; the car's own pose arrives at
            # whatever it is doing.
            arrive = 1 if h_idx >= 0 else (int(np.sign(v_start)) if moving else 0)
            for mode, goal in goals.items():
                run_dir = _run_dir(mode)
                for L in runways:
                    pre = Pose2(goal.x - run_dir * L * math.cos(goal.yaw), goal.y - run_dir * L * math.sin(goal.yaw),
                                goal.yaw)
                    for r, tight in radii:
                        for c in rs.candidates(pose, pre, r):
                            if c.length > cfg.max_manoeuvre_m:
                                continue
                            cusps = c.n_cusps + (1 if c.last_direction != run_dir else 0)
                            if arrive != 0 and c.first_direction != arrive:
                                cusps += 1
                            if (max_cusps is not None and cusps > max_cusps) or (
                                    first_dir is not None and c.first_direction != first_dir):
                                continue
                            cost = (s_h + c.length + L + cfg.cusp_penalty_m * cusps
                                    + cfg.reverse_weight * (c.reverse_length + (L if run_dir < 0 else 0.0))
                                    - cfg.runway_bonus * L + tight)
                            cands.append(_Cand(cost, k, h_idx, c, L, mode))
                            k += 1
        cands.sort()
        checked = 0
        for level, margin in enumerate(cfg.margins):
            cruise_ok_upto = self._cruise_free_upto(cruise, margin)
            runway_cache: dict[tuple[str, float], Path | None] = {}
            checked = 0
            for cand in cands:
                if cand.handover >= 0 and cand.handover > cruise_ok_upto:
                    continue
                key = (cand.park, cand.runway)
                if key not in runway_cache:
                    runway_cache[key] = self._runway(goals[cand.park], cand.park, cand.runway, margin)
                runway = runway_cache[key]
                if runway is None:
                    continue
                start_pose = start if cand.handover < 0 else Pose2(
                    float(cruise.xy[cand.handover, 0]), float(cruise.xy[cand.handover, 1]),
                    float(cruise.yaw[cand.handover]))
                man = rs.sample(start_pose, cand.rs, cfg.step_m, MANOEUVRE)
                checked += 1
                if rs.ends_at(man, runway.start_pose()) and self._free(man.poses, margin.manoeuvre):
                    pieces = []
                    if cand.handover > 0:
                        pieces.append(cruise.slice(0, cand.handover))
                    pieces += [man, runway]
                    path = concat(pieces)
                    speeds = speed_profile(path, params, cfg.speed, v_start)
                    hand = 0 if cand.handover <= 0 else cand.handover
                    info = {"candidates": len(cands), "checked": checked, "margin_level": level,
                            "cost": cand.cost, "radius": cand.rs.radius, "runway": cand.runway,
                            "park": cand.park, "cusps": int(len(path.cusps)),
                            "manoeuvre_m": cand.rs.length + cand.runway,
                            "segments": "".join(f"{q.kind[0].upper()}{'+' if q.direction > 0 else '-'}"
                                                for q in cand.rs.segments)}
                    return Plan(path, speeds, goals[cand.park], hand, margin, info)
                if checked >= cfg.max_checks:
                    break
        raise PlanningError(f"no collision-free path into slot {target.row}{target.index} "
                            f"from ({start.x:.1f}, {start.y:.1f}, {math.degrees(start.yaw):.0f} deg): "
                            f"{len(cands)} candidates, none free at any margin", field="target_slot")

    def _cruise_free_upto(self, cruise: Path | None, margin: Margins) -> int:
        """Last index up to which the cruise path is collision-free (-1 if none / no cruise)."""
        if cruise is None:
            return -1
        hit = self._hits(cruise.poses, margin.cruise)
        if not hit.any():
            return len(cruise) - 1
        return int(np.argmax(hit)) - 1

    def _runway(self, goal: Pose2, mode: str, length: float, margin: Margins) -> Path | None:
        run_dir = _run_dir(mode)
        pre = Pose2(goal.x - run_dir * length * math.cos(goal.yaw), goal.y - run_dir * length * math.sin(goal.yaw),
                    goal.yaw)
        p = straight(pre, length, run_dir, self.config.step_m, FINAL)
        if self._free_final(p.poses, margin):
            return p
        return None

    def _free_final(self, poses: np.ndarray, margin: Margins) -> bool:
        """Footprint grown by `final` sideways and `final_lon` lengthways."""
        p = self.params
        lat, lon = margin.final, margin.final_lon
        grown = VehicleParams(length=p.length + 2 * lon, width=p.width + 2 * lat, wheelbase=p.wheelbase,
                              rear_overhang=p.rear_overhang + lon)
        polys = shapely.polygons(footprint_corners(poses, grown, 0.0))
        idx, _ = self.checker.tree.query(polys, predicate="intersects")
        return len(idx) == 0


def _run_dir(mode: str) -> int:
    """Direction of the straight runway onto the goal: back in for "reverse", forward otherwise."""
    return -1 if mode == "reverse" else 1


def final_approach(current: Pose2, goal: Pose2, direction: int, step: float = 0.05,
                   converge_fraction: float = 0.6) -> Path | None:
    """A gentle curve from the car's pose onto the slot axis, then straight to the goal: the last
    metres re-anchored on where the car really is, so the tracker follows a reference it is already on
    instead of snapping back to a line it drifted off. `direction` is the travel direction (-1 reversing
    in). Returns None if the car is (nearly) at the goal already."""
    rel = current.relative_to(goal)
    u_r = -direction * rel.x                        # distance still to go along the axis
    if u_r < 0.4:
        return None
    y_r = rel.y
    m_r = math.tan(rel.yaw) * (-direction)          # dy/du at the car
    u_c = u_r * (1.0 - converge_fraction)           # on the axis from here on
    n = max(int(math.ceil(u_r / step)), 2)
    u = np.linspace(u_r, 0.0, n + 1)
    L = u_r - u_c
    t = np.clip((u_r - u) / L, 0.0, 1.0)            # 0 at the car, 1 where the curve meets the axis
    h00 = 2 * t ** 3 - 3 * t ** 2 + 1
    h10 = t ** 3 - 2 * t ** 2 + t
    y = y_r * h00 + (-m_r * L) * h10                 # d/dt = -L d/du
    x = -direction * u
    xy_local = np.column_stack([x, y])
    xy = goal.transform_points(xy_local)
    d = np.gradient(xy_local, axis=0)                # direction of travel
    tang = np.arctan2(d[:, 1], d[:, 0])
    yaw_local = tang if direction > 0 else tang + math.pi
    yaw = (yaw_local + goal.yaw + math.pi) % (2 * math.pi) - math.pi
    curv = polyline_curvature(xy) * direction
    m = len(xy)
    return Path(xy, yaw, np.full(m, direction, np.int8), curv, np.full(m, FINAL, np.int8))
