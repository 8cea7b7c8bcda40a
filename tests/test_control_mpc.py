"""MPC controller and PathTracker in closed loop with the simulator's vehicle dynamics."""
import dataclasses
import math

import numpy as np
import pytest

from parkpilot.control import MpcConfig, MpcController, PathTracker, TrackerConfig
from parkpilot.control.mpc import MpcSolution
from parkpilot.geometry import Pose2
from parkpilot.sim.dynamics import STANDSTILL_SPEED, VehicleDynamics, VehicleState
from parkpilot.types import Command, EgoState, Gear, Trajectory, VehicleParams

P = VehicleParams()
DT = 0.02
# Deterministic tests: never call a solve "late" because the test machine is busy.
CFG = MpcConfig(time_budget_ms=math.inf)


def ego_of(s: VehicleState, t: float) -> EgoState:
    return EgoState(t=t, x=s.x, y=s.y, yaw=s.yaw, v=s.v, accel=s.accel,
                    steering_wheel_angle=s.wheel_angle * P.steering_ratio, wheel_angle=s.wheel_angle,
                    throttle=s.throttle, brake=s.brake, gear=s.gear)


def drive(step, s: VehicleState, seconds: float, until=None):
    """Closed loop: step(ego) -> Command, 20 ms dynamics. Returns per-tick (t, state copy, command)."""
    dyn = VehicleDynamics(P)
    log = []
    t = 0.0
    for _ in range(int(seconds / DT)):
        cmd = step(ego_of(s, t))
        log.append((t, s.copy(), cmd))
        dyn.step(s, cmd, DT)
        t += DT
        if until is not None and until():
            break
    return log


@pytest.fixture(scope="module")
def tracker():
    return PathTracker(P, TrackerConfig(), CFG)


def straight(x0, x1, v, n=60):
    xs = np.linspace(x0, x1, n)
    xy = np.column_stack([xs, np.zeros(n)])
    sp = np.full(n, v)
    sp[-1] = 0.0
    return xy, sp


def arcs(start, pieces, ds=0.1):
    """Rear-axle path of pieces (direction, steering curvature, length, speed); zero speed at cusps."""
    x, y, yaw = start
    pts, spd = [(x, y)], [0.0]
    for i, (d, k, length, v) in enumerate(pieces):
        n = int(round(length / ds))
        for _ in range(n):
            x += d * ds * math.cos(yaw + 0.5 * d * k * ds)
            y += d * ds * math.sin(yaw + 0.5 * d * k * ds)
            yaw += d * k * ds
            pts.append((x, y))
            spd.append(d * v)
        if i + 1 == len(pieces) or pieces[i + 1][0] != d:
            spd[-1] = 0.0
    return np.array(pts), np.array(spd)


def test_tracks_short_straight_forward(tracker):
    xy, sp = straight(0.0, 6.0, 1.5)
    tracker.set_path(xy, sp)
    s = VehicleState(y=0.15, gear=Gear.P)          # starts 15 cm off the line, in P
    log = drive(tracker.step, s, 20.0, until=lambda: tracker.done)
    assert tracker.done and tracker.progress == 1.0
    assert math.hypot(s.x - 6.0, s.y) <= 0.10
    assert abs(s.v) < STANDSTILL_SPEED and s.gear is Gear.D
    late = [abs(st.y) for t, st, _ in log if t > 3.0]
    assert max(late) < 0.03                        # converged onto the line
    last = log[-1][2]
    assert last.brake > 0.0 and last.throttle == 0.0   # holding against creep


def test_tracks_reverse_segment(tracker):
    xy, sp = straight(0.0, -4.0, -1.0)
    tracker.set_path(xy, sp)
    s = VehicleState(gear=Gear.D)
    log = drive(tracker.step, s, 20.0, until=lambda: tracker.done)
    assert tracker.done
    assert s.gear is Gear.R
    assert math.hypot(s.x + 4.0, s.y) <= 0.10
    assert max(abs(st.y) for _, st, _ in log) < 0.02
    assert min(st.v for _, st, _ in log) < -0.5   # it really drove backwards


def test_gear_changes_only_at_standstill(tracker):
    """Forward, cusp, reverse along an arc, cusp, forward: the command's gear differs from the car's
    only while the car stands still, and every cusp is reached."""
    xy, sp = arcs((-3.0, 0.0, 0.0), [(1, 0.0, 3.0, 1.2), (1, 0.2, 4.0, 1.2), (-1, -0.2, 3.0, 0.8),
                                     (1, 0.0, 2.0, 1.0)])
    tracker.set_path(xy, sp)
    s = VehicleState(x=-3.0, gear=Gear.P)
    ctes = []

    def step(ego):
        cmd = tracker.step(ego)
        ctes.append(tracker.cross_track_error)
        return cmd
    log = drive(step, s, 40.0, until=lambda: tracker.done)
    assert tracker.done
    gears = []
    for _, st, cmd in log:
        if cmd.gear != st.gear:
            assert abs(st.v) < STANDSTILL_SPEED
            gears.append(cmd.gear)
    assert gears == [Gear.D, Gear.R, Gear.D]
    assert max(abs(tracker_cte) for tracker_cte in ctes) < 0.05
    assert math.hypot(s.x - xy[-1, 0], s.y - xy[-1, 1]) <= 0.10


@pytest.mark.parametrize("latency", [0.0, 0.3])
def test_model_trajectory_tracked_directly(latency):
    """The model's 30 ego-frame points at 0.1 s along a left arc (R = 8 m, 1 m/s, stopping after a
    quarter turn), predicted every 0.1 s in the frame the car had at t0 and delivered `latency` later:
    the controller must read them in the frame of t0 (read in the current one, the stop point keeps
    running ahead of the car)."""
    mpc = MpcController(P, CFG)
    s = VehicleState(gear=Gear.D)
    R = 8.0
    pending, current, last, err = [], {"traj": None}, {"t": -1.0}, []

    def step(ego):
        if ego.t - last["t"] >= 0.1 - 1e-9:
            last["t"] = ego.t
            th = math.atan2(ego.x, R - ego.y) + 0.1 * np.arange(1, 31) / R
            th = np.minimum(th, math.pi / 2)
            world = np.column_stack([R * np.sin(th), R - R * np.cos(th)])
            local = Pose2(ego.x, ego.y, ego.yaw).inverse_transform_points(world)
            pending.append(Trajectory(local, 0.1, ego.t))
        while pending and pending[0].t0 + latency <= ego.t + 1e-9:
            current["traj"] = pending.pop(0)
        if current["traj"] is None:
            return Command(0.0, 0.0, 0.3, Gear.D)
        err.append(abs(math.hypot(ego.x, ego.y - R) - R))
        return mpc.step(ego, current["traj"])

    log = drive(step, s, 20.0, until=lambda: mpc.last_status == "done")
    assert mpc.last_status == "done"
    assert math.hypot(s.x - R, s.y - R) < 0.10
    assert abs(s.v) < STANDSTILL_SPEED
    assert all(cmd.gear == Gear.D for _, _, cmd in log)
    assert max(err[50:]) < 0.03


def test_pose_lookup_for_trajectory_t0():
    mpc = MpcController(P, CFG)
    for i in range(5):
        mpc._remember(EgoState(t=0.1 * i, x=float(i), y=0.0, yaw=0.1 * i, v=1.0))
    ego = EgoState(t=0.4, x=4.0, y=0.0, yaw=0.4, v=1.0)
    q = mpc._pose_at(0.15, ego)
    assert (q.x, q.y, q.yaw) == pytest.approx((1.5, 0.0, 0.15))
    assert mpc._pose_at(-5.0, ego) == Pose2(4.0, 0.0, 0.4)     # unknown time: the current frame
    assert mpc._pose_at(0.4, ego) == Pose2(4.0, 0.0, 0.4)


def test_configs_round_trip_through_dicts():
    from parkpilot.config import from_dict, to_dict
    for cls in (MpcConfig, TrackerConfig):
        assert from_dict(cls, to_dict(cls())) == cls()


def test_trajectory_with_cusp_given_once():
    """A single trajectory forward 2 m then back 2 m: stop at the cusp, shift at standstill, reverse."""
    mpc = MpcController(P, CFG)
    fwd = np.linspace(0.1, 2.0, 20)
    back = np.linspace(1.9, 0.0, 20)
    pts = np.column_stack([np.concatenate([fwd, back]), np.zeros(40)])
    traj = Trajectory(pts, 0.1, 0.0)
    s = VehicleState(gear=Gear.D)
    log = drive(lambda ego: mpc.step(ego, traj), s, 25.0)
    xs = [st.x for _, st, _ in log]
    assert max(xs) == pytest.approx(2.0, abs=0.12)     # reached the cusp
    assert s.gear is Gear.R and abs(s.x) < 0.15 and abs(s.v) < STANDSTILL_SPEED
    for _, st, cmd in log:
        if cmd.gear != st.gear:
            assert abs(st.v) < STANDSTILL_SPEED


def _failing(controller):
    def solve(*args, **kwargs):
        n = controller.cfg.horizon
        return MpcSolution(False, "injected failure", np.zeros((n + 1, 6)), np.zeros((n, 2)), 0.1)
    return solve


def cruising_tracker(seconds=3.0):
    xy, sp = straight(0.0, 30.0, 2.0, n=150)
    tr = PathTracker(P, TrackerConfig(), CFG)
    tr.set_path(xy, sp)
    s = VehicleState(gear=Gear.D)
    drive(tr.step, s, seconds)
    assert tr.last_status == "solved" and s.v > 1.0

    statuses = []

    def step(ego):                      # continue the clock where the first drive() stopped
        cmd = tr.step(dataclasses.replace(ego, t=ego.t + seconds))
        statuses.append(tr.last_status)
        return cmd
    return tr, s, step, statuses


def test_failed_solve_reuses_plan_twice_then_brakes(monkeypatch):
    tr, s, step, statuses = cruising_tracker()
    good = tr.mpc.solver.solve
    monkeypatch.setattr(tr.mpc.solver, "solve", _failing(tr.mpc))
    log = drive(step, s, 0.2)
    assert statuses[:2] == ["reused", "reused"]
    assert statuses[2:] == ["brake"] * (len(statuses) - 2)
    for _, _, cmd in log[:2]:
        assert cmd.brake < 1.0 and cmd.gear is Gear.D     # the old plan: still cruising
    for _, _, cmd in log[2:]:
        assert cmd.brake == 1.0 and cmd.throttle == 0.0
    # recovery: the next successful solve is used at once
    monkeypatch.setattr(tr.mpc.solver, "solve", good)
    statuses.clear()
    drive(step, s, 0.1)
    assert statuses[0] == "solved"


def test_late_solve_counts_as_failure():
    tr, s, step, statuses = cruising_tracker(2.0)
    tr.mpc.cfg = dataclasses.replace(tr.mpc.cfg, time_budget_ms=0.0)   # every solve is now late
    drive(step, s, 0.1)
    assert statuses == ["reused", "reused", "brake", "brake", "brake"]


def test_decimated_solves_still_track():
    """solve_period = 0.1 s at 50 Hz: one solve in five ticks, the others act on that plan."""
    cfg = dataclasses.replace(CFG, solve_period=0.1)
    tr = PathTracker(P, TrackerConfig(), cfg)
    xy, sp = arcs((0.0, 0.0, 0.0), [(1, 0.0, 2.0, 1.5), (1, 0.15, 5.0, 1.5), (-1, -0.15, 3.0, 1.0)])
    tr.set_path(xy, sp)
    s = VehicleState(gear=Gear.P)
    statuses, ctes = [], []

    def step(ego):
        cmd = tr.step(ego)
        statuses.append(tr.last_status)
        ctes.append(abs(tr.cross_track_error))
        return cmd
    drive(step, s, 30.0, until=lambda: tr.done)
    assert tr.done and math.hypot(s.x - xy[-1, 0], s.y - xy[-1, 1]) <= 0.10
    assert statuses.count("held") > 3 * statuses.count("solved") > 0
    assert max(ctes) < 0.05


def test_stationary_trajectory_holds():
    mpc = MpcController(P, CFG)
    s = VehicleState(gear=Gear.D)
    traj = Trajectory(np.zeros((30, 2)), 0.1, 0.0)
    log = drive(lambda ego: mpc.step(ego, traj), s, 1.0)
    assert s.v == 0.0 and all(c.brake > 0 for _, _, c in log)


def test_command_limits_respected(tracker):
    xy, sp = straight(0.0, 8.0, 2.0)
    xy[:, 1] = 0.5 * np.sin(xy[:, 0])
    tracker.set_path(xy, sp)
    s = VehicleState(gear=Gear.P)
    log = drive(tracker.step, s, 15.0, until=lambda: tracker.done)
    for _, _, c in log:
        assert 0.0 <= c.throttle <= 1.0 and 0.0 <= c.brake <= 1.0
        assert abs(c.steering_wheel_angle) <= P.max_steering_wheel_angle + 1e-9
        assert not (c.throttle > 0 and c.brake > 0)
