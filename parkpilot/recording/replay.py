"""Replay a recording: re-simulate it (determinism check) or play its streams through the estimator.

- `check_determinism(path)`: a simulator recording holds the scene text, the seed, the EpisodeConfig
  (metadata extra["episode_config"]) and the final command of every tick. Rebuilding the scene and the
  episode from them and feeding the recorded commands to a fresh SimVehicle must reproduce the recorded
  ground truth exactly (the simulator is bit-for-bit deterministic); the report gives the largest pose
  difference.
- `play(path)`: for any recording, simulator or real car (no ground truth, no simulator needed): the
  recorded sensor streams go through the same EgoState estimator the car runs (the EKF), tick by tick,
  as the live loop saw them. The report gives the estimated path; `on_tick` lets later work run the
  model or the supervisor on the same ticks.

The simulator is imported lazily, inside the functions that need it: reading recordings (learning,
real-car tools) never pulls in the simulator.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from parkpilot.errors import ConfigError, RecordingError
from parkpilot.recording import codec
from parkpilot.recording.reader import EpisodeReader
from parkpilot.recording.records import Tick
from parkpilot.types import Command, EgoState, Gear, VehicleParams

DEFAULT_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class CheckReport:
    path: str
    ticks: int                           # ticks in the recording
    compared: int                        # ticks whose ground truth was compared
    max_position_diff_m: float
    max_yaw_diff_rad: float
    max_speed_diff_mps: float
    first_diff_tick: int | None          # first tick with any difference (None: identical)
    sensor_mismatches: int               # ticks whose re-simulated sensor samples differ (info only)
    collision_recorded: bool
    collision_resimulated: bool
    tolerance_m: float                   # for position (m), heading (rad), speed (m/s) and the rest
    ok: bool
    max_other_diff: float = 0.0          # largest difference in yaw rate, accel, wheel/steering angle, pedals
    time_diffs: int = 0                  # ticks whose re-simulated or recorded truth time differs
    uncompared_ticks: int = 0            # ticks that could not be compared (no ground truth): never OK
    first_uncompared_tick: int | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class PlayReport:
    path: str
    ticks: int
    duration_s: float
    has_ground_truth: bool
    initialized_at_s: float | None       # when the estimator produced its first state
    path_length_m: float                 # along the estimated path
    start: list[float] | None            # estimated [x, y, yaw] first / last
    end: list[float] | None
    camera_frames: dict[str, int] = field(default_factory=dict)
    max_diff_to_recorded_ego_m: float | None = None     # re-run estimator vs the ego state recorded live
    max_diff_to_truth_m: float | None = None            # estimator vs ground truth (simulator only)
    estimated_path: list[list[float]] = field(default_factory=list)   # [t, x, y, yaw, v], decimated

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- rebuilding a simulator episode -----------------------------------------------------------------

@dataclass
class SimSetup:
    scene: Any
    episode: Any
    params: VehicleParams
    vehicle_config: Any


def sim_setup(reader: EpisodeReader, *, render_cameras: bool = False) -> SimSetup:
    """Scene, episode, vehicle parameters and SimVehicleConfig exactly as the recording was made."""
    from parkpilot.config import from_dict
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.scene import parse_scene
    from parkpilot.sim.vehicle import SimVehicleConfig

    meta, src = reader.metadata, str(reader.path)
    if not meta.scene_text:
        raise RecordingError("the recording holds no scene text, so it cannot be re-simulated",
                             source=src, field="parkpilot.episode.scene_text")
    if meta.seed is None:
        raise RecordingError("the recording holds no seed, so it cannot be re-simulated", source=src,
                             field="parkpilot.episode.seed")
    cfg_dict = meta.extra.get("episode_config")
    if not isinstance(cfg_dict, dict):
        raise RecordingError("no episode configuration recorded (expected extra.episode_config, written "
                             "by `parkpilot drive`)", source=src, field="parkpilot.episode.extra.episode_config")
    scene = parse_scene(meta.scene_text, f"{src}:scene_text")
    if meta.scene_sha256 and scene.sha256 != meta.scene_sha256:
        raise RecordingError("scene text does not match its recorded sha256", source=src,
                             field="parkpilot.episode.scene_sha256")
    try:
        cfg = from_dict(EpisodeConfig, cfg_dict, source=src, prefix="extra.episode_config")
        params = from_dict(VehicleParams, meta.vehicle, source=src, prefix="vehicle") if meta.vehicle \
            else VehicleParams()
        vdict = meta.extra.get("sim_vehicle_config")
        vcfg = from_dict(SimVehicleConfig, vdict, source=src, prefix="extra.sim_vehicle_config") \
            if isinstance(vdict, dict) else SimVehicleConfig()
    except ConfigError as exc:
        raise RecordingError(exc.message, source=src, field=exc.field) from None
    vcfg = dataclasses.replace(vcfg, render_cameras=render_cameras)
    episode = sample_episode(scene, int(meta.seed), cfg, params)
    tid = meta.target_slot.get("id") if meta.target_slot else None
    if tid is not None and tid != episode.target.id:
        raise RecordingError(f"re-sampled episode has target slot {episode.target.id}, the recording "
                             f"{tid}: the episode sampling changed since it was recorded", source=src,
                             field="parkpilot.episode.target_slot")
    return SimSetup(scene, episode, params, vcfg)


def _sensor_key(bundle) -> tuple:
    if bundle is None:
        return ()
    return tuple(tuple(getattr(bundle, name)) for name in codec.SENSOR_TOPICS)


def _same_sensors(a, b) -> bool:
    """Sample-for-sample equality (NaN == NaN: the recording stores non-finite values as null)."""
    ka, kb = _sensor_key(a), _sensor_key(b)
    if len(ka) != len(kb):
        return False
    for la, lb in zip(ka, kb):
        if len(la) != len(lb):
            return False
        for sa, sb in zip(la, lb):
            if type(sa) is not type(sb):
                return False
            for fa, fb in zip(dataclasses.astuple(sa), dataclasses.astuple(sb)):
                if fa != fb and not _both_nan(fa, fb) and not _same_tuple(fa, fb):
                    return False
    return True


def _both_nan(a, b) -> bool:
    return isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)


def _same_tuple(a, b) -> bool:
    if not (isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b)):
        return False
    return all(x == y or _both_nan(x, y) for x, y in zip(a, b))


def check_determinism(path: str | Path, *, tolerance_m: float = DEFAULT_TOLERANCE_M,
                      progress: Callable[[int], None] | None = None) -> CheckReport:
    """Re-simulate a simulator recording from its seed and recorded final commands; compare the ground
    truth of every tick. Raises RecordingError if the file is not a re-simulatable recording."""
    from parkpilot.sim.vehicle import SimVehicle

    reader = EpisodeReader(path)
    src = str(reader.path)
    if codec.GROUND_TRUTH not in reader.topics():
        raise RecordingError("no ground truth in this recording (a real-car drive?): nothing to "
                             "re-simulate; use `parkpilot replay FILE` to play its streams", source=src)
    setup = sim_setup(reader)
    vehicle = SimVehicle(setup.scene, setup.episode, setup.params, setup.vehicle_config)
    max_pos = max_yaw = max_v = 0.0
    first_diff: int | None = None
    compared = mismatches = n = 0
    collided = False
    uncompared: list[int] = []
    max_other = 0.0
    time_diffs = 0
    for tick in reader.iter_ticks(decode_images=False):
        n += 1
        bundle = vehicle.read()
        collided = collided or bool(vehicle.new_collisions)
        rec = tick.truth
        if rec is None:
            uncompared.append(tick.index)            # a tick without ground truth cannot be checked
            if first_diff is None:
                first_diff = tick.index
        else:
            sim = vehicle.truth()
            dp = math.hypot(sim.x - rec.x, sim.y - rec.y)
            dyaw = abs(math.remainder(sim.yaw - rec.yaw, 2 * math.pi))
            dv = abs(sim.v - rec.v)
            # the rest of the ground truth: rates, actuators, gear (every field is compared)
            others = [abs(getattr(sim, k) - getattr(rec, k)) for k in _TRUTH_FIELDS]
            d_other = max(others) if others else 0.0
            if sim.gear != rec.gear:
                d_other = math.inf
            if not all(math.isfinite(d) for d in (dp, dyaw, dv)):
                dp = dyaw = dv = math.inf
            if not math.isfinite(d_other):
                d_other = math.inf
            time_diff = sim.t != rec.t or tick.t != rec.t
            time_diffs += time_diff
            if (dp or dyaw or dv or d_other or time_diff) and first_diff is None:
                first_diff = tick.index
            max_pos, max_yaw, max_v = max(max_pos, dp), max(max_yaw, dyaw), max(max_v, dv)
            max_other = max(max_other, d_other)
            compared += 1
        if tick.bundle is not None and not _same_sensors(bundle, tick.bundle):
            mismatches += 1
        if tick.final is not None:
            vehicle.write(tick.final)
        if progress is not None:
            progress(n)
    vehicle.close()
    outcome = reader.outcome or {}
    recorded_collision = outcome.get("outcome") == "collision"
    # OK only if every tick was compared and every compared quantity agrees within the tolerance
    ok = (n > 0 and compared == n and not uncompared and time_diffs == 0 and max_pos <= tolerance_m
          and max_yaw <= tolerance_m and max_v <= tolerance_m and max_other <= tolerance_m)
    return CheckReport(src, n, compared, max_pos, max_yaw, max_v, first_diff, mismatches,
                       recorded_collision, collided, tolerance_m, ok, max_other_diff=max_other,
                       time_diffs=time_diffs, uncompared_ticks=len(uncompared),
                       first_uncompared_tick=uncompared[0] if uncompared else None)


_TRUTH_FIELDS = ("yaw_rate", "accel", "wheel_angle", "steering_wheel_angle", "throttle", "brake")


# --- playing the recorded streams ---------------------------------------------------------------------

def default_estimator(reader: EpisodeReader):
    """The EKF with the recording's vehicle parameters (it yields None until its first GNSS fix)."""
    from parkpilot.config import from_dict
    from parkpilot.estimation import Ekf, EkfConfig
    meta = reader.metadata
    params = from_dict(VehicleParams, meta.vehicle, source=str(reader.path), prefix="vehicle") \
        if meta.vehicle else VehicleParams()
    return Ekf(params, EkfConfig())


def iter_replay(reader: EpisodeReader, estimator=None, *, decode_images: bool = False
                ) -> Iterator[tuple[Tick, EgoState | None]]:
    """(recorded tick, re-estimated ego state or None before the estimator initialises), in order."""
    est = estimator if estimator is not None else default_estimator(reader)
    for tick in reader.iter_ticks(decode_images=decode_images):
        ego = est.process(tick.bundle) if tick.bundle is not None else None
        yield tick, ego


def play(path: str | Path, estimator=None, *, on_tick: Callable[[Tick, EgoState | None], None] | None = None,
         path_every: int = 5) -> PlayReport:
    """Run the recorded sensor streams through the estimator (the EKF by default) and report the path."""
    reader = EpisodeReader(path)
    topics = reader.topics()
    has_truth = codec.GROUND_TRUTH in topics
    cams = {t[len(codec.CAMERA_PREFIX):]: n for t, n in topics.items() if t.startswith(codec.CAMERA_PREFIX)}
    init_t = None
    first_t = last_t = None
    prev = None
    length = 0.0
    d_ego = d_truth = None
    path_pts: list[list[float]] = []
    start = end = None
    n = 0
    for tick, ego in iter_replay(reader, estimator):
        n += 1
        first_t = tick.t if first_t is None else first_t
        last_t = tick.t
        if on_tick is not None:
            on_tick(tick, ego)
        if ego is None or not (math.isfinite(ego.x) and math.isfinite(ego.y)):
            continue
        if init_t is None:
            init_t = tick.t - first_t
            start = [ego.x, ego.y, ego.yaw]
        end = [ego.x, ego.y, ego.yaw]
        if prev is not None:
            length += math.hypot(ego.x - prev[0], ego.y - prev[1])
        prev = (ego.x, ego.y)
        if tick.ego is not None and math.isfinite(tick.ego.x):
            d = math.hypot(ego.x - tick.ego.x, ego.y - tick.ego.y)
            d_ego = d if d_ego is None else max(d_ego, d)
        if tick.truth is not None:
            d = math.hypot(ego.x - tick.truth.x, ego.y - tick.truth.y)
            d_truth = d if d_truth is None else max(d_truth, d)
        if (n - 1) % max(path_every, 1) == 0:
            path_pts.append([tick.t, ego.x, ego.y, ego.yaw, ego.v])
    return PlayReport(str(reader.path), n, 0.0 if first_t is None else last_t - first_t, has_truth, init_t,
                      length, start, end, cams, d_ego, d_truth, path_pts)


def final_commands(reader: EpisodeReader) -> list[Command]:
    """The command that reached the car in each tick (P with full brake where none was recorded)."""
    out, last = [], Command(0.0, 0.0, 1.0, Gear.P)
    for tick in reader.iter_ticks(decode_images=False):
        last = tick.final if tick.final is not None else last
        out.append(last)
    return out
