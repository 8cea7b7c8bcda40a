"""MPC tracking controller: kinematic bicycle with steering and acceleration states, built once as a
CasADi NLP and solved every tick by a Gauss-Newton SQP (sqpmethod + qrqp), warm-started from the
previous plan shifted to the current time.

    state  x = [px, py, yaw, v, delta, a]    rear axle, in the car's frame at the time of the solve
    input  u = [delta_rate, jerk]
    cost   sum_k  lateral^2, heading^2, along-track^2 (path frame of the reference point), speed error^2,
                  a^2, delta^2, delta_rate^2, jerk^2, slack on the speed bounds
    bounds |delta| <= lock, |delta_rate| <= max_wheel_rate, a in [-max_decel, max_accel], |jerk|,
           v within the direction's range plus a margin (soft: the first steps are fixed by the current a)

The cost is a sum of squares, so the Gauss-Newton Hessian J'J is exact enough, always positive
semi-definite (qrqp needs that) and far cheaper than the exact Lagrangian Hessian: ~1 ms per solve.
The MPC itself knows nothing of gears; `Follower` (cusps, stops, shifts) tells it what to do each tick.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from parkpilot.control.cusps import first_direction, segment_directions
from parkpilot.control.follower import Directive, Follower, TrackerConfig
from parkpilot.control.longitudinal import LongitudinalConfig, LongitudinalMap
from parkpilot.control.reference import Window
from parkpilot.geometry import Pose2, wrap_angle
from parkpilot.types import Command, EgoState, Gear, Trajectory, VehicleParams

NX, NU = 6, 2
IX, IY, IYAW, IV, IDELTA, IA = range(NX)


@dataclass(frozen=True)
class MpcWeights:
    lateral: float = 40.0
    heading: float = 8.0
    along: float = 4.0
    speed: float = 2.0
    accel: float = 0.2
    wheel: float = 0.02
    wheel_rate: float = 1.0
    jerk: float = 0.1
    terminal: float = 3.0            # multiplier on the path errors of the last step
    slack: float = 1000.0            # on violations of the speed bounds


@dataclass(frozen=True)
class MpcConfig:
    horizon: int = 30                # steps; 30 x 0.1 s = 3 s, the model's trajectory length
    dt: float = 0.1                  # s per step
    control_period: float = 0.02     # s: expected tick (the measured one is used when available)
    weights: MpcWeights = field(default_factory=MpcWeights)
    max_accel: float = 1.5           # m/s^2, comfort limits (the car can do more)
    max_decel: float = 3.0
    max_jerk: float = 4.0            # m/s^3
    lock_fraction: float = 1.0       # of max_wheel_angle the plan may use (a full-lock path at 0.97
    #                                  costs 17 cm of cross-track; planners should keep the margin)
    speed_bound_margin: float = 0.3  # m/s the (soft) speed bounds lie beyond the reference's range
    solver: str = "sqpmethod"        # sqpmethod (Gauss-Newton SQP, qrqp) | ipopt
    fallback_solver: str = "ipopt"   # used when the first cannot be built
    max_iter: int = 8                # SQP iterations; warm-started, 1-3 are typical
    qp_max_iter: int = 200           # active-set iterations per QP: bounds the worst case (~5 ms)
    time_budget_ms: float = 15.0     # a later solve is not used (the tick would be late)
    max_reuse_ticks: int = 2         # after a failed/late solve, reuse the previous plan this often ...
    #                                  ... then brake fully until a solve succeeds
    solve_period: float = 0.0        # s; > 0: solve at most this often and act on the last plan between
    #                                  solves (headless data collection runs faster than real time)
    steer_lookahead: float | None = None     # s; None: the steering actuator's lag (steer_tau)
    throttle_lookahead: float | None = None  # s; None: the powertrain lag (throttle_tau)
    longitudinal: LongitudinalConfig = field(default_factory=LongitudinalConfig)


@dataclass
class MpcSolution:
    ok: bool
    status: str
    X: np.ndarray            # (N+1, NX)
    U: np.ndarray            # (N, NU)
    solve_ms: float                  # wall time
    cpu_ms: float = 0.0              # this thread's CPU time (excludes time the OS gave to others)
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None


class MpcSolver:
    """The NLP, built once; `solve` is one call into CasADi."""

    def __init__(self, params: VehicleParams, config: MpcConfig):
        self.p, self.cfg = params, config
        N = config.horizon
        self.N = N
        self._build()
        self.name = self._make_solver(config.solver)
        if self.name is None:
            self.name = self._make_solver(config.fallback_solver)
        if self.name is None:
            raise RuntimeError(f"no MPC solver available ({config.solver}, {config.fallback_solver})")
        self._bounds()
        self.solve(np.zeros(NX), np.zeros((4, N + 1)), (0.0, 1.0))    # first call allocates: do it now

    def _build(self) -> None:
        p, cfg, N = self.p, self.cfg, self.N
        w = cfg.weights
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)

        def f(x, u):
            return ca.vertcat(x[IV] * ca.cos(x[IYAW]), x[IV] * ca.sin(x[IYAW]),
                              x[IV] * ca.tan(x[IDELTA]) / p.wheelbase, x[IA], u[0], u[1])

        h = cfg.dt   # one RK4 step per interval: < 1 mm error at parking speeds and curvatures
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        F = ca.Function("F", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

        X = ca.SX.sym("X", NX, N + 1)
        U = ca.SX.sym("U", NU, N)
        S = ca.SX.sym("S", N)
        P = ca.SX.sym("P", NX + 4 * (N + 1) + 2)
        x0 = P[:NX]
        R = ca.reshape(P[NX:NX + 4 * (N + 1)], 4, N + 1)
        vlo, vhi = P[-2], P[-1]
        g = [X[:, 0] - x0]
        for k in range(N):
            g.append(X[:, k + 1] - F(X[:, k], U[:, k]))
        for k in range(N):
            g.append(X[IV, k + 1] - vlo + S[k])
            g.append(vhi - X[IV, k + 1] + S[k])
        res = []
        sq = math.sqrt
        for k in range(1, N + 1):
            xr, yr, pr, vr = R[0, k], R[1, k], R[2, k], R[3, k]
            dx, dy = X[IX, k] - xr, X[IY, k] - yr
            c, s = ca.cos(pr), ca.sin(pr)
            m = w.terminal if k == N else 1.0
            res += [sq(w.lateral * m) * (-s * dx + c * dy), sq(w.along * m) * (c * dx + s * dy),
                    sq(w.heading * m) * (X[IYAW, k] - pr), sq(w.speed) * (X[IV, k] - vr),
                    sq(w.accel) * X[IA, k], sq(w.wheel) * X[IDELTA, k]]
        for k in range(N):
            res += [sq(w.wheel_rate) * U[0, k], sq(w.jerk) * U[1, k], sq(w.slack) * S[k]]
        r = ca.vertcat(*res)
        self._w = ca.vertcat(ca.vec(X), ca.vec(U), S)
        self._g = ca.vertcat(*g)
        self._p = P
        self._r = r
        self.n_w = self._w.shape[0]
        self.n_g = self._g.shape[0]
        self.n_dyn = NX * (N + 1)
        self._nlp = {"x": self._w, "p": P, "f": 0.5 * ca.sumsqr(r), "g": self._g}

    def _make_solver(self, name: str) -> str | None:
        try:
            if name == "sqpmethod":
                J = ca.jacobian(self._r, self._w)
                lam_f = ca.SX.sym("lam_f")
                lam_g = ca.SX.sym("lam_g", self.n_g)
                hess = ca.Function("nlp_hess_l", [self._w, self._p, lam_f, lam_g],
                                   [lam_f * ca.mtimes(J.T, J)],
                                   ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
                opts = {"qpsol": "qrqp", "hess_lag": hess, "max_iter": self.cfg.max_iter,
                        "tol_pr": 1e-5, "tol_du": 1e-4, "min_step_size": 1e-8,
                        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                                          "error_on_fail": False, "max_iter": self.cfg.qp_max_iter},
                        "print_header": False, "print_iteration": False, "print_status": False,
                        "print_time": False, "error_on_fail": False}
            elif name == "ipopt":
                opts = {"print_time": False, "error_on_fail": False,
                        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 100, "tol": 1e-6}}
            else:
                return None
            self._solver = ca.nlpsol("mpc", name, self._nlp, opts)
            return name
        except RuntimeError:
            return None

    def _bounds(self) -> None:
        p, cfg, N = self.p, self.cfg, self.N
        lbx = np.full(self.n_w, -np.inf)
        ubx = np.full(self.n_w, np.inf)
        lock = p.max_wheel_angle * cfg.lock_fraction
        for k in range(1, N + 1):          # k = 0 is the measured state: it may lie outside
            lbx[NX * k + IDELTA], ubx[NX * k + IDELTA] = -lock, lock
            lbx[NX * k + IA], ubx[NX * k + IA] = -cfg.max_decel, cfg.max_accel
        off = NX * (N + 1)
        lbx[off:off + NU * N:NU], ubx[off:off + NU * N:NU] = -p.max_wheel_rate, p.max_wheel_rate
        lbx[off + 1:off + NU * N:NU], ubx[off + 1:off + NU * N:NU] = -cfg.max_jerk, cfg.max_jerk
        lbx[off + NU * N:] = 0.0
        lbg = np.zeros(self.n_g)
        ubg = np.zeros(self.n_g)
        ubg[self.n_dyn:] = np.inf
        self.lbx, self.ubx, self.lbg, self.ubg = lbx, ubx, lbg, ubg

    def solve(self, x0: np.ndarray, ref: np.ndarray, v_bounds: tuple[float, float],
              guess: tuple[np.ndarray, np.ndarray] | None = None,
              lam: tuple[np.ndarray, np.ndarray] | None = None) -> MpcSolution:
        """x0 (NX,); ref (4, N+1) rows x, y, yaw, v; guess (X (N+1, NX), U (N, NU))."""
        N = self.N
        if guess is None:
            X0 = np.zeros((N + 1, NX))
            X0[:, :4] = ref.T
            X0[:, IDELTA] = x0[IDELTA]
            X0[0] = x0
            U0 = np.zeros((N, NU))
        else:
            X0, U0 = guess
        w0 = np.concatenate([X0.ravel(), U0.ravel(), np.zeros(N)])
        par = np.concatenate([x0, ref.T.ravel(), v_bounds])
        args = dict(x0=w0, p=par, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        if lam is not None:
            args["lam_x0"], args["lam_g0"] = lam
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            sol = self._solver(**args)
            stats = self._solver.stats()
        except RuntimeError as exc:          # evaluation errors (NaN in the model etc.)
            ms = (time.perf_counter() - t0) * 1e3
            return MpcSolution(False, f"error: {exc}".splitlines()[0], X0, U0, ms)
        ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.thread_time() - c0) * 1e3
        w = np.asarray(sol["x"]).ravel()
        g = np.asarray(sol["g"]).ravel()
        status = str(stats.get("return_status", "unknown"))
        X = w[:NX * (N + 1)].reshape(N + 1, NX)
        U = w[NX * (N + 1):NX * (N + 1) + NU * N].reshape(N, NU)
        # Iteration cap hit: fine for real-time use as long as the plan obeys the model (the next tick
        # continues from it); anything non-finite or dynamically inconsistent is a failure.
        defect = float(np.max(np.abs(g[:self.n_dyn]))) if np.all(np.isfinite(g)) else math.inf
        ok = bool(np.all(np.isfinite(w))) and defect < 1e-3 and (
            bool(stats.get("success", False)) or "Maximum" in status or "Iterations" in status)
        return MpcSolution(ok, status, X, U, ms, cpu_ms, np.asarray(sol["lam_x"]).ravel(),
                           np.asarray(sol["lam_g"]).ravel())


@lru_cache(maxsize=8)
def shared_solver(params: VehicleParams, config: MpcConfig) -> MpcSolver:
    """One MpcSolver per car and configuration in a process. Building the NLP costs tens of ms and a
    collection or evaluation worker makes a few controllers an episode; a CasADi Function keeps nothing
    between calls but its stats (read straight after each, and the loop is single-threaded), so the
    controllers can share it."""
    return MpcSolver(params, config)


@dataclass
class _Plan:
    """A solved plan in the car frame of `pose` at time `t`."""

    t: float
    pose: Pose2
    X: np.ndarray
    U: np.ndarray
    dt: float
    lam: tuple[np.ndarray, np.ndarray] | None

    def at(self, tau: float) -> np.ndarray:
        """State at tau seconds after the solve (delta and a are exactly linear between steps)."""
        n = len(self.X) - 1
        f = min(max(tau / self.dt, 0.0), float(n))
        k = min(int(f), n - 1)
        w = f - k
        return self.X[k] * (1.0 - w) + self.X[k + 1] * w


class MpcController:
    """Tracks a Trajectory (ego-frame points, any N, spaced dt) or, through PathTracker, a long path.

    `step(ego, traj)` each control tick. A trajectory with different content (t0, dt or points) replaces
    the previous one; its points are read in the ego frame the car had at traj.t0 (looked up in the
    poses this controller has seen, else taken as the current frame). Its first point is one dt after
    t0 unless it is the origin. Directions come from the points (cusps), the first from the sign of
    progress along the car's x. The car stops at the end of a trajectory (a fresh one keeps the end
    ahead of it).
    """

    def __init__(self, params: VehicleParams | None = None, config: MpcConfig | None = None,
                 tracker_config: TrackerConfig | None = None):
        self.p = params or VehicleParams()
        self.cfg = config or MpcConfig()
        self.tracker_cfg = tracker_config or TrackerConfig()
        self.solver = shared_solver(self.p, self.cfg)
        self.longitudinal = LongitudinalMap(self.p, self.cfg.longitudinal)
        self.follower = Follower(self.p, self.tracker_cfg, self.cfg.horizon, self.cfg.dt)
        self.last_solve_ms = 0.0         # wall time of this tick's solve (0.0 when none ran)
        self.last_solve_cpu_ms = 0.0     # CPU time of that solve
        self.last_status = "idle"        # solved | reused | brake | held | stop | shift | presteer | done
        self.last_solver_status = ""     # CasADi's return status of the last solve
        self.solved_this_tick = False
        self.last_directive: Directive | None = None
        self._traj_key: tuple | None = None
        self._poses: deque[tuple[float, float, float, float]] = deque(maxlen=512)
        self._plan: _Plan | None = None
        self._plan_valid = False          # the plan belongs to the current stretch of tracking
        self._fails = 0
        self._last_t: float | None = None
        self._wheel_cmd = 0.0

    # --- public --------------------------------------------------------------------------------------

    def step(self, ego: EgoState, traj: Trajectory) -> Command:
        if self._last_t is not None and ego.t < self._last_t:
            self.reset()
        self._remember(ego)
        key = (float(traj.t0), float(traj.dt), np.asarray(traj.points, dtype=float).tobytes())
        if key != self._traj_key:
            self._load_trajectory(ego, traj)
            self._traj_key = key
        return self.execute(ego, self.follower.tick(ego))

    def reset(self) -> None:
        """Forget everything (a new episode): trajectory, plan, fallback count, pose history, lag model."""
        self._traj_key = None
        self._plan, self._plan_valid, self._fails, self._last_t = None, False, 0, None
        self._poses.clear()
        self.longitudinal.reset()

    def execute(self, ego: EgoState, d: Directive) -> Command:
        """Turn a Directive into a Command for this tick (the MPC runs for `track`)."""
        if self._last_t is not None and ego.t < self._last_t:
            self.reset()                 # the clock went back: a new episode or a replay
        self._remember(ego)
        period = self._period(ego)
        self.last_directive = d
        self.solved_this_tick = False
        self.last_solve_ms = self.last_solve_cpu_ms = 0.0
        if d.kind == "track" and d.window is not None:
            return self._track(ego, d.window, period)
        self._plan_valid = False
        self._fails = 0
        L = self.longitudinal
        if d.kind == "stop":
            if abs(ego.v) < self.cfg.longitudinal.standstill_speed:
                thr, brk = L.hold(ego.v, ego.gear, period)
            else:
                thr, brk = L.pedals(-math.copysign(d.decel, ego.v), ego.v, ego.gear, period)
        else:                            # shift / presteer / done / hold: stand on the brake
            thr, brk = L.hold(ego.v, ego.gear, period)
        if d.wheel_angle is not None:
            self._wheel_cmd = d.wheel_angle
        self.last_status = d.kind
        return self._command(self._wheel_cmd, thr, brk, d.gear)

    # --- tracking --------------------------------------------------------------------------------------

    def _track(self, ego: EgoState, win: Window, period: float) -> Command:
        cfg = self.cfg
        pose = Pose2(ego.x, ego.y, ego.yaw)
        fresh = self._plan_valid and ego.t - self._plan.t < cfg.horizon * cfg.dt
        if fresh and self._fails == 0 and 0.0 <= ego.t - self._plan.t < cfg.solve_period - 1e-9:
            self.last_status = "held"    # between decimated solves: the plan is a few ticks old
            return self._from_plan(ego, self._plan, period)
        plan = self._plan if fresh else None
        a0 = 0.0
        if plan is not None:
            a0 = float(plan.at(ego.t - plan.t)[IA])
            if abs(ego.v) < cfg.longitudinal.standstill_speed and a0 * win.direction < 0.0:
                a0 = 0.0                 # a stopped car does not keep decelerating
        a0 = min(max(a0, -cfg.max_decel), cfg.max_accel)
        x0 = np.array([0.0, 0.0, 0.0, ego.v, ego.wheel_angle, a0])
        local = pose.inverse_transform_points(np.column_stack([win.x, win.y]))
        yaw = np.unwrap(np.array([wrap_angle(y - ego.yaw) for y in win.yaw]))
        ref = np.vstack([local[:, 0], local[:, 1], yaw, win.v])
        limits = self.tracker_cfg.speeds
        vmax = limits.max_forward if win.direction > 0 else limits.max_reverse
        # Bounds a margin outside what the reference asks for (0 at a stop, vmax at most): a bound the
        # plan sits on for many steps makes the QP's active set chatter (one stop cost 0.6 s of qrqp
        # iterations). The car can't roll backwards on its brakes anyway, whatever the plan says.
        m = cfg.speed_bound_margin
        v_bounds = (-m, vmax + m) if win.direction > 0 else (-vmax - m, m)
        guess = self._shifted_guess(plan, pose, ego.t, x0) if plan is not None else None
        sol = self.solver.solve(x0, ref, v_bounds, guess, plan.lam if plan is not None else None)
        self.solved_this_tick = True
        self.last_solve_ms, self.last_solve_cpu_ms = sol.solve_ms, sol.cpu_ms
        self.last_solver_status = sol.status
        late = sol.solve_ms > cfg.time_budget_ms
        if sol.ok and not late:
            self._plan = _Plan(ego.t, pose, sol.X, sol.U, cfg.dt, (sol.lam_x, sol.lam_g))
            self._plan_valid = True
            self._fails = 0
            self.last_status = "solved"
            return self._from_plan(ego, self._plan, period)
        self._fails += 1
        if sol.ok and late:
            # Keep it as the next warm start (it is a good solution), but act on the old plan as if the
            # result had not arrived in time.
            old = self._plan if self._plan_valid else None
            self._plan = _Plan(ego.t, pose, sol.X, sol.U, cfg.dt, (sol.lam_x, sol.lam_g))
            self._plan_valid = True
            plan = old
        else:
            # A failed solve says nothing good about its iterate: warm start next time from the plan
            # we still act on, or from the reference.
            plan = self._plan if self._plan_valid else None
        if plan is not None and self._fails <= cfg.max_reuse_ticks \
                and ego.t - plan.t < cfg.horizon * cfg.dt - period:
            self.last_status = "reused"
            return self._from_plan(ego, plan, period)
        self.last_status = "brake"
        thr, brk = self.longitudinal.brake_full(ego.v, ego.gear, period)
        return self._command(self._wheel_cmd, thr, brk, ego.gear)

    def _from_plan(self, ego: EgoState, plan: _Plan, period: float) -> Command:
        cfg, p = self.cfg, self.p
        e = ego.t - plan.t
        steer_la = p.steer_tau if cfg.steer_lookahead is None else cfg.steer_lookahead
        thr_la = p.throttle_tau if cfg.throttle_lookahead is None else cfg.throttle_lookahead
        # Commands are held for a period: aim at its middle. The actuators lag: aim one lag further.
        delta = float(plan.at(e + steer_la + 0.5 * period)[IDELTA])
        a_now = float(plan.at(e + 0.5 * period)[IA])
        a_ahead = float(plan.at(e + thr_la + 0.5 * period)[IA])
        thr, brk = self.longitudinal.pedals(a_now, ego.v, ego.gear, period, a_ahead)
        self._wheel_cmd = delta
        return self._command(delta, thr, brk, ego.gear)

    def _shifted_guess(self, plan: _Plan, pose: Pose2, t: float, x0: np.ndarray):
        """The previous plan, moved to the current frame and shifted to start now."""
        N, dt = self.cfg.horizon, self.cfg.dt
        e = t - plan.t
        X = np.array([plan.at(e + k * dt) for k in range(N + 1)])
        world = plan.pose.transform_points(X[:, :2])
        X[:, :2] = pose.inverse_transform_points(world)
        X[:, IYAW] += wrap_angle(plan.pose.yaw - pose.yaw)
        X[0] = x0
        ku = np.clip(np.floor((e + np.arange(N) * dt) / dt).astype(int), 0, N - 1)
        U = plan.U[ku]
        return X, U

    # --- helpers ----------------------------------------------------------------------------------------

    def _command(self, wheel: float, thr: float, brk: float, gear: Gear) -> Command:
        p = self.p
        sw = min(max(wheel * p.steering_ratio, -p.max_steering_wheel_angle), p.max_steering_wheel_angle)
        return Command(float(sw), float(thr), float(brk), gear)

    def _period(self, ego: EgoState) -> float:
        if self._last_t is not None and 0.0 < ego.t - self._last_t < 0.5:
            period = ego.t - self._last_t
        else:
            period = self.cfg.control_period
        self._last_t = ego.t
        return period

    def _remember(self, ego: EgoState) -> None:
        if not self._poses or self._poses[-1][0] != ego.t:
            self._poses.append((ego.t, ego.x, ego.y, ego.yaw))

    def _pose_at(self, t: float, ego: EgoState) -> Pose2:
        """The car's pose at time t from the poses seen, else the current one."""
        poses = self._poses
        if not poses or t >= poses[-1][0] - 1e-9 or t < poses[0][0] - 1e-9:
            return Pose2(ego.x, ego.y, ego.yaw)
        ts = [q[0] for q in poses]
        i = int(np.searchsorted(ts, t, side="right")) - 1
        i = min(max(i, 0), len(poses) - 2)
        t0, x0, y0, h0 = poses[i]
        t1, x1, y1, h1 = poses[i + 1]
        w = 0.0 if t1 <= t0 else min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        return Pose2(x0 + w * (x1 - x0), y0 + w * (y1 - y0), wrap_angle(h0 + w * wrap_angle(h1 - h0)))

    def _load_trajectory(self, ego: EgoState, traj: Trajectory) -> None:
        pts = np.asarray(traj.points, dtype=float).reshape(-1, 2)
        if traj.dt <= 0.0 or not np.all(np.isfinite(pts)):
            raise ValueError(f"trajectory needs dt > 0 and finite points (dt={traj.dt})")
        cfg = self.tracker_cfg
        # Timing and the first direction count from the car at t0 (the origin), one dt before the
        # first point; the path itself is the points: joining the origin to them would add a kink
        # wherever the prediction starts beside the car rather than on it.
        timed = pts if len(pts) and math.hypot(*pts[0]) <= 0.01 else np.vstack([[0.0, 0.0], pts])
        step = np.hypot(*np.diff(timed, axis=0).T) if len(timed) > 1 else np.zeros(0)
        if np.all(step <= cfg.min_step):
            self.follower.segments, self.follower.done = [], True   # nothing to follow: hold
            return
        seg_speed = step / traj.dt
        speeds = np.concatenate([[seg_speed[0]], 0.5 * (seg_speed[:-1] + seg_speed[1:]), [seg_speed[-1]]])
        speeds = speeds[len(timed) - len(pts):]
        first = first_direction(timed, 0.0, cfg.min_step)
        dirs = segment_directions(timed, first, cfg.min_step)[len(timed) - len(pts):]
        if np.all(np.hypot(*(pts - pts[0]).T) <= cfg.min_step):
            # All points at one place a little away from the car: "go there and stop".
            pts, speeds, dirs = timed[:2], np.array([seg_speed[0], 0.0]), np.array([first])
        world = self._pose_at(traj.t0, ego).transform_points(pts)
        # A trajectory ends in a stop: while the model keeps sending fresh ones its end stays seconds
        # ahead and never slows the car; a stale one brings the car to a halt at its last point.
        self.follower.set_path(world, speeds, directions=dirs, stop_at_end=True)
