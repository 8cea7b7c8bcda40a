"""Route guidance for the learned policy: the way along the roads and aisles from the car to its target
slot, as the next few points ahead of the car.

Why: the model is told the goal slot; on the long range (a start 50-300 m away on the ring road) the
straight line to it crosses kerbs and walls, and nothing else in the model's input says which way the
road goes (the expert plans with the whole map). A driver in an unfamiliar car park has a navigation
system for this. The guide is that system: it uses the map (the scene's road graph), the target slot
and the EKF pose, never ground truth.

The route is the expert's own (drivers/planning/route.directed_route: the way the car faces, to the
slot's access point and `extension_m` on along the aisle), with its turn-round rule: where the way
behind the car is TURN_ROUND_SAVING_M shorter, the route leads that way (the expert turns round). It is
planned once, then followed: the car's progress along it is found in a window around the last, so a
route that passes near itself is not short-cut, and it is planned again from the car when the car is
more than `reroute_m` off it (or had none), unless it is within `near_goal_m` of the slot. The dataset runs the same guide over each recording's EKF
poses, frame by frame, so training and driving see the same numbers.

    guide = RouteGuide.for_slot(scene, slot, params, GuideConfig(points=10, spacing_m=3.0))
    route = guide.ahead(x, y, yaw)     # -> RouteAhead(points (K, 2) world frame, left_m, ok)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.types import Slot, VehicleParams


@dataclass(frozen=True)
class GuideConfig:
    points: int = 10                  # route points handed to the model
    spacing_m: float = 3.0            # their spacing along the route, from the car's place on it
    reroute_m: float = 4.0            # further off the route than this: plan it again from the car
    window_back_m: float = 5.0        # progress is searched this far back ..
    window_ahead_m: float = 30.0      # .. and this far ahead of the last
    # within this of the slot the route is kept however far off it the car is: parking takes the car
    # off the aisle's centre-line into the slot, and a route planned from there would only go round again
    near_goal_m: float = 15.0

    def __post_init__(self):
        from parkpilot.errors import ConfigError
        if self.points < 1:
            raise ConfigError(f"must be >= 1, got {self.points}", field="points")
        for name in ("spacing_m", "reroute_m", "window_back_m", "window_ahead_m", "near_goal_m"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)}", field=name)


@dataclass(frozen=True)
class RouteAhead:
    points: np.ndarray                # (K, 2) world-frame points along the route ahead (the end repeats)
    left_m: float                     # route length still ahead of the car
    ok: bool                          # False: no route from here (points are the car's position)


class RouteGuide:
    """The route to one slot, followed from call to call (`ahead`); `reset` forgets it."""

    def __init__(self, graph, access, inside, goal_xy, config: GuideConfig = GuideConfig(),
                 extension_m: float = 14.0):
        self.graph, self.access, self.inside = graph, access, inside
        self.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        self.config, self.extension_m = config, extension_m
        self.reset()

    @classmethod
    def for_slot(cls, scene, slot: Slot, params: VehicleParams | None = None,
                 config: GuideConfig = GuideConfig()) -> "RouteGuide":
        """The guide the expert's routing would give (its corridor: the car's half-width + margin)."""
        from parkpilot.drivers.planning.route import Corridor, RouteConfig
        params = params or VehicleParams()
        route_cfg = RouteConfig()
        corridor = Corridor(scene, 0.5 * params.width, route_cfg.corridor_margin_m)
        return cls(scene.graph, scene.graph.slot_access(slot), corridor.inside, (slot.x, slot.y), config,
                   route_cfg.extension_m)

    def reset(self) -> None:
        self._pts: np.ndarray | None = None          # the route polyline (M, 2)
        self._cum: np.ndarray | None = None          # arc length at its vertices (M,)
        self._s = 0.0                                # the car's progress along it

    # --- planning --------------------------------------------------------------------------------
    def _plan(self, x: float, y: float, yaw: float) -> None:
        from parkpilot.drivers.planning.planner import TURN_ROUND_SAVING_M
        from parkpilot.drivers.planning.route import directed_route
        self.reset()
        if self.access is None:
            return
        ahead = directed_route(self.graph, Pose2(x, y, yaw), self.access, self.extension_m, self.inside)
        behind = directed_route(self.graph, Pose2(x, y, wrap_angle(yaw + math.pi)), self.access,
                                self.extension_m, self.inside)
        # the expert's turn-round rule (ParkingPlanner._turn_round), on graph distances
        if behind is not None and behind[1] + TURN_ROUND_SAVING_M < (ahead[1] if ahead is not None else math.inf):
            ahead = behind
        if ahead is None or len(ahead[0]) < 2:
            return
        pts = np.asarray(ahead[0], float)[:, :2]
        seg = np.hypot(*np.diff(pts, axis=0).T)
        keep = np.concatenate([[True], seg > 1e-6])
        pts = pts[keep]
        if len(pts) < 2:
            return
        self._pts = pts
        self._cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])

    def _project(self, x: float, y: float, lo: float, hi: float) -> tuple[float, float]:
        """(arc length, distance) of the nearest route point to (x, y) among segments overlapping [lo, hi]."""
        a, b, cum = self._pts[:-1], self._pts[1:], self._cum
        sel = np.flatnonzero((cum[1:] >= lo) & (cum[:-1] <= hi))
        if not len(sel):
            sel = np.arange(len(a))
        a, b = a[sel], b[sel]
        d = b - a
        L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
        t = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / L2, 0.0, 1.0)
        qx, qy = a[:, 0] + t * d[:, 0], a[:, 1] + t * d[:, 1]
        dist = np.hypot(qx - x, qy - y)
        k = int(np.argmin(dist))
        return float(cum[sel[k]] + t[k] * math.sqrt(L2[k])), float(dist[k])

    # --- every call ------------------------------------------------------------------------------
    def ahead(self, x: float, y: float, yaw: float) -> RouteAhead:
        c = self.config
        if self._pts is None:
            self._plan(x, y, yaw)
            fresh = True
        else:
            fresh = False
        if self._pts is not None:
            s, dist = self._project(x, y, self._s - c.window_back_m, self._s + c.window_ahead_m)
            near_goal = math.hypot(x - self.goal_xy[0], y - self.goal_xy[1]) < c.near_goal_m
            if dist > c.reroute_m and not fresh and not near_goal:
                self._plan(x, y, yaw)
                if self._pts is not None:
                    s, dist = self._project(x, y, 0.0, c.window_ahead_m)
        if self._pts is None:
            return RouteAhead(np.tile([x, y], (c.points, 1)), 0.0, False)
        self._s = max(s, 0.0)
        length = float(self._cum[-1])
        ss = np.minimum(self._s + c.spacing_m * np.arange(1, c.points + 1), length)
        pts = np.stack([np.interp(ss, self._cum, self._pts[:, 0]), np.interp(ss, self._cum, self._pts[:, 1])], -1)
        return RouteAhead(pts, max(length - self._s, 0.0), True)


def guide_track(guide: RouteGuide, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The guide run over a drive's poses (F, 3), in order, from a fresh start: -> points (F, K, 2) float32,
    info (F, 2) float32 [left_m, ok]."""
    guide.reset()
    K = guide.config.points
    points = np.zeros((len(poses), K, 2), np.float32)
    info = np.zeros((len(poses), 2), np.float32)
    for f, (x, y, yaw) in enumerate(np.asarray(poses, float)):
        r = guide.ahead(float(x), float(y), float(yaw))
        points[f], info[f] = r.points, (r.left_m, float(r.ok))
    return points, info


__all__ = ["GuideConfig", "RouteAhead", "RouteGuide", "guide_track"]
