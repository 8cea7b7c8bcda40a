"""PolicyDriver: the trained ParkingTransformer at the planning rate, the MPC at the control rate.

    driver = PolicyDriver(load_planner("runs/x/last"), goal_slot, vehicle.cameras, params, PolicyConfig())
    cmd = driver.act(ego, bundle)              # every control tick (the DriveLoop does this)
    status = driver.plan_status(ego)           # what the supervisor judges: plan time, points, MPC status

Planning: every 1 / `planning_hz` s the planner (learning/planner.py) predicts 30 ego-frame points from
what a real car has (the EKF's state, the latest camera frames, the goal slot; never ground truth). The
MPC (control/mpc.py) tracks the latest plan every tick, re-expressed in the ego frame of the pose the car
has reached since the plan's observation (the car kept moving while the model thought).

Timing, two ways:
- lockstep (headless, deterministic; the default): the planner runs inline in the tick that is due, but
  its plan is applied only from the tick at which it would have been ready: its observation time plus
  its latency, measured (`planner_latency_s` None) or modelled (`planner_latency_s`, reproducible
  figures). One planner, as on a car: the next plan starts when the previous one is done (or at the
  next period, whichever is later). Every tick that ran the planner inline counts in `ticks_waited`
  (in real time it would have waited): closed-loop figures still include the car's delay.
- threaded (`threaded=True`, the window app): a background thread runs the planner; the tick only hands
  it the latest state and frames and picks up a finished plan, never waits for one. `ticks_waited`
  counts ticks whose hand-off found the planner holding the hand-off lock and had to block (it must stay
  0: the planner holds it only to swap two lists, never while planning). The hand-off's wall time is in
  `stats.handoff_ms`; it includes the interpreter's thread switching, which any background thread costs.

Memory: the planner's streaming memory lives across the episode; `reset()` (a new episode) clears it
together with the MPC's state and the plans. The description (text) is generated every
`describe_period_s` (0: never; the app: about once a second) by its own call after a plan, so the
trajectory is never late for it.

Corruption (`corrupt`, the paper's robustness tests) is applied to what the PLANNER sees only: one
camera black ("camera-crash") or blurred ("blur"); the recording keeps what the car's cameras gave.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from parkpilot.errors import ConfigError
from parkpilot.geometry import Pose2
from parkpilot.types import CameraFrame, Command, EgoState, Gear, SensorBundle, Slot, Trajectory, VehicleParams

CORRUPTIONS = ("camera-crash", "blur")


@dataclass(frozen=True)
class PolicyConfig:
    checkpoint: str = ""                     # the planner's checkpoint folder (for the record; see load_planner)
    planning_hz: float = 10.0
    planner_latency_s: float | None = None   # lockstep: fixed modelled latency (s); None: the measured one
    threaded: bool = False                   # planner in a background thread (the window app)
    describe_period_s: float = 0.0           # > 0: generate the scene description about this often
    corrupt: str | None = None               # None | camera-crash | blur (what the planner sees)
    corrupt_camera: str = "front"
    blur_sigma_frac: float = 0.03            # blur: Gaussian sigma as a fraction of the image width
    mpc_time_budget_ms: float = math.inf     # headless: the world waits for the MPC (deterministic);
    #                                          the app uses the MPC's real-time budget
    device: str = "cpu"
    hide_past: bool = False                  # the planner sees no past track (Planner.hide_past)
    # The MPC's heading reference from the chord over this much of the plan around each point
    # (TrackerConfig.tangent_span_m): where a plan slows to a stop its points bunch up a few cm apart,
    # and the cm of jitter across them (the estimate each plan was made from) made neighbouring chords
    # point degrees off: the car swung its heading in the last half metre (eval --oracle, 10 short / 5
    # long episodes: AOE 3.4 / 5.3 deg with 0, 1.4 / 0.9 deg with 1 m, 2 m worse; a heading-weighted MPC for
    # the final approach, as the expert's, made it worse)
    tangent_span_m: float = 1.0
    # The plan the MPC follows: points needing more than this acceleration against their neighbours are
    # prediction errors, replaced by their neighbours' mean (control/plan_filter.py; 0: followed as
    # predicted). The open-loop figures score the prediction as it came.
    max_plan_accel: float = 4.0
    # Pre-steering at standstill gives way to tracking after this long (TrackerConfig.presteer_max_s):
    # lock to lock takes 1.75 s at the simulator's wheel rate.
    presteer_max_s: float = 2.0

    def __post_init__(self):
        if not (isinstance(self.planning_hz, (int, float)) and math.isfinite(self.planning_hz)
                and self.planning_hz > 0):
            raise ConfigError(f"must be a positive number, got {self.planning_hz!r}", source="PolicyConfig",
                              field="planning_hz")
        if self.planner_latency_s is not None and not (math.isfinite(self.planner_latency_s)
                                                       and self.planner_latency_s >= 0):
            raise ConfigError(f"must be >= 0 s, got {self.planner_latency_s!r}", source="PolicyConfig",
                              field="planner_latency_s")
        if self.corrupt is not None and self.corrupt not in CORRUPTIONS:
            raise ConfigError(f"expected one of {', '.join(CORRUPTIONS)}, got {self.corrupt!r}",
                              source="PolicyConfig", field="corrupt")
        if not self.describe_period_s >= 0:
            raise ConfigError("must be >= 0", source="PolicyConfig", field="describe_period_s")
        for name in ("tangent_span_m", "max_plan_accel", "presteer_max_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"must be a finite number >= 0, got {v!r}", source="PolicyConfig",
                                  field=name)


# --- the planner, loaded once per process ----------------------------------------------------------

_PLANNERS: dict[tuple[str, str], object] = {}


def load_planner(checkpoint: str | Path, device: str = "cpu"):
    """Planner.load, cached per process (eval workers load the checkpoint once, not per episode)."""
    from parkpilot.learning.planner import Planner
    key = (str(Path(checkpoint).resolve()), device)
    if key not in _PLANNERS:
        _PLANNERS[key] = Planner.load(checkpoint, device=device)
    return _PLANNERS[key]


# --- corruption --------------------------------------------------------------------------------------

def corrupt_frames(cameras: dict[str, CameraFrame], mode: str | None, camera: str = "front",
                   blur_sigma_frac: float = 0.03) -> dict[str, CameraFrame]:
    """The frames the planner sees under `mode`: one camera black (camera-crash) or Gaussian-blurred
    (blur); the others as they are. Returns new frames, never changes the inputs."""
    if mode is None or camera not in cameras:
        return cameras
    out = dict(cameras)
    f = cameras[camera]
    if mode == "camera-crash":
        img = np.zeros_like(f.image)
    elif mode == "blur":
        import cv2
        sigma = max(blur_sigma_frac * f.image.shape[1], 0.5)
        img = cv2.GaussianBlur(f.image, (0, 0), sigmaX=sigma, sigmaY=sigma)
    else:
        raise ValueError(f"unknown corruption {mode!r}")
    out[camera] = CameraFrame(f.t, f.name, img)
    return out


# --- plans ---------------------------------------------------------------------------------------------

@dataclass
class PlanRecord:
    """One plan: made from the observation at t0 (pose `pose`, EKF), ready at `ready_t`."""

    t0: float
    pose: Pose2
    points: np.ndarray                       # (N, 2) ego frame at t0, as predicted (the open-loop figures)
    followed: np.ndarray                     # (N, 2) the same made drivable: what the MPC follows (plan_filter)
    dt: float
    latency_s: float
    ready_t: float
    applied_t: float | None = None


@dataclass
class PolicyStats:
    plans: int = 0
    planner_errors: int = 0
    last_error: str = ""
    latencies_s: list[float] = field(default_factory=list)
    mpc_ms: list[float] = field(default_factory=list)
    handoff_ms: list[float] = field(default_factory=list)
    ticks: int = 0
    ticks_waited: int = 0
    descriptions: int = 0


class PolicyDriver:
    """Implements the Driver protocol (loop.py) as the autonomous driver, plus `plan_status(ego)`."""

    name = "policy"
    role = "autonomy"

    def __init__(self, planner, goal: Slot, cameras=None, params: VehicleParams | None = None,
                 config: PolicyConfig = PolicyConfig(), *, name: str = "policy", scene=None):
        from parkpilot.control import MpcConfig, MpcController, TrackerConfig
        self.name = name                 # "oracle": the expert's plan in the model's place (oracle.py)
        self.planner = planner
        self.params = params or VehicleParams()
        self.config = config
        self.period = 1.0 / config.planning_hz
        from parkpilot.drivers.planning.speed import tracker_limits
        # the expert's speed bounds: the model's plans copy the expert's, at its speeds
        self.mpc = MpcController(self.params, MpcConfig(time_budget_ms=config.mpc_time_budget_ms),
                                 TrackerConfig(tangent_span_m=float(config.tangent_span_m),
                                               presteer_max_s=float(config.presteer_max_s),
                                               speeds=tracker_limits()))
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._stop = False
        self.scene = scene               # the map: route guidance for a model that reads it (navigation.py)
        self.reset(goal, cameras)

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path, goal: Slot, cameras, params: VehicleParams | None = None,
                        config: PolicyConfig | None = None, *, scene=None) -> "PolicyDriver":
        config = config or PolicyConfig(checkpoint=str(checkpoint))
        return cls(load_planner(checkpoint, config.device), goal, cameras, params, config, scene=scene)

    # --- episode lifecycle ---------------------------------------------------------------------------
    def reset(self, goal: Slot | None = None, cameras=None, scene=None) -> None:
        """A new episode: the planner's memory, the MPC, the plans and the counters start over."""
        self.close()
        if goal is not None:
            self.goal = goal
        if cameras is not None:
            self.cameras = list(cameras)
        if scene is not None:
            self.scene = scene
        self.planner.reset(getattr(self, "cameras", None), self.params, hide_past=self.config.hide_past,
                           scene=self.scene)
        self.mpc.reset()
        self.active: PlanRecord | None = None
        self.pending: PlanRecord | None = None
        self.plans: list[PlanRecord] = []              # every plan made, in order
        self.trajectory: Trajectory | None = None      # the active plan in the ego frame of its activation
        self.description: str | None = None
        self.stats = PolicyStats()
        self._next_plan_t = -math.inf
        self._next_describe_t = -math.inf
        self._inbox: list[tuple[EgoState, SensorBundle | None]] = []
        self._request: EgoState | None = None
        self._busy = False
        self._done: list[PlanRecord] = []
        self._stop = False

    def close(self) -> None:
        """Stop the background planner (if any)."""
        t = self._thread
        if t is not None:
            with self._lock:
                self._stop = True
                self._wake.notify_all()
            t.join(timeout=30.0)
            self._thread = None

    # --- the Driver interface ----------------------------------------------------------------------
    def act(self, ego: EgoState, bundle: SensorBundle | None) -> Command:
        self.stats.ticks += 1
        view = self._view(bundle)
        if self.config.threaded:
            self._threaded_step(ego, view)
        else:
            self._lockstep_step(ego, view)
        if self.active is None:
            return Command(ego.steering_wheel_angle if math.isfinite(ego.steering_wheel_angle) else 0.0,
                           0.0, 1.0, ego.gear if ego.gear in (Gear.D, Gear.R) else Gear.D)
        t0 = time.perf_counter()
        cmd = self.mpc.step(ego, self.trajectory)
        self.stats.mpc_ms.append((time.perf_counter() - t0) * 1e3)
        return cmd

    def plan_status(self, ego: EgoState):
        """For the supervisor: the active plan's observation time, its points in the current ego frame,
        and the MPC's status; for the recording, the latest scene description."""
        from parkpilot.loop import PlanStatus, mpc_status_of
        a = self.active
        if a is None:
            return PlanStatus(None, description=self.description)
        pts = ego.pose.inverse_transform_points(a.pose.transform_points(a.followed))
        return PlanStatus(a.t0, pts, mpc_status_of(self.mpc.last_status), description=self.description)

    def predicted_world(self) -> np.ndarray | None:
        """The active plan in world coordinates (for the HUD)."""
        a = self.active
        return None if a is None else a.pose.transform_points(a.followed)

    # --- lockstep ----------------------------------------------------------------------------------
    def _lockstep_step(self, ego: EgoState, view: SensorBundle | None) -> None:
        t = ego.t
        self.planner.observe(ego, view)
        self._promote(ego)
        if self.pending is None and t >= self._next_plan_t - 1e-9:
            describe = self.config.describe_period_s > 0 and t >= self._next_describe_t - 1e-9
            if self.planner.ready():
                self.stats.ticks_waited += 1              # runs inline: a real tick would have waited
            rec, text = self._run_planner(ego, describe)
            if rec is not None:
                if self.config.planner_latency_s is not None:
                    rec.latency_s = self.config.planner_latency_s
                rec.ready_t = t + rec.latency_s
                self.pending = rec
                self._next_plan_t = max(t + self.period, rec.ready_t)
                if describe:
                    self._next_describe_t = t + self.config.describe_period_s
                    if text is not None:
                        self.description = text
                        self.stats.descriptions += 1
            else:
                self._next_plan_t = t + self.period
            self._promote(ego)

    def _promote(self, ego: EgoState) -> None:
        p = self.pending
        if p is not None and p.ready_t <= ego.t + 1e-9:
            self.pending = None
            self._activate(p, ego)

    def _activate(self, rec: PlanRecord, ego: EgoState) -> None:
        rec.applied_t = ego.t
        self.active = rec
        # re-expressed for the pose reached since the observation: the MPC reads them in the current frame
        pts = ego.pose.inverse_transform_points(rec.pose.transform_points(rec.followed))
        self.trajectory = Trajectory(pts, rec.dt, ego.t)

    def _run_planner(self, ego: EgoState, describe: bool) -> tuple[PlanRecord | None, str | None]:
        t0 = time.perf_counter()
        try:
            if not self.planner.ready():
                return None, None                          # no frame of every camera yet
            res = self.planner.plan(ego, None, self.goal, describe=describe)
        except Exception as exc:                           # a planner fault: no plan this round
            self.stats.planner_errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
            return None, None
        latency = time.perf_counter() - t0
        pts = np.asarray(res.trajectory.points, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(pts)):
            self.stats.planner_errors += 1
            self.stats.last_error = "non-finite trajectory"
            return None, None
        self.stats.plans += 1
        self.stats.latencies_s.append(latency)
        from parkpilot.control.plan_filter import limit_acceleration
        dt = float(res.trajectory.dt)
        rec = PlanRecord(ego.t, ego.pose, pts, limit_acceleration(pts, dt, self.config.max_plan_accel), dt,
                         latency, ego.t + latency)
        self.plans.append(rec)
        return rec, res.description

    # --- threaded ----------------------------------------------------------------------------------
    def _threaded_step(self, ego: EgoState, view: SensorBundle | None) -> None:
        if self._thread is None:                 # once per episode (not part of the hand-off)
            self._stop = False
            self._thread = threading.Thread(target=self._worker, name="policy-planner", daemon=True)
            self._thread.start()
        t0 = time.perf_counter()
        waited = not self._lock.acquire(blocking=False)     # the planner holds it: this tick must wait
        if waited:
            self._lock.acquire()
        try:
            self._inbox.append((ego, view if view is not None and view.cameras else None))
            done, self._done = self._done, []
            if not self._busy and self._request is None and ego.t >= self._next_plan_t - 1e-9:
                self._request = ego
                self._next_plan_t = ego.t + self.period
                self._wake.notify()
        finally:
            self._lock.release()
        for rec in done:
            rec.ready_t = ego.t
            self._activate(rec, ego)
        self.stats.handoff_ms.append((time.perf_counter() - t0) * 1e3)
        if waited:
            self.stats.ticks_waited += 1

    def _worker(self) -> None:
        while True:
            with self._lock:
                while self._request is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                ego, self._request = self._request, None
                inbox, self._inbox = self._inbox, []
                self._busy = True
            try:
                for e, b in inbox:
                    self.planner.observe(e, b)
                rec, _ = self._run_planner(ego, False)
                if rec is not None:
                    with self._lock:
                        self._done.append(rec)
                if self.config.describe_period_s > 0 and ego.t >= self._next_describe_t - 1e-9:
                    self._next_describe_t = ego.t + self.config.describe_period_s
                    _, text = self._run_planner(ego, True)
                    if text is not None:
                        self.description = text
                        self.stats.descriptions += 1
            finally:
                with self._lock:
                    self._busy = False

    # --- what the planner sees ---------------------------------------------------------------------
    def _view(self, bundle: SensorBundle | None) -> SensorBundle | None:
        if bundle is None or not bundle.cameras or self.config.corrupt is None:
            return bundle
        cams = corrupt_frames(bundle.cameras, self.config.corrupt, self.config.corrupt_camera,
                              self.config.blur_sigma_frac)
        return dataclasses.replace(bundle, cameras=cams)

    # --- figures -----------------------------------------------------------------------------------
    def summary(self) -> dict:
        lat = np.asarray(self.stats.latencies_s) * 1e3
        mpc = np.asarray(self.stats.mpc_ms)

        def pct(a, q):
            return round(float(np.percentile(a, q)), 3) if len(a) else None

        return {"plans": self.stats.plans, "planner_errors": self.stats.planner_errors,
                "planner_last_error": self.stats.last_error or None,
                "planner_p50_ms": pct(lat, 50), "planner_p99_ms": pct(lat, 99),
                "mpc_p50_ms": pct(mpc, 50), "mpc_p99_ms": pct(mpc, 99),
                "ticks": self.stats.ticks, "ticks_waited": self.stats.ticks_waited,
                "threaded": self.config.threaded, "planner_latency_s": self.config.planner_latency_s,
                "descriptions": self.stats.descriptions}
