"""ExpertDriver: the scripted planner that generates demonstrations headlessly.

From the car's estimated pose (the EKF's EgoState, never ground truth) it plans (planning/): a route
along the road and aisle graph smoothed into a drivable path, a hand-over pose in the aisle and a
Reeds-Shepp manoeuvre into the target slot ending on a slow straight runway, all collision-checked
against the episode's parked cars and the scene's walls, curbs, pillars and islands. The MPC
PathTracker follows it (stops and shifts gear at cusps). Corrections, all from the EKF's pose:

- drift: off the path by more than a threshold, turned away from it by more than a heading limit, or
  closer to an obstacle than the plan's margin allowed for, it replans from where it is (the whole route
  while cruising, only the manoeuvre near the slot);
- cusps: standing at a cusp of the manoeuvre it plans the rest again (same direction off, no more
  cusps), so the error of one leg does not carry into the next;
- the final straight: entering it, it re-plans it as a gentle curve from the car's real pose onto the
  slot axis, tracked by a second MPC that weighs heading heavily (the acceptance bound is 1 deg).

A start from which no free path exists raises PlanningError (the episode runner records a planning
failure). The MPC is solved at 5 Hz (10 Hz on the final straight) and its plan used in between
(DecimatedTracker): that is what makes collection run many times faster than real time.

The plan is for the rear-axle centre; its goal puts the geometric centre on the slot centre, heading
along the slot (planning.goal_pose).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parkpilot.drivers.planning import FINAL, MANOEUVRE, ParkingPlanner, Plan, PlannerConfig, speed_profile
from parkpilot.drivers.planning.planner import final_approach
from parkpilot.drivers.planning.path import CRUISE_LOT, CRUISE_ROAD
from parkpilot.control import DecimatedTracker
from parkpilot.errors import PlanningError
from parkpilot.scene import Scene
from parkpilot.types import Command, EgoState, Gear, SensorBundle, Slot, VehicleParams


# Standing still this close to the end of the final straight (m) counts as parked (_maybe_unstall). A
# constant, not an ExpertConfig field: the expert's settings are part of collect's resolved configuration,
# and a new field would stop older run folders from resuming.
STALL_DONE_M = 0.15
# plan_status's first look along the path: 200 of the planner's 0.1 m points cover plan_ahead_m (8 m).
_AHEAD_POINTS = 200


@dataclass(frozen=True)
class ExpertConfig:
    park: str = "reverse"                       # reverse | forward | either
    replan_cross_track_m: float = 0.6           # while cruising
    replan_cross_track_manoeuvre_m: float = 0.35
    # Heading error and clearance are triggers too: a leg that drifts in heading at a small cross-track
    # error is on its way into something (the cross-track error grows only later, too late).
    replan_heading_deg: float = 8.0             # while cruising
    replan_heading_manoeuvre_deg: float = 6.0
    replan_clearance_fraction: float = 0.5      # the car's footprint has lost this much of the plan's margin
    max_replans: int = 6
    replan_cooldown_s: float = 2.0
    settle_sigma_m: float = 0.35                # plan once the EKF's position sigma is below this ...
    settle_timeout_s: float = 1.5               # ... or this long after its first estimate
    hold_brake: float = 1.0
    mpc_time_budget_ms: float = math.inf        # in simulation the world waits for the controller
    mpc_solve_period_s: float = 0.2             # re-solve the MPC this often; in between act on its plan
    mpc_solve_period_final_s: float = 0.1       # ... on the final straight into the slot
    reanchor_final: bool = True                 # re-plan the final straight from the car's pose
    stall_s: float = 4.0                        # standing still this long (not done): re-plan from here
    max_stall_replans: int = 4
    replan_at_cusps: bool = True                # standing at a cusp, re-plan the rest from the car's pose
    cusp_replan_slack_m: float = 3.0            # ... if it is at most this much longer than what is left
    # The final straight is tracked by an MPC that weighs heading far more (parking accuracy is judged
    # to 1 deg; a default-weighted MPC trades a degree of heading for a centimetre of lateral offset).
    final_heading_weight: float = 150.0
    planner: PlannerConfig | None = None        # None: PlannerConfig(park=park)


class ExpertDriver:
    """Implements the Driver protocol (loop.py). Exposes `done`, `path_world`, `plan`, `replans`."""

    name = "expert"
    role = "autonomy"
    plan_ahead_m = 8.0                          # how much of the path ahead the supervisor sweeps

    def __init__(self, scene: Scene, target: Slot, parked=(), params: VehicleParams | None = None,
                 config: ExpertConfig = ExpertConfig(), tracker=None, extra_obstacles=()):
        self.scene, self.target = scene, target
        self.params = params or VehicleParams()
        self.config = config
        pcfg = config.planner or PlannerConfig(park=config.park)
        self.planner = ParkingPlanner(scene, parked, self.params, pcfg, extra_obstacles)
        self.tracker = tracker if tracker is not None else _make_tracker(self.params, pcfg, config)
        self._main_tracker = self.tracker
        self._final_tracker = None if tracker is not None else _make_tracker(
            self.params, pcfg, config, heading_weight=config.final_heading_weight)
        self.plan: Plan | None = None
        self.plans: list[Plan] = []
        self.replans = 0
        self.replan_failures = 0
        self.done = False
        self.failure: PlanningError | None = None
        self.events: list[tuple[float, str]] = []
        self._t_first: float | None = None
        self._t_replan = -math.inf
        self._idx = 0
        self._reanchored: Plan | None = None
        self._cusp_seen = 0
        self._t_still: float | None = None
        self.stall_replans = 0

    @classmethod
    def for_episode(cls, scene: Scene, episode, params: VehicleParams | None = None,
                    config: ExpertConfig = ExpertConfig(), **kw) -> "ExpertDriver":
        return cls(scene, episode.target, episode.parked, params, config, **kw)

    # --- Driver protocol ----------------------------------------------------------------------------
    def act(self, ego: EgoState | None, bundle: SensorBundle | None = None) -> Command:
        if ego is None or self.failure is not None or self.done:
            return self._hold(ego)
        if self.plan is None:
            if self._t_first is None:
                self._t_first = ego.t
            if not self._settled(ego):
                return self._hold(ego)
            try:
                self._set_plan(self.planner.plan(ego.pose, self.target, ego.v), ego.t, "plan")
            except PlanningError as exc:
                self.failure = exc
                self.done = True
                self.events.append((ego.t, f"planning failure: {exc}"))
                raise
        if self.tracker.done:
            if abs(ego.v) < 0.05:
                self.done = True
            return self._hold(ego)
        self._maybe_replan(ego)
        self._maybe_unstall(ego)
        self._maybe_replan_at_cusp(ego)
        self._maybe_reanchor(ego)
        if isinstance(self.tracker, DecimatedTracker):
            final = int(self.plan.path.phase[min(self._idx, len(self.plan.path) - 1)]) == FINAL
            self.tracker.solve_period = (self.config.mpc_solve_period_final_s if final
                                         else self.config.mpc_solve_period_s)
        return self.tracker.step(ego)

    # --- for the supervisor -------------------------------------------------------------------------
    def plan_status(self, ego: EgoState):
        """The expert's plan is a path over the map (made from the EKF's pose, replanned as needed): it
        does not age like a model's 10 Hz trajectory, so it counts as current (plan_t = now) while it
        exists and no planning failure ended it. Its next `plan_ahead_m` in the ego frame feed the
        supervisor's emergency sweep; the MPC's status its watchdog."""
        from parkpilot.loop import PlanStatus, mpc_status_of
        if self.plan is None or self.failure is not None:
            return PlanStatus(None)
        path = self.plan.path
        i = min(self._idx, len(path) - 1)
        # The running length along a prefix is the same as along the whole rest of the path: sum up only
        # as much as reaches past plan_ahead_m (a long route has thousands of points).
        take = _AHEAD_POINTS
        while True:
            xy = path.xy[i:i + take]
            if len(xy) > 1:
                s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
                if s[-1] <= self.plan_ahead_m and i + take < len(path):
                    take *= 4
                    continue
                xy = xy[s <= self.plan_ahead_m]
            break
        points = ego.pose.inverse_transform_points(xy) if len(xy) else None
        return PlanStatus(ego.t, points, mpc_status_of(getattr(self.tracker, "last_status", "idle")))

    # --- state for plotting / the runner ------------------------------------------------------------
    @property
    def path_world(self) -> np.ndarray:
        """(N, 2) rear-axle path being followed (empty before the first plan)."""
        return self.plan.path.xy if self.plan is not None else np.zeros((0, 2))

    @property
    def phase(self) -> str:
        if self.plan is None:
            return "waiting"
        from parkpilot.drivers.planning.path import PHASE_NAMES
        return PHASE_NAMES[int(self.plan.path.phase[min(self._idx, len(self.plan.path) - 1)])]

    # --- internals ----------------------------------------------------------------------------------
    def _hold(self, ego: EgoState | None) -> Command:
        gear = ego.gear if ego is not None else Gear.P
        sw = ego.steering_wheel_angle if ego is not None else 0.0
        return Command(sw, 0.0, self.config.hold_brake, gear)

    def _settled(self, ego: EgoState) -> bool:
        if ego.t - self._t_first >= self.config.settle_timeout_s:
            return True
        cov, labels = ego.cov, ego.cov_labels
        if cov is None or not labels or "x" not in labels or "y" not in labels:
            return True
        ix, iy = labels.index("x"), labels.index("y")
        sigma = math.sqrt(max(cov[ix, ix], 0.0) + max(cov[iy, iy], 0.0))
        return sigma <= self.config.settle_sigma_m

    def _set_plan(self, plan: Plan, t: float, why: str) -> None:
        self.plan = plan
        self.plans.append(plan)
        self._idx = 0
        self.tracker.set_path(plan.path.xy, plan.speeds, plan.path.direction[:-1].astype(int))
        self.events.append((t, f"{why}: {plan.info.get('segments', '')} {plan.path.length:.1f} m, "
                               f"margin level {plan.info.get('margin_level')}"))

    def _maybe_unstall(self, ego: EgoState) -> None:
        """The tracker may settle into standing still short of its goal (an MPC optimum that will not
        move the car off-path any further): after `stall_s` at a standstill, plan again from here."""
        if self._t_still is None or abs(ego.v) >= 0.05:
            self._t_still = ego.t
            return
        if ego.t - self._t_still < self.config.stall_s or self.stall_replans >= self.config.max_stall_replans:
            return
        self._t_still = ego.t
        path = self.plan.path
        phase = int(path.phase[min(self._idx, len(path) - 1)])
        end = path.end_pose()
        short = math.hypot(ego.x - end.x, ego.y - end.y)
        if phase == FINAL and short <= STALL_DONE_M:
            # Held a few centimetres short of the goal on the straight into the slot: a wall or a pillar
            # right behind it, and the supervisor will not let the car any closer. That is parked; re-plans
            # from here would only wait in its emergency stop until the episode times out.
            self.done = True
            self.events.append((ego.t, f"stalled {short:.2f} m short of the goal: parked as far as it goes"))
            return
        self.stall_replans += 1
        try:
            if phase in (CRUISE_ROAD, CRUISE_LOT) and self._idx < self.plan.handover_index:
                new = self.planner.plan(ego.pose, self.target, 0.0)
            else:
                new = self.planner.plan_manoeuvre(ego.pose, self.target, 0.0,
                                                  park=self.plan.info.get("park"))
        except PlanningError as exc:
            self.events.append((ego.t, f"stalled, no re-plan: {exc}"))
            return
        if self._final_tracker is not None and self.tracker is self._final_tracker:
            self.tracker = self._main_tracker
        self._set_plan(new, ego.t, "stalled: re-plan")

    def _maybe_replan_at_cusp(self, ego: EgoState) -> None:
        """The car stands at a cusp of the manoeuvre: what it drove since the last stop left some error,
        so plan the rest again from where it is (same direction off, no more cusps than are left)."""
        fol = getattr(self.tracker, "follower", None)
        if not self.config.replan_at_cusps or fol is None or not fol.segments:
            return
        seg = fol.index
        if seg == self._cusp_seen or abs(ego.v) > 0.05:
            return
        self._cusp_seen = seg
        if seg == 0 or seg >= len(fol.segments):
            return
        path = self.plan.path
        cusps = path.cusps
        at = int(cusps[seg - 1]) + 1 if len(cusps) >= seg else self._idx
        phase = int(path.phase[min(at, len(path) - 1)])
        if phase != MANOEUVRE:
            return       # cruising: nothing to gain; the final straight: re-anchored instead
        left = sum(s_.length for s_ in fol.segments[seg:])
        direction = int(fol.segments[seg].direction)
        park = self.plan.info.get("park")
        try:
            new = self.planner.plan_manoeuvre(ego.pose, self.target, 0.0, first_direction=direction,
                                              max_cusps=len(fol.segments) - 1 - seg, park=park)
        except PlanningError:
            self.events.append((ego.t, "cusp: no re-plan, keeping the plan"))
            return
        if new.path.length > left + self.config.cusp_replan_slack_m:
            self.events.append((ego.t, f"cusp: re-plan {new.path.length:.1f} m > {left:.1f} m left, keeping the plan"))
            return
        self._set_plan(new, ego.t, "cusp re-plan")
        self._cusp_seen = 0

    def _maybe_reanchor(self, ego: EgoState) -> None:
        """Entering the final straight: re-plan it from where the car really is (see final_approach)."""
        if not self.config.reanchor_final or self._reanchored is self.plan:
            return
        path = self.plan.path
        final = np.flatnonzero(path.phase == FINAL)
        if not len(final) or self._idx < final[0]:
            return
        self._reanchored = self.plan
        direction = int(path.direction[final[0]])
        kmax = 1.0 / (self.params.min_turn_radius * 1.15)
        m = self.planner.config.margins[-1]
        new, why = None, "at the goal"
        for frac in (0.6, 0.8, 0.95):
            cand = final_approach(ego.pose, self.plan.goal, direction, converge_fraction=frac)
            if cand is None:
                break
            if np.max(np.abs(cand.curvature)) > kmax:
                why = "too far off the axis"
                continue
            if not self.planner._free_final(cand.poses, m):
                why = "not free"
                continue
            new = cand
            break
        if new is None:
            # Keep the planned straight, but track it with the heading-weighted MPC too.
            self.events.append((ego.t, f"final approach not re-anchored: {why}"))
            i = min(self._idx, len(path) - 2)
            new = path.slice(i, len(path) - 1)
        speeds = speed_profile(new, self.params, self.planner.config.speed, abs(ego.v))
        # Keep moving: no stop at the start of the new path.
        speeds[0] = direction * max(abs(ego.v), 0.1)
        plan = Plan(new, speeds, self.plan.goal, 0, self.plan.margin, dict(self.plan.info, reanchored=True))
        if self._final_tracker is not None:
            self.tracker = self._final_tracker
        self._set_plan(plan, ego.t, "final approach re-anchored")
        self._reanchored = plan

    def _maybe_replan(self, ego: EgoState) -> None:
        plan = self.plan
        path = plan.path
        # Where along the plan the car is (a window around the last index, so loops can't confuse it).
        lo, hi = self._search_window(path)
        self._idx = path.nearest(ego.x, ego.y, lo, hi, yaw=ego.yaw)
        phase = int(path.phase[self._idx])
        if phase == FINAL:
            return
        why = self._replan_reason(ego, phase)
        if why is None:
            return
        if self.replans >= self.config.max_replans or ego.t - self._t_replan < self.config.replan_cooldown_s:
            return
        self._t_replan = ego.t
        err = why
        try:
            if phase == MANOEUVRE or self._idx >= plan.handover_index:
                new = self.planner.plan_manoeuvre(ego.pose, self.target, ego.v, park=plan.info.get("park"))
            else:
                new = self.planner.plan(ego.pose, self.target, ego.v)
        except PlanningError as exc:
            self.replan_failures += 1
            self.events.append((ego.t, f"replan failed ({err}): {exc}"))
            return
        self.replans += 1
        self._set_plan(new, ego.t, f"replan ({err})")

    def _search_window(self, path) -> tuple[int, int]:
        """Where along the plan to look for the car: around the last index, and on a path with cusps within
        the move the tracker is on. The moves of a turn on the spot cover the same few metres of road,
        each with the car turned a little further: the nearest point of the next move would put the car
        tens of degrees off its path and trigger a replan."""
        lo, hi = max(self._idx - 20, 0), min(self._idx + 200, len(path))
        fol = getattr(self.tracker, "follower", None)
        cusps = path.cusps
        if fol is None or not len(cusps) or len(fol.segments) != len(cusps) + 1:
            return lo, hi
        a = int(cusps[fol.index - 1]) if fol.index > 0 else 0
        b = int(cusps[fol.index]) + 1 if fol.index < len(cusps) else len(path)
        lo, hi = max(lo, a), min(hi, b)
        return (lo, hi) if lo < hi else (a, b)

    def _replan_reason(self, ego: EgoState, phase: int) -> str | None:
        """Why the car should plan again from where it is (None: it need not): off the path by more
        than the cross-track limit, turned away from it by more than the heading limit, or closer to
        an obstacle than the plan allowed for (its margin, less `replan_clearance_fraction` of it)."""
        cfg = self.config
        cruising = phase in (CRUISE_ROAD, CRUISE_LOT)
        err = abs(self.tracker.cross_track_error)
        if err > (cfg.replan_cross_track_m if cruising else cfg.replan_cross_track_manoeuvre_m):
            return f"{err:.2f} m off"
        path = self.plan.path
        dyaw = abs(math.degrees(math.remainder(ego.yaw - float(path.yaw[self._idx]), 2 * math.pi)))
        if dyaw > (cfg.replan_heading_deg if cruising else cfg.replan_heading_manoeuvre_deg):
            return f"{dyaw:.1f} deg off"
        m = self.plan.margin
        keep = (1.0 - cfg.replan_clearance_fraction) * (m.cruise if cruising else m.manoeuvre)
        if keep > 0:
            # the car where it is, and where the plan has it (one query for both)
            i = self._idx
            here, planned = self.planner.checker.colliding(
                np.array([[ego.x, ego.y, ego.yaw], [path.xy[i, 0], path.xy[i, 1], path.yaw[i]]]), keep)
            if here and not planned:
                return f"clearance under {keep:.2f} m"
        return None


def _make_tracker(params: VehicleParams, pcfg: PlannerConfig, config: ExpertConfig,
                  heading_weight: float | None = None):
    import dataclasses
    from parkpilot.control import MpcConfig, MpcWeights, PathTracker, TrackerConfig
    from parkpilot.drivers.planning.speed import tracker_limits
    limits = tracker_limits(pcfg.speed)
    tcfg = TrackerConfig(speeds=limits)
    weights = MpcWeights()
    if heading_weight is not None:
        weights = dataclasses.replace(weights, heading=heading_weight)
    mcfg = MpcConfig(time_budget_ms=config.mpc_time_budget_ms, weights=weights)
    tracker = PathTracker(params, tcfg, mcfg)
    if config.mpc_solve_period_s > 0:
        return DecimatedTracker(tracker, min(config.mpc_solve_period_s, config.mpc_solve_period_final_s))
    return tracker

