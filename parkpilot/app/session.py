"""DriveSession: the episodes of one `parkpilot drive` run, without any pygame.

Each episode: sample it from the scene and a seed, build the simulated car, the EKF and the drive loop,
and start recording at once (no key press needed). The window calls `tick()` at the control rate and
`save_and_next()`, `discard_and_restart()` or `close()` when the person asks. An episode ends by itself
on a collision or when the judge's time-out passes; the person then saves or discards it.

Never lose work: every finished episode is written by EpisodeWriter.finish() (fsync + atomic rename);
an episode in progress lives in NAME.mcap.partial, flushed every half second, which `parkpilot
recordings recover` turns back into a recording after a crash. Errors while saving are reported (the
.partial stays) and never end the session.
"""
from __future__ import annotations

import dataclasses
import math
import secrets
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any


from parkpilot.episode import Episode, EpisodeConfig, sample_episode
from parkpilot.errors import RecordingError
from parkpilot.estimation.warmup import SensorPassThrough, WarmupEstimator
from parkpilot.evaluation.outcome import JudgeConfig, Judgement, Outcome, judge, slot_errors
from parkpilot.geometry import Pose2
from parkpilot.loop import DriveLoop, Tick
from parkpilot.paths import inside
from parkpilot.scene import DEFAULT_SCENE, Scene, load_scene
from parkpilot.types import VehicleParams

KEYBOARD_MODE = "manual"


@dataclass(frozen=True)
class DriveOptions:
    """Everything `parkpilot drive` lets a person choose."""

    scene: str = str(DEFAULT_SCENE)
    seed: int | None = None              # first episode's seed (episode k uses seed + k); None: random
    range: str = "short"                 # EpisodeConfig.distance_class
    out: str = "recordings"
    record: bool = True
    keep_only_accepted: bool = False     # only keep episodes that meet the acceptance bound
    min_save_s: float = 1.0              # shorter episodes are not worth a file ("N" twice quickly)
    jpeg_quality: int = 90               # camera frames in the recording
    vehicle: str = "sim"                 # sim | sim-can (sim/can_ecus.py) | can (the real car: vehicle/can.py)
    can: object | None = None            # CanVehicleConfig for vehicle "can" (interface, channel, cameras, ...)
    render_cameras: bool = True
    episode_config: EpisodeConfig | None = None   # overrides `range` when given (tests)
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    end_on_timeout: bool = True          # the judge's time-out ends the episode like a collision
    model: str | None = None             # a checkpoint folder: the policy drives when Tab engages it
    policy: object | None = None         # PolicyConfig override (tests: lockstep, fixed latency); None:
    #                                      threaded planner, measured latency, a description every second
    supervisor: object | None = None     # SupervisorConfig; None: the defaults (emergency brake in every
    #                                      mode, manual included: a person cannot drive into a car)
    # The keyboard (used when no keyboard_config is given to the session): latch steering (keys step the
    # wheel, it stays where it was left, so the guide lines hold still too; "centre" self-centres), a
    # lower throttle cap and a speed limiter in the lot; Shift: fine steps, half throttle, a creep limit.
    steering: str = "latch"              # KeyboardConfig.steer_mode
    throttle_max: float = 0.35
    speed_limit_kmh: float | None = 8.0
    fine_speed_limit_kmh: float | None = 3.0
    # Time-out: it starts at the car's first movement and lasts judge.timeout_s plus this much per metre
    # of the episode's route (a long-range start gets the time it needs).
    timeout_per_m: float = 1.0


def _pdc_groups(vehicle) -> list[str] | None:
    """front / rear / side for each ultrasonic sensor, from the mount names (sim) if available."""
    try:
        mounts = vehicle.sensors.config.ultrasonic.mounts
    except AttributeError:
        return None
    out = []
    for m in mounts:
        name = getattr(m, "name", "")
        out.append("front" if name.startswith("front") else "rear" if name.startswith("rear") else "side")
    return out


@dataclass(frozen=True)
class SaveResult:
    saved: bool
    path: Path | None
    message: str
    judgement: Judgement | None = None
    error: bool = False


class GuardedRecorder:
    """What the drive loop records through: passes each tick to the EpisodeWriter and, if the disk fails,
    reports it once and records nothing more, so the tick (and the driving) goes on."""

    def __init__(self, writer, on_error):
        self.writer, self.on_error = writer, on_error

    def write_tick(self, *args, **kwargs) -> None:
        if self.writer is None:
            return
        try:
            self.writer.write_tick(*args, **kwargs)
        except (RecordingError, OSError) as exc:
            self.writer = None
            self.on_error(exc)


class DriveSession:
    """State machine of one episode at a time: "driving" -> ("ended") -> saved / discarded -> next."""

    def __init__(self, options: DriveOptions = DriveOptions(), *, params: VehicleParams | None = None,
                 keyboard_config=None, vehicle_config=None, estimator_factory=None):
        from parkpilot.drivers.keyboard import KeyboardConfig, KeyboardDriver

        self.options = options
        self.params = params or VehicleParams()
        self.scene: Scene = load_scene(options.scene)
        self.base_seed = options.seed if options.seed is not None else secrets.randbelow(2**31)
        if keyboard_config is None:
            keyboard_config = KeyboardConfig(steer_mode=options.steering, throttle_max=options.throttle_max,
                                             speed_limit_kmh=options.speed_limit_kmh,
                                             fine_speed_limit_kmh=options.fine_speed_limit_kmh)
        self.driver = KeyboardDriver(self.params, keyboard_config)
        self.policy = None                   # PolicyDriver when a model is loaded (built per episode)
        self._planner = None
        if options.model:
            from parkpilot.drivers.policy import load_planner
            self._planner = load_planner(options.model)     # a bad checkpoint: one clear error, no window
        self.supervisor_note: str | None = None             # last refusal / takeover / stop reasons
        self._engage_pressed = False
        self._vehicle_config = vehicle_config
        self._estimator_factory = estimator_factory
        self.out_dir = Path(options.out)
        self.index = -1                      # episode number within this session (0-based)
        self.saved: list[Path] = []
        self.messages: deque[tuple[str, str]] = deque(maxlen=32)   # (level, text) for the HUD
        self.writer = None
        self.record_error: str | None = None
        self.start_episode()

    # --- building an episode ----------------------------------------------------------------------
    def episode_config(self) -> EpisodeConfig:
        if self.options.episode_config is not None:
            return self.options.episode_config
        return EpisodeConfig(distance_class=self.options.range)

    def _make_vehicle(self, episode: Episode):
        from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig
        if self.options.vehicle == "can":    # the real car: no simulator, the episode only names the goal
            from parkpilot.vehicle.can import CanVehicle, CanVehicleConfig
            return CanVehicle(self.options.can or CanVehicleConfig(), params=self.params)
        cfg = self._vehicle_config or SimVehicleConfig(render_cameras=self.options.render_cameras)
        if self.options.vehicle == "sim-can":
            from parkpilot.sim_can import SimCanVehicle
            return SimCanVehicle(self.scene, episode, self.params, cfg)   # the loop sets its mode
        return SimVehicle(self.scene, episode, self.params, cfg)

    def _make_estimator(self):
        if self._estimator_factory is not None:
            return self._estimator_factory(self.params)
        try:
            from parkpilot.estimation import Ekf, EkfConfig
        except ImportError:                  # estimation package without its EKF yet
            self.say("warn", "EKF unavailable: HUD shows raw sensor values")
            return SensorPassThrough()
        return WarmupEstimator(Ekf(self.params, EkfConfig()))

    def start_episode(self) -> None:
        old = getattr(self, "vehicle", None)
        if old is not None:
            old.close()
        self.index += 1
        self.seed = self.base_seed + self.index
        self.episode = sample_episode(self.scene, self.seed, self.episode_config(), self.params)
        self.vehicle = self._make_vehicle(self.episode)
        self.estimator = self._make_estimator()
        self.driver.reset()
        self.state = "driving"               # driving | ended | closed
        self.end_reason: str | None = None   # collision | timeout
        self.collision = None
        self.last: Tick | None = None
        self.trail: list[tuple[float, float]] = [(self.episode.start.x, self.episode.start.y)]
        self.distance_m = 0.0
        self.ticks = 0
        self.moved_at: float | None = None   # episode time of the first movement (the time-out starts)
        self.timeout_budget_s = self.options.judge.timeout_s + \
            self.options.timeout_per_m * float(getattr(self.episode, "route_distance_m", 0.0) or 0.0)
        self._route = None                   # (world points, length) cache for the route aid
        self._route_at: tuple[float, float] | None = None
        self.judgement: Judgement = self._judge()
        self.ultrasonic: tuple[float, ...] = ()   # latest park-distance ranges, m (inf: no echo)
        self._pdc_groups = _pdc_groups(self.vehicle)
        self.cameras: dict[str, Any] = {}    # latest frame per camera
        self.camera_seq = 0                  # bumps when a new camera set arrives
        self._pending_keys: list = []
        self.writer = self._open_writer()
        recorder = None if self.writer is None else GuardedRecorder(self.writer, self._recording_failed)
        self._engage_pressed = False
        self.supervisor_note = None
        if self._planner is not None:
            self._make_policy()
        from parkpilot.safety.supervisor import Supervisor
        self.loop = DriveLoop(self.vehicle, self.estimator, self.driver, self.policy, recorder=recorder,
                              goal=self.episode.target,
                              supervisor=Supervisor(self.options.supervisor, params=self.params))

    def _make_policy(self) -> None:
        from parkpilot.drivers.policy import PolicyConfig, PolicyDriver
        cams = getattr(self.vehicle, "cameras", [])
        if self.policy is not None:
            self.policy.reset(self.episode.target, cams, self.scene)    # memory, MPC and plans start over
            return
        cfg = self.options.policy or PolicyConfig(checkpoint=str(self.options.model), threaded=True,
                                                  describe_period_s=1.0, mpc_time_budget_ms=15.0)
        self.policy = PolicyDriver(self._planner, self.episode.target, cams, self.params, cfg, scene=self.scene)

    def request_engage(self) -> None:
        """Tab: ask the supervisor to engage (or disengage) the autonomy on the next tick; it decides, and
        says why if it refuses."""
        if self.state == "driving":
            self._engage_pressed = True
            from parkpilot.recording.records import KeyEvent
            self._pending_keys.append(KeyEvent(float(self.vehicle.t), "tab", True))

    @property
    def mode(self) -> str:
        return self.loop.mode

    def predicted_world(self):
        """The policy's active trajectory in world coordinates (None without one)."""
        return self.policy.predicted_world() if self.policy is not None else None

    @property
    def description(self) -> str | None:
        return self.policy.description if self.policy is not None else None

    def _supervisor_messages(self, tick) -> None:
        for e in tick.events:
            why = ", ".join(e["reasons"])
            kind = e["kind"]
            if kind == "engage_refused":
                self.supervisor_note = f"refused: {why}"
                self.say("warn", f"autonomy refused: {why}")
            elif kind == "engage":
                self.supervisor_note = None
                self.say("ok", "autonomy ENGAGED (any driving key takes over, Tab disengages)")
            elif kind in ("takeover", "disengage", "handback", "soft_stop", "emergency_stop", "soft_stop_done",
                          "emergency_clear", "override_end", "fault"):
                self.supervisor_note = f"{kind.replace('_', ' ')}: {why}"
                self.say("error" if kind == "emergency_stop" else "warn" if kind in ("soft_stop", "fault")
                         else "info", f"{kind.replace('_', ' ')} ({why}) -> {e['to']}")

    def _episode_path(self) -> Path:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        base = f"{self.scene.name}_{stamp}_seed{self.seed}_ep{self.index + 1:03d}"
        path = inside(self.out_dir, f"{base}.mcap", field="out")
        k = 1
        while path.exists() or path.with_name(path.name + ".partial").exists():
            k += 1
            path = inside(self.out_dir, f"{base}_{k}.mcap", field="out")
        return path

    def metadata(self):
        from parkpilot.config import to_dict
        from parkpilot.recording.metadata import sim_episode_metadata
        extra = {"session_episode": self.index + 1, "base_seed": self.base_seed,
                 "model": self.options.model,
                 "keyboard_config": to_dict(self.driver.config)}
        return sim_episode_metadata(self.scene, self.episode, driver=self.driver.name, params=self.params,
                                    cameras=getattr(self.vehicle, "cameras", []),
                                    sim_vehicle_config=getattr(self.vehicle, "config", None), extra=extra)

    def _open_writer(self):
        if not self.options.record:
            return None
        from parkpilot.recording.writer import EpisodeWriter
        try:
            writer = EpisodeWriter(self._episode_path(), self.metadata(), jpeg_quality=self.options.jpeg_quality)
        except (RecordingError, OSError) as exc:
            self.record_error = str(exc)
            self.say("error", f"NOT RECORDING: {exc}")
            return None
        self.record_error = None
        return writer

    # --- HUD messages -----------------------------------------------------------------------------
    def say(self, level: str, text: str) -> None:
        self.messages.append((level, text))

    def pop_messages(self) -> list[tuple[str, str]]:
        out = list(self.messages) + [("info", m) for m in self.driver.pop_messages()]
        self.messages.clear()
        return out

    # --- running ----------------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self.writer is not None and self.state == "driving"

    @property
    def t(self) -> float:
        """Episode time (simulated seconds since the start)."""
        return self.vehicle.t

    def key(self, key: str, down: bool) -> bool:
        """A driving key went down/up. Returns whether the driver uses it. It is recorded with the next
        tick (timestamped with the simulation time at which it was seen)."""
        if self.state == "closed":
            return False
        used = self.driver.key_down(key) if down else self.driver.key_up(key)
        if used and self.state == "driving":
            from parkpilot.recording.records import KeyEvent
            self._pending_keys.append(KeyEvent(float(self.vehicle.t), key, bool(down)))
        return used

    def release_all_keys(self) -> None:
        from parkpilot.recording.records import KeyEvent
        for key in self.driver.held_keys:
            if self.state == "driving":
                self._pending_keys.append(KeyEvent(float(self.vehicle.t), key, False))
        self.driver.release_all()

    def tick(self) -> Tick | None:
        """One control period. No-op unless driving."""
        if self.state != "driving":
            return None
        keys, self._pending_keys = self._pending_keys, []
        try:
            engage, self._engage_pressed = self._engage_pressed, False
            tick = self.loop.step(keys, engage=engage)
        except RecordingError as exc:        # GuardedRecorder catches these; kept as a last guard
            self._recording_failed(exc)
            return None
        self.last = tick
        self._supervisor_messages(tick)
        self.ticks += 1
        truth = tick.truth
        pose = truth.pose if truth is not None else tick.ego.pose
        lx, ly = self.trail[-1]
        step = math.hypot(pose.x - lx, pose.y - ly)
        if step > 0.05:
            self.distance_m += step
            self.trail.append((pose.x, pose.y))
        if self.moved_at is None:
            v = truth.v if truth is not None else tick.ego.v
            if step > 0.02 or (math.isfinite(v) and abs(v) > 0.05):
                self.moved_at = float(self.t)
        if tick.bundle.ultrasonic:
            self.ultrasonic = tuple(tick.bundle.ultrasonic[-1].ranges)
        if tick.bundle.cameras:
            self.cameras.update({n: f.image for n, f in tick.bundle.cameras.items()})
            self.camera_seq += 1
        if tick.collisions and self.collision is None:
            self.collision = tick.collisions[0]
        self.judgement = self._judge()
        if self.judgement.outcome is Outcome.COLLISION:
            self._end("collision", f"COLLISION with {self.collision.name} - "
                                   "Enter/N saves, R discards")
        elif (self.judgement.outcome is Outcome.TIMEOUT or self.time_left() <= 0.0) \
                and self.options.end_on_timeout:
            self._end("timeout", f"TIME-OUT after {self.timeout_budget_s:.0f} s of driving - "
                                 "Enter/N saves, R discards")
        return tick

    def _end(self, reason: str, text: str) -> None:
        self.state = "ended"
        self.end_reason = reason
        self.driver.release_all()
        self.say("warn", text)

    # --- judging ----------------------------------------------------------------------------------
    def pose(self) -> Pose2:
        """The car's pose for display and metrics: ground truth in the simulator."""
        if hasattr(self.vehicle, "truth"):
            return self.vehicle.truth().pose
        ego = self.last.ego if self.last is not None else None
        if ego is not None and math.isfinite(ego.x) and math.isfinite(ego.y) and math.isfinite(ego.yaw):
            return ego.pose
        return self.episode.start            # no estimate yet (a real car before its first GNSS fix)

    def stopped(self) -> bool:
        if hasattr(self.vehicle, "truth"):
            return abs(self.vehicle.truth().v) < 0.05
        return self.last is None or abs(self.last.ego.v) < 0.05

    def time_left(self) -> float:
        """Seconds until the time-out: the whole budget until the car first moves."""
        if self.moved_at is None:
            return self.timeout_budget_s
        return self.timeout_budget_s - (self.t - self.moved_at)

    def judge_config(self) -> JudgeConfig:
        """The judge's settings for this episode: its time-out counts from the first movement."""
        start = self.moved_at if self.moved_at is not None else math.inf
        return dataclasses.replace(self.options.judge, timeout_s=start + self.timeout_budget_s)

    # --- driving aids (what the car itself knows: steering, gear, ultrasonics, map and goal) -------
    def wheel_angle(self) -> float:
        """Road-wheel angle for the guide lines: the measured one, else the driver's wheel."""
        ego = self.last.ego if self.last is not None else None
        if ego is not None and math.isfinite(ego.steering_wheel_angle):
            return ego.steering_wheel_angle / self.params.steering_ratio
        return self.driver.steering / self.params.steering_ratio

    def guides(self, length: float = 4.0):
        """Predicted path (ego frame) for the wheel angle and the selected gear (R: behind the car)."""
        from parkpilot.app.aids import predict_guides
        from parkpilot.types import Gear
        direction = -1 if self.driver.gear is Gear.R else 1
        key = (round(self.wheel_angle(), 5), direction, length)
        cached = getattr(self, "_guides", None)
        if cached is None or cached[0] != key:            # several readers per frame; the wheel rarely moves
            self._guides = (key, predict_guides(self.params, self.wheel_angle(), direction, length))
        return self._guides[1]

    def ultrasonic_mounts(self):
        try:
            return tuple(self.vehicle.sensors.config.ultrasonic.mounts)
        except AttributeError:
            from parkpilot.types import default_ultrasonic_mounts
            return default_ultrasonic_mounts(self.params)

    def bands(self, max_range: float = 2.5):
        """Distance bands (ego frame) from the latest ultrasonic ranges."""
        from parkpilot.app.aids import distance_bands
        mounts = self.ultrasonic_mounts()
        if not self.ultrasonic or len(mounts) != len(self.ultrasonic):
            return []
        return distance_bands(mounts, self.ultrasonic, max_range)

    def route(self):
        """(world points, length m) of the route still to drive to the target slot, or None. The graph
        search runs again only after the car has moved a few metres."""
        from parkpilot.app.aids import route_remaining, route_to_target
        pose = self.pose()
        here = (pose.x, pose.y)
        if self._route_at is None or math.hypot(here[0] - self._route_at[0], here[1] - self._route_at[1]) > 3.0:
            self._route = route_to_target(self.scene, here, self.episode.target)
            self._route_at = here
        if self._route is None:
            return None
        return route_remaining(self._route[0], here)

    def _judge(self, ended: bool = False) -> Judgement:
        coll = None
        if self.collision is not None:
            coll = f"{self.collision.kind}: {self.collision.name} at t={self.collision.t:.2f} s"
        return judge(self.scene, self.episode.target, self.pose(), self.params, t=self.t,
                     stopped=self.stopped() and self.ticks > 0, collision=coll, ended=ended,
                     config=self.judge_config())

    def park_distances(self) -> dict[str, float]:
        """Nearest ultrasonic echo per group (front / rear / side), m; inf where nothing is in range."""
        r = self.ultrasonic
        if not r:
            return {}
        groups = self._pdc_groups if self._pdc_groups and len(self._pdc_groups) == len(r) else ["all"] * len(r)
        out: dict[str, float] = {}
        for g, d in zip(groups, r):
            out[g] = min(out.get(g, math.inf), d)
        return out

    def errors(self) -> tuple[float, float]:
        """(distance m, heading error deg) of the car's centre to the target slot."""
        return slot_errors(self.episode.target, self.pose(), self.params)

    # --- ending an episode -------------------------------------------------------------------------
    def can_save(self) -> bool:
        """Worth a file: long enough, and the car moved (an untouched episode holds no work)."""
        return self.ticks > 0 and self.t >= self.options.min_save_s and self.distance_m >= 0.05

    def _why_not(self) -> str:
        if self.distance_m < 0.05:
            return "the car has not moved"
        return f"only {self.t:.1f} s driven"

    def outcome(self, ended_by: str) -> tuple[Judgement, dict]:
        j = self._judge(ended=True)
        d = j.to_dict()
        d.update({"ended_by": ended_by, "end_reason": self.end_reason, "driver": self.driver.name,
                  "episode_s": self.t, "ticks": self.ticks, "distance_driven_m": round(self.distance_m, 3),
                  "seed": self.seed, "target_slot": self.episode.target.id,
                  "collision": None if self.collision is None else dataclasses.asdict(self.collision),
                  "accept_bound": {"position_m": self.options.judge.accept_position_m,
                                   "heading_deg": self.options.judge.accept_heading_deg},
                  "timeout": {"budget_s": round(self.timeout_budget_s, 3), "from_s": self.moved_at}})
        return j, d

    def save(self, ended_by: str = "user") -> SaveResult:
        """Save the current episode (judged now). Does not start the next one."""
        if self.state == "closed":
            return SaveResult(False, None, "session closed")
        j, outcome = self.outcome(ended_by)
        if self.writer is None:
            msg = "not recording: nothing saved" if not self.options.record else \
                f"not saved (recording failed earlier: {self.record_error})"
            return SaveResult(False, None, msg, j, error=self.options.record)
        if not self.can_save():
            self._drop_writer(close=False)
            return SaveResult(False, None, f"episode {self.index + 1} not saved ({self._why_not()})", j)
        if self.options.keep_only_accepted and not j.accepted:
            self._drop_writer(close=False)
            return SaveResult(False, None, f"not accepted ({j.outcome.value}, {j.position_error_m:.2f} m, "
                                           f"{j.heading_error_deg:.1f} deg): discarded", j)
        writer, self.writer = self.writer, None
        try:
            path = writer.finish(outcome)
        except (RecordingError, OSError) as exc:
            return SaveResult(False, None, f"SAVE FAILED: {exc}", j, error=True)
        self.saved.append(path)
        return SaveResult(True, path, f"saved episode {self.index + 1}: {path.name} ({j.outcome.value})", j)

    def _recording_failed(self, exc: BaseException) -> None:
        """The disk failed mid-episode (full, removed, read-only): stop recording this episode, keep its
        .partial for `recordings recover`, say so in red, drive on. The next episode tries again."""
        partial = getattr(self.writer, "partial_path", None)
        self.record_error = str(exc)
        self.loop.recorder = None
        self._drop_writer(close=True)
        kept = f"; {partial.name} kept for `parkpilot recordings recover`" if partial is not None and \
            partial.exists() else ""
        self.say("error", f"RECORDING STOPPED: {exc}{kept}; driving goes on, the next episode records "
                          f"again")

    def _drop_writer(self, close: bool) -> None:
        writer, self.writer = self.writer, None
        if writer is None:
            return
        try:
            writer.close() if close else writer.discard()
        except (RecordingError, OSError, RuntimeError) as exc:
            self.say("error", f"could not remove the partial file: {exc}")

    def save_and_next(self) -> SaveResult:
        if self.ticks == 0 or not self.can_save():
            r = SaveResult(False, None, f"nothing to save yet ({self._why_not()})")
            self.say("info", r.message)
            if self.state == "ended":            # nothing worth keeping, but the episode is over
                self._drop_writer(close=False)
                self.start_episode()
            return r
        r = self.save("user")
        self.say("error" if r.error else ("ok" if r.saved else "warn"), r.message)
        self.start_episode()
        return r

    def discard_and_restart(self) -> None:
        self._drop_writer(close=False)
        self.say("warn", f"episode {self.index + 1} discarded")
        self.start_episode()

    def close(self, save: bool = True) -> SaveResult | None:
        """End the session: save the current episode (if worth saving) or leave nothing behind."""
        if self.state == "closed":
            return None
        r = None
        if save and self.writer is not None and self.can_save():
            r = self.save("quit")
            self.say("error" if r.error else "ok", r.message)
        else:
            if self.writer is not None:
                self.say("info", f"episode {self.index + 1} not saved ({self._why_not()})")
            self._drop_writer(close=False)
        self.state = "closed"
        self.vehicle.close()
        if self.policy is not None:
            self.policy.close()
        return r

    def abort(self) -> None:
        """After an unexpected error: keep the .partial on disk (recoverable), close everything."""
        self._drop_writer(close=True)
        self.state = "closed"
        if self.policy is not None:
            self.policy.close()
