"""Expert demonstration collection (an episode runner, not a driver): run episodes (SimVehicle + Ekf + ExpertDriver in the DriveLoop),
judge them, record them in the episode format, keep the accepted ones.

    results = collect(CollectConfig(scene="scenes/default.toml", episodes=8, workers=2, out="recordings/x"))
    summary = summarize(results, wall_s)

Episode i uses seed `seed + i`; range "mixed" alternates short/long by the episode's parity. Workers are
spawned processes (safe on every platform); each loads the scene once. One file per episode,
`expert_<scene>_<seed>.mcap`; by default only episodes within the acceptance bound are kept.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from parkpilot.progress import progress_bar
from parkpilot.workers import single_threaded_workers
from parkpilot.errors import ConfigError, PlanningError
from parkpilot.paths import inside, output_dir
from parkpilot.evaluation.outcome import JudgeConfig, Outcome, judge, slot_errors
from parkpilot.types import VehicleParams

if TYPE_CHECKING:
    from parkpilot.backends import BackendConfig
    from parkpilot.drivers.dagger import DaggerConfig
    from parkpilot.drivers.oracle import OracleConfig
    from parkpilot.drivers.policy import PolicyConfig

RANGES = ("short", "long", "mixed")
DRIVERS = ("expert", "policy", "dagger", "oracle")
VEHICLES = ("sim", "sim-can")
CAN_LOG_FORMATS = ("asc", "blf", "log")
PLANNING_FAILURE = "planning_failure"


@dataclass(frozen=True)
class CollectConfig:
    scene: str = "scenes/default.toml"
    episodes: int = 10
    range: str = "mixed"
    seed: int = 0
    workers: int = 1
    out: str = "recordings/expert"
    keep_all: bool = False
    cameras: bool = True                 # render the surround cameras (10 Hz) and record them
    record: bool = True                  # write .mcap files at all
    long_timeout_factor: float = 2.5     # JudgeConfig.timeout_s x this for long-range episodes
    park: str = "reverse"                # reverse | forward | either
    keep_paths: bool = False             # return the driven (ground-truth) path of each episode
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    # The driver (parkpilot eval): the expert, or the model through PolicyDriver (policy: its settings,
    # checkpoint included). Both run behind the Supervisor, engaged by the loop's auto-engage.
    # "oracle": the expert's plan in the model's place, through the same PolicyDriver (drivers/oracle.py;
    # `policy` gives its planning rate and latency, no checkpoint).
    driver: str = "expert"               # expert | policy | dagger | oracle
    policy: PolicyConfig | None = None   # drivers/policy.py; required for driver "policy"
    end_still_s: float = 3.0             # policy: standing still this long (after moving) ends the episode
    vehicle: str = "sim"                 # sim | sim-can (the simulated car behind its CAN bus: sim/can_ecus.py)
    can_log: str = ""                    # sim-can: raw CAN frames beside each recording: asc | blf | log
    # DART-style perturbed demonstrations (drivers/perturb.py): bursts of noise on the expert's commands,
    # scaled by this SIGMA; 0 drives clean. The expert's plan is recorded either way (the expert_plan label).
    perturb: float = 0.0
    # Slot kinds a target may have (scene.SLOT_KINDS: regular, narrow, disabled, ev); empty: any slot.
    target_kinds: tuple[str, ...] = ()
    # driver "dagger" (parkpilot dagger): the policy (`policy`) drives, the expert labels, mixed by beta
    dagger: DaggerConfig | None = None
    # driver "oracle": its settings (drivers/oracle.py: the plan noise); None: OracleConfig()
    oracle: OracleConfig | None = None

    def __post_init__(self):
        if self.range not in RANGES:
            raise ConfigError(f"expected one of {', '.join(RANGES)}, got {self.range!r}", field="range")
        if self.episodes < 0:
            raise ConfigError(f"must be >= 0, got {self.episodes}", field="episodes")
        if self.workers < 1:
            raise ConfigError(f"must be >= 1, got {self.workers}", field="workers")
        if self.driver not in DRIVERS:
            raise ConfigError(f"expected one of {', '.join(DRIVERS)}, got {self.driver!r}", field="driver")
        if self.vehicle not in VEHICLES:
            raise ConfigError(f"expected one of {', '.join(VEHICLES)}, got {self.vehicle!r}", field="vehicle")
        if self.can_log and (self.can_log not in CAN_LOG_FORMATS or self.vehicle != "sim-can"):
            raise ConfigError(f"expected one of {', '.join(CAN_LOG_FORMATS)} with vehicle sim-can, got "
                              f"{self.can_log!r}", field="can_log")
        if self.driver in ("policy", "dagger") and (self.policy is None or not self.policy.checkpoint):
            raise ConfigError(f"the {self.driver} driver needs a PolicyConfig with its checkpoint", field="policy")
        if self.driver == "oracle" and self.policy is None:
            raise ConfigError("the oracle driver needs a PolicyConfig (its planning rate and latency)", field="policy")
        if isinstance(self.perturb, bool) or not isinstance(self.perturb, (int, float)) \
                or not (math.isfinite(self.perturb) and self.perturb >= 0):
            raise ConfigError(f"SIGMA must be a finite number >= 0, got {self.perturb!r}", field="perturb")
        from parkpilot.scene import SLOT_KINDS
        bad = [k for k in self.target_kinds if k not in SLOT_KINDS]
        if bad:
            raise ConfigError(f"expected kinds among {', '.join(SLOT_KINDS)}, got {bad[0]!r}", field="target_kinds")
        if self.perturb > 0 and self.driver != "expert":
            raise ConfigError("perturbs the expert's demonstrations only", field="perturb")
        if self.oracle is not None and self.driver != "oracle":
            raise ConfigError(f"oracle settings with the {self.driver} driver", field="oracle")


@dataclass
class EpisodeResult:
    index: int
    seed: int
    range: str
    outcome: str
    success: bool
    accepted: bool
    position_error_m: float
    heading_error_deg: float
    sim_s: float
    wall_s: float
    ticks: int = 0
    still_s: float = 0.0                 # time the car stood still (|v| < 0.05 m/s, ground truth), s
    frames: int = 0
    bytes: int = 0
    file: str | None = None
    kept: bool = False
    target: str = ""
    detail: str = ""
    collision: str | None = None
    replans: int = 0
    plan_s: float = 0.0
    route_m: float = 0.0
    path: list | None = None             # driven rear-axle path (x, y) every 0.2 s, if asked for
    # the driver and its supervisor (eval): events counted by kind, the policy's planning figures
    driver: str = "expert"
    emergency_stops: int = 0
    soft_stops: int = 0
    takeovers: int = 0
    engage_refusals: int = 0
    engaged_s: float = 0.0
    driver_errors: int = 0
    plans: int = 0
    planner_errors: int = 0
    planner_p50_ms: float | None = None
    planner_p99_ms: float | None = None
    mpc_p99_ms: float | None = None
    ticks_waited: int = 0
    ol_l2_m: float | None = None         # open-loop metrics of the predicted trajectories (policy)
    ol_hausdorff_m: float | None = None
    ol_fourier: float | None = None
    latencies_ms: list | None = None     # every plan's latency (policy), for pooled percentiles
    # Why the episode was not accepted ("" if it was): its outcome when it failed (collision, timeout,
    # planning_failure, target_failure, ...), or which acceptance bound a success missed
    # (position_error, heading_error, position_and_heading_error). See rejection_reason.
    reject_reason: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("path", None)
        d.pop("latencies_ms", None)
        return d


def resolved_config(config: CollectConfig) -> dict:
    """Everything that decides how the episodes are driven: the collection settings, the expert's and
    its planner's (margins, radii, speeds), the vehicle."""
    from parkpilot.config import to_dict
    from parkpilot.drivers.expert import ExpertConfig
    from parkpilot.drivers.planning import PlannerConfig
    expert = ExpertConfig(park=config.park)
    if config.driver == "dagger":        # the labelling expert replans more often (drivers/dagger.py)
        from parkpilot.drivers.dagger import DaggerConfig
        expert = ExpertConfig(park=config.park, max_replans=(config.dagger or DaggerConfig()).max_replans)
    if config.driver == "oracle":        # so does the oracle's (drivers/oracle.py)
        from parkpilot.drivers.oracle import OracleConfig
        expert = ExpertConfig(park=config.park, max_replans=(config.oracle or OracleConfig()).max_replans)
    collect = to_dict(config)
    if config.driver == "expert":        # as before the policy driver existed (--resume compares it)
        for key in ("driver", "policy", "end_still_s"):
            collect.pop(key, None)
    if not config.perturb:               # as before --perturb existed: older run folders still resume
        collect.pop("perturb", None)
    if not config.target_kinds:          # as before target kinds existed: older run folders still resume
        collect.pop("target_kinds", None)
    if config.oracle is None:            # as before the oracle had settings
        collect.pop("oracle", None)
    out = {"collect": collect, "expert": to_dict(expert),
           "planner": to_dict(expert.planner or PlannerConfig(park=config.park)),
           "vehicle": VehicleParams().to_dict()}
    if config.perturb:                   # the bursts' settings decide the episodes too
        out["perturb"] = to_dict(perturb_config(config))
    if config.driver != "expert":
        from parkpilot.safety.supervisor import SupervisorConfig
        out["supervisor"] = to_dict(SupervisorConfig())
    return out


def write_resolved_config(config: CollectConfig, path) -> None:
    import tomli_w
    Path(path).write_text(tomli_w.dumps(resolved_config(config)))


def distance_class(config: CollectConfig, index: int) -> str:
    if config.range != "mixed":
        return config.range
    return "short" if index % 2 == 0 else "long"


# Written next to the recordings by `parkpilot collect`; checked up front like the recordings.
SIDE_FILES = ("collect_config.toml", "summary.json", "episodes.jsonl")


def recording_name(scene_name: str, seed: int, driver: str = "expert") -> str:
    return f"{driver}_{scene_name}_{seed}.mcap"


# --- one episode -------------------------------------------------------------------------------------

_SCENES: dict[str, object] = {}


def _scene(path: str):
    from parkpilot.scene import load_scene
    if path not in _SCENES:
        _SCENES[path] = load_scene(path)
    return _SCENES[path]


@dataclass
class EpisodeStack:
    """The software stack of one headless episode, between `vehicle.read()` and `vehicle.write()`: the
    EKF, the autonomous driver (the expert, or the model through PolicyDriver) and the supervisor. The
    episode runner drives a SimVehicle with it; the process replay (parkpilot/process_replay.py) rebuilds
    it from a recording's metadata and feeds it the recorded sensor streams."""

    estimator: object
    driver: object                       # the autonomous driver: `expert` or `policy`
    supervisor: object
    expert: object | None = None
    policy: object | None = None

    def loop(self, vehicle, recorder=None, goal=None):
        from parkpilot.loop import DriveLoop
        # The supervisor sits between the driver and the car, as in the app; the loop engages it as soon
        # as its checks pass (loop.py: auto-engage), and again after a soft stop has handed back.
        return DriveLoop(vehicle, self.estimator, self.driver, recorder=recorder, goal=goal,
                         supervisor=self.supervisor, auto_engage=True)


def perturb_config(config: CollectConfig):
    from parkpilot.drivers.perturb import PerturbConfig
    return PerturbConfig(sigma=float(config.perturb))


def episode_stack(config: CollectConfig, scene, episode, params: VehicleParams, cameras) -> EpisodeStack:
    """The stack `config` drives `episode` with (`cameras`: the car's calibrations, for the policy)."""
    from parkpilot.estimation import Ekf
    from parkpilot.safety.supervisor import Supervisor
    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    if config.driver == "oracle":
        from parkpilot.drivers.oracle import ExpertPlanPlanner, OracleConfig
        from parkpilot.drivers.policy import PolicyDriver
        ocfg = config.oracle or OracleConfig()
        planner = ExpertPlanPlanner(lambda: ExpertDriver.for_episode(
            scene, episode, params, ExpertConfig(park=config.park, max_replans=ocfg.max_replans)), ocfg,
            seed=episode.seed)
        policy = PolicyDriver(planner, episode.target, cameras, params, config.policy, name="oracle", scene=scene)
        return EpisodeStack(Ekf(params), policy, Supervisor(params=params), policy=policy)
    if config.driver in ("policy", "dagger"):
        from parkpilot.drivers.policy import PolicyDriver
        policy = PolicyDriver.from_checkpoint(config.policy.checkpoint, episode.target, cameras, params,
                                              config.policy, scene=scene)
        if config.driver == "policy":
            return EpisodeStack(Ekf(params), policy, Supervisor(params=params), policy=policy)
        # DAgger: the policy drives (the episode ends as a policy episode does), the expert labels
        from parkpilot.drivers.dagger import DaggerConfig, DaggerDriver
        dcfg = config.dagger or DaggerConfig()
        expert = ExpertDriver.for_episode(scene, episode, params,
                                          ExpertConfig(park=config.park, max_replans=dcfg.max_replans))
        return EpisodeStack(Ekf(params), DaggerDriver(expert, policy, episode.seed, dcfg),
                            Supervisor(params=params), policy=policy)
    from parkpilot.drivers.perturb import PerturbedExpert
    expert = ExpertDriver.for_episode(scene, episode, params, ExpertConfig(park=config.park))
    # The loop drives the wrapper: it records the expert's timed plan every tick and, with --perturb,
    # adds its bursts to the commands (drivers/perturb.py); `expert` stays the planner itself.
    driver = PerturbedExpert(expert, episode.seed, perturb_config(config), params)
    return EpisodeStack(Ekf(params), driver, Supervisor(params=params), expert=expert)


def run_episode(config: CollectConfig, index: int) -> EpisodeResult:
    """Run, judge and (maybe) record episode `index`. Never raises for a bad episode: a start with no
    free path is a planning failure, anything the car hits a collision."""
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig

    t_wall = time.perf_counter()
    scene = _scene(config.scene)
    seed = config.seed + index
    cls = distance_class(config, index)
    params = VehicleParams()
    episode = sample_episode(scene, seed, EpisodeConfig(distance_class=cls,
                                                        target_kinds=tuple(config.target_kinds) or None), params)
    can_log = None
    if config.vehicle == "sim-can":      # the same simulated car, seen through its CAN bus (CanVehicle)
        from parkpilot.sim_can import SimCanVehicle
        if config.record and config.can_log:
            can_log = inside(config.out, recording_name(scene.name, seed, config.driver), field="out")
            can_log = can_log.with_name(f"{can_log.stem}.can.{config.can_log}")
        vehicle = SimCanVehicle(scene, episode, params, SimVehicleConfig(render_cameras=config.cameras),
                                log=str(can_log) if can_log else None)      # the loop sets its mode
    else:
        vehicle = SimVehicle(scene, episode, params, SimVehicleConfig(render_cameras=config.cameras))
    stack = episode_stack(config, scene, episode, params, vehicle.cameras)
    expert, policy, auto = stack.expert, stack.policy, stack.driver
    timeout = config.judge.timeout_s * (config.long_timeout_factor if cls == "long" else 1.0)
    jcfg = JudgeConfig(config.judge.success_position_m, config.judge.success_heading_deg,
                       config.judge.accept_position_m, config.judge.accept_heading_deg, timeout)
    writer = None
    path = inside(config.out, recording_name(scene.name, seed, config.driver), field="out")
    if config.record:
        from parkpilot.recording import EpisodeWriter
        from parkpilot.recording.metadata import sim_episode_metadata
        extra = {"park": config.park}
        if config.perturb:                # process replay rebuilds the same bursts from it
            from parkpilot.config import to_dict
            extra["perturb"] = to_dict(perturb_config(config))
        if policy is not None:
            from parkpilot.config import to_dict
            extra["policy"] = to_dict(config.policy)
        if config.driver == "dagger":
            extra["dagger"] = to_dict(config.dagger) if config.dagger is not None else {}
        if config.oracle is not None:     # process replay rebuilds the same plan noise from it
            extra["oracle"] = to_dict(config.oracle)
        meta = sim_episode_metadata(scene, episode, driver=auto.name, params=params, cameras=vehicle.cameras,
                                    sim_vehicle_config=vehicle.config, extra=extra)
        writer = EpisodeWriter(path, meta)
    loop = stack.loop(vehicle, recorder=writer, goal=episode.target)
    frames = ticks = 0
    driven: list[tuple[float, float]] = []
    track: list[tuple[float, float, float, float]] = []
    kinds: dict[str, int] = {}
    sup_events: list[str] = []
    engaged_s, driver_errors, moved_m, still_since, last_xy = 0.0, 0, 0.0, None, None
    still_s = 0.0
    period = float(getattr(vehicle.config, "control_period", 0.02))
    result_outcome, judgement, collision, detail = None, None, None, ""
    try:
        while True:
            tick = loop.step()
            err = tick.errors.get(auto.name)
            if isinstance(err, PlanningError):
                result_outcome, detail = PLANNING_FAILURE, str(err)
                break
            if err is not None:
                if expert is not None:
                    raise err            # a bug in the scripted expert surfaces, as it always did
                driver_errors += 1       # the policy: a fault the supervisor handles
                detail = detail or f"driver error: {type(err).__name__}: {err}"
            for e in tick.events:
                kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
                if len(sup_events) < 50:
                    sup_events.append(f"{e['t']:.2f}: {e['kind']} {e['from']}->{e['to']} ({', '.join(e['reasons'])})")
            if tick.mode == "engaged":
                engaged_s += period
            ticks += 1
            frames += len(tick.bundle.cameras)
            truth = tick.truth
            if tick.ego is None:             # the EKF has no fix yet: the loop holds the car
                if truth.t >= timeout:
                    judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=True,
                                      config=jcfg)
                    break
                continue
            if config.keep_paths and ticks % 10 == 0:
                driven.append((truth.x, truth.y))
            if policy is not None:
                track.append((truth.t, truth.x, truth.y, truth.yaw))
                if last_xy is not None:
                    moved_m += math.hypot(truth.x - last_xy[0], truth.y - last_xy[1])
                last_xy = (truth.x, truth.y)
            stopped = abs(truth.v) < 0.05
            if stopped:
                still_s += period
            if tick.collisions:
                c = tick.collisions[0]
                collision = f"{c.kind}: {c.name}"
                judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=True,
                                  collision=collision, config=jcfg)
                break
            if expert is not None and expert.done and stopped:
                judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=True,
                                  ended=True, config=jcfg)
                break
            if policy is not None:
                # The model has no "done": it has parked when it stands still for end_still_s after moving.
                still_since = (still_since if still_since is not None else truth.t) if stopped else None
                if still_since is not None and moved_m >= 0.5 and truth.t - still_since >= config.end_still_s:
                    judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=True,
                                      ended=True, config=jcfg)
                    break
            if truth.t >= timeout:
                judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=stopped,
                                  config=jcfg)
                break
    except BaseException:
        if writer is not None:
            writer.close()       # keep the partial: it is evidence of what went wrong
        raise
    finally:
        if policy is not None:
            policy.close()
        vehicle.close()
    truth = vehicle.truth()
    if config.keep_paths:
        driven.append((truth.x, truth.y))
    if judgement is not None:
        outcome = judgement.outcome.value
        success = judgement.outcome is Outcome.SUCCESS
        accepted = bool(judgement.accepted)
        pos, yaw = judgement.position_error_m, judgement.heading_error_deg
        detail = judgement.detail
    else:
        outcome, success, accepted = result_outcome, False, False
        pos, yaw = slot_errors(episode.target, truth.pose, params)
    plan = expert.plans[0] if expert is not None and expert.plans else None
    info = {"outcome": outcome, "success": success, "accepted": accepted, "position_error_m": pos,
            "heading_error_deg": yaw, "t": truth.t, "detail": detail, "collision": collision,
            "replans": expert.replans if expert is not None else 0,
            "events": [f"{t:.2f}: {e}" for t, e in expert.events][:50] if expert is not None else [],
            "plan": plan.info if plan is not None else None, "driver": auto.name,
            "supervisor": {"events": kinds, "first_events": sup_events, "engaged_s": round(engaged_s, 2)}}
    if config.driver == "dagger":
        info["dagger"] = auto.summary()
    if config.perturb and expert is not None:
        info["perturbation"] = {"sigma": config.perturb, "bursts": auto.bursts,
                                "perturbed_ticks": auto.perturbed_ticks}
    figures: dict = {}
    if policy is not None:
        from parkpilot.evaluation.closed_loop import open_loop_metrics
        figures = policy.summary()
        figures.update(open_loop_metrics(policy.plans, np.asarray(track)))
        info["policy"] = dict(figures, driver_errors=driver_errors)
    keep = config.keep_all or accepted
    size, file = 0, None
    if writer is not None:
        if keep:
            writer.finish(info)
            size, file = path.stat().st_size, str(path)
        else:
            writer.discard()
    if can_log is not None and not keep:
        can_log.unlink(missing_ok=True)
    return EpisodeResult(
        index=index, seed=seed, range=cls, outcome=outcome, success=success, accepted=accepted,
        position_error_m=float(pos), heading_error_deg=float(yaw), sim_s=float(truth.t),
        wall_s=time.perf_counter() - t_wall, ticks=ticks, still_s=round(still_s, 2), frames=frames, bytes=size, file=file,
        kept=file is not None, target=f"{episode.target.row}{episode.target.index}", detail=detail,
        collision=collision, replans=expert.replans if expert is not None else 0,
        plan_s=float(plan.info.get("plan_s", 0.0)) if plan is not None else 0.0,
        route_m=float(episode.route_distance_m), path=driven if config.keep_paths else None,
        driver=auto.name, emergency_stops=kinds.get("emergency_stop", 0), soft_stops=kinds.get("soft_stop", 0),
        takeovers=kinds.get("takeover", 0), engage_refusals=kinds.get("engage_refused", 0),
        engaged_s=round(engaged_s, 3), driver_errors=driver_errors, plans=figures.get("plans", 0),
        planner_errors=figures.get("planner_errors", 0), planner_p50_ms=figures.get("planner_p50_ms"),
        planner_p99_ms=figures.get("planner_p99_ms"), mpc_p99_ms=figures.get("mpc_p99_ms"),
        ticks_waited=figures.get("ticks_waited", 0), ol_l2_m=figures.get("ol_l2_m"),
        ol_hausdorff_m=figures.get("ol_hausdorff_m"), ol_fourier=figures.get("ol_fourier"),
        latencies_ms=[round(x * 1e3, 3) for x in policy.stats.latencies_s] if policy is not None else None,
        reject_reason=rejection_reason(outcome, success, accepted, float(pos), float(yaw), jcfg))


def _job(args) -> EpisodeResult:
    config, index = args
    return run_episode(config, index)


# --- many episodes -------------------------------------------------------------------------------------

def collect(config: CollectConfig, progress: bool = True, *, log: bool = False, resume: bool = False,
            backend: BackendConfig | None = None) -> tuple[list[EpisodeResult], float]:
    """Run all episodes (in `workers` spawned processes when > 1); returns results in index order and
    the wall time.

    log: write collect_config.toml first, then episodes.jsonl and summary.json (atomically rewritten)
    as each episode finishes, so a killed run leaves a consistent record of what it finished.
    resume: continue such a run in the same folder: the logged episodes are kept (a recording that was
    finished but not yet logged is read back), the others run again; the resolved configuration
    must match the one the folder was started with.
    backend: where the episodes run (parkpilot/backends.py: local processes, the default, or Ray)."""
    from parkpilot.scene import load_scene
    scene = load_scene(config.scene)          # validate up front: a bad file is one clear error
    out = Path(config.out)
    done: dict[int, EpisodeResult] = {}
    if config.record or log:
        output_dir(out, field="out")
    if resume:
        if not (config.record and log):
            raise ConfigError("--resume needs a recorded run (not --no-record)", field="resume")
        done = _resume_state(config, scene.name)
    elif config.record:
        taken = [out / name for name in SIDE_FILES] if log else []
        for i in range(config.episodes):
            f = inside(out, recording_name(scene.name, config.seed + i, config.driver), field="out")
            taken += [f, f.with_name(f.name + ".partial")]
            if config.can_log:
                taken.append(f.with_name(f"{f.stem}.can.{config.can_log}"))
        for p in taken:
            if p.exists():
                raise ConfigError(f"{p} already exists; nothing is overwritten: choose another --out "
                                  f"or --seed, or continue that run with --resume", source=str(out),
                                  field="out")
    run_log = RunLog(out, config, done) if log else None
    if run_log is not None:
        run_log.start(resumed=resume)
    todo = [(config, i) for i in range(config.episodes) if i not in done]
    on_result = None if run_log is None else (lambda k, r: run_log.add(r))
    results, wall = run_jobs(todo, config.workers, progress, on_result=on_result, backend=backend)
    all_results = sorted(list(done.values()) + results, key=lambda r: r.index)
    if run_log is not None:
        run_log.finish(wall)
    return all_results, wall


# --- the run's log: written as episodes finish, read back by --resume ----------------------------------

def atomic_write_text(path: Path, text: str) -> None:
    """Write `path` whole or not at all (temp file, fsync, rename over the old version)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _comparable(resolved: dict) -> dict:
    """The resolved configuration without what may differ between a run and its resumption (the number
    of workers and how the output folder was spelled): everything that decides the episodes."""
    import copy
    d = copy.deepcopy(resolved)
    for key in ("workers", "out"):
        d.get("collect", {}).pop(key, None)
    return d


def _resolved_roundtrip(config: CollectConfig) -> dict:
    import tomllib

    import tomli_w
    return tomllib.loads(tomli_w.dumps(resolved_config(config)))


def _resume_state(config: CollectConfig, scene_name: str) -> dict[int, EpisodeResult]:
    """Episodes the killed run finished (logged, or recorded but not logged yet); removes the .partial
    files of episodes that will run again (they are re-run from the same seed)."""
    import tomllib
    out = Path(config.out)
    cfg_file = out / "collect_config.toml"
    if not cfg_file.is_file():
        raise ConfigError("nothing to resume: no collect_config.toml in this folder", source=str(out),
                          field="resume")
    try:
        stored = tomllib.loads(cfg_file.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read it ({exc})", source=str(cfg_file)) from None
    want, have = _comparable(_resolved_roundtrip(config)), _comparable(stored)
    if want != have:
        diff = _first_difference(have, want)
        raise ConfigError(f"the run in this folder was started with a different configuration "
                          f"({diff}); resume with the same options", source=str(cfg_file), field="resume")
    done: dict[int, EpisodeResult] = {}
    log_file = out / "episodes.jsonl"
    if log_file.exists():
        import json
        names = {f.name for f in fields(EpisodeResult)}
        for n, line in enumerate(log_file.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                r = EpisodeResult(**{k: v for k, v in d.items() if k in names})
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"line {n} is not an episode result ({exc})", source=str(log_file)) from None
            if not (isinstance(r.index, int) and 0 <= r.index < config.episodes):
                raise ConfigError(f"line {n}: episode index {r.index!r} is not in this run",
                                  source=str(log_file))
            if r.kept and not (r.file and Path(r.file).name and (out / Path(r.file).name).exists()):
                continue                 # logged as kept, but its file is gone: run it again
            done[r.index] = r
    for i in range(config.episodes):
        if i in done:
            continue
        f = inside(out, recording_name(scene_name, config.seed + i, config.driver), field="out")
        if f.exists():                   # finished and renamed, killed before it was logged
            done[i] = result_from_recording(f, config, i)
            continue
        partial = f.with_name(f.name + ".partial")
        if partial.exists():             # the episode was cut short; it runs again from its seed
            partial.unlink()
    return done


def _first_difference(a, b, path: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{path}.{k}" if path else k)
    return f"{path}: was {a!r}, now {b!r}"


def rejection_reason(outcome: str, success: bool, accepted: bool, position_error_m: float,
                     heading_error_deg: float, judge: JudgeConfig) -> str:
    """Why an episode was not kept by default ("" if accepted): a failed episode's outcome, or the
    acceptance bound (judge.accept_position_m / accept_heading_deg) a successful one missed."""
    if accepted:
        return ""
    if not success:
        return outcome or "unknown"
    pos = position_error_m > judge.accept_position_m
    yaw = heading_error_deg > judge.accept_heading_deg
    if pos and yaw:
        return "position_and_heading_error"
    return "position_error" if pos else ("heading_error" if yaw else "not_accepted")


def result_from_recording(path: Path, config: CollectConfig, index: int) -> EpisodeResult:
    """The result of an episode whose recording was finished but not logged (the run was killed in
    between), from the recording's own outcome record."""
    from parkpilot.errors import RecordingError
    from parkpilot.recording import EpisodeReader
    try:
        reader = EpisodeReader(path)
    except RecordingError as exc:
        raise ConfigError(f"cannot resume: {exc}", source=str(path)) from None
    o = reader.outcome or {}
    frames = sum(n for t, n in reader.topics().items() if t.startswith("/camera/"))
    target = reader.metadata.target_slot
    return EpisodeResult(
        index=index, seed=config.seed + index, range=distance_class(config, index),
        outcome=str(o.get("outcome", "")), success=bool(o.get("success")), accepted=bool(o.get("accepted")),
        position_error_m=float(o.get("position_error_m") or 0.0),
        heading_error_deg=float(o.get("heading_error_deg") or 0.0), sim_s=float(o.get("t") or 0.0),
        wall_s=0.0, ticks=reader.ticks, frames=frames, bytes=path.stat().st_size, file=str(path), kept=True,
        target=f"{target.get('row', '')}{target.get('index', '')}", detail=str(o.get("detail", "")),
        collision=o.get("collision"), replans=int(o.get("replans") or 0),
        reject_reason=rejection_reason(str(o.get("outcome", "")), bool(o.get("success")), bool(o.get("accepted")),
                                       float(o.get("position_error_m") or 0.0),
                                       float(o.get("heading_error_deg") or 0.0), config.judge))


class RunLog:
    """collect_config.toml, episodes.jsonl and summary.json of one run folder, kept current."""

    def __init__(self, out: Path, config: CollectConfig, done: dict[int, EpisodeResult]):
        self.out, self.config = out, config
        self.results: dict[int, EpisodeResult] = dict(done)
        self.resumed_from = len(done)
        self.t0 = time.perf_counter()

    def start(self, resumed: bool) -> None:
        if not resumed:
            write_resolved_config(self.config, self.out / "collect_config.toml")
        self._write(complete=False)

    def add(self, result: EpisodeResult) -> None:
        self.results[result.index] = result
        self._write(complete=False)

    def finish(self, wall: float) -> None:
        self._write(complete=True, wall=wall)

    def summary(self, *, complete: bool, wall: float | None = None) -> dict:
        rs = [self.results[k] for k in sorted(self.results)]
        wall = time.perf_counter() - self.t0 if wall is None else wall
        return run_summary(self.config, rs, wall, complete=complete, resumed_with=self.resumed_from)

    def _write(self, *, complete: bool, wall: float | None = None) -> None:
        import json
        rs = [self.results[k] for k in sorted(self.results)]
        # summary first: whoever reads the log after it never sees a summary older than that log
        atomic_write_text(self.out / "summary.json",
                          json.dumps(self.summary(complete=complete, wall=wall), indent=2) + "\n")
        atomic_write_text(self.out / "episodes.jsonl", "".join(json.dumps(r.to_dict()) + "\n" for r in rs))


def run_jobs(jobs: list[tuple[CollectConfig, int]], workers: int, progress: bool = True, *,
             on_result: Callable[[int, EpisodeResult], None] | None = None,
             backend: BackendConfig | None = None) -> tuple[list[EpisodeResult], float]:
    """Run (config, episode index) jobs, in `workers` spawned processes when > 1, or as Ray tasks with
    `backend` BackendConfig(kind="ray") (parkpilot/backends.py); returns the results in the order of
    `jobs` and the wall time. `on_result(k, result)` is called in this process as each job finishes.
    Worker processes die with this one (see _worker_init)."""
    t0 = time.perf_counter()
    done: dict[int, EpisodeResult] = {}
    bar = progress_bar(len(jobs), progress, unit="ep", desc="collect")

    def finished(k: int, result: EpisodeResult) -> None:
        done[k] = result
        if on_result is not None:
            on_result(k, result)
        _tick_bar(bar, list(done.values()))

    try:
        if backend is not None and backend.kind == "ray":
            from parkpilot.backends import run_ray
            run_ray(jobs, workers, backend, finished)
        elif workers <= 1 or len(jobs) <= 1:
            for k, job in enumerate(jobs):
                finished(k, _job(job))
        else:
            ctx = mp.get_context("spawn")
            with single_threaded_workers(), ProcessPoolExecutor(
                    max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_worker_init,
                    initargs=(os.getpid(),)) as pool:
                futures = {pool.submit(_job, job): k for k, job in enumerate(jobs)}
                for f in as_completed(futures):
                    finished(futures[f], f.result())
    finally:
        if bar is not None:
            bar.close()
    results = [done[k] for k in range(len(jobs))]
    return results, time.perf_counter() - t0


def _worker_init(parent_pid: int | None = None) -> None:
    """In each worker process: die with the parent. On Linux the kernel sends SIGKILL when the parent
    exits (prctl PR_SET_PDEATHSIG); everywhere a watchdog thread exits when the parent pid changes
    (the worker was re-parented). A killed `collect` therefore leaves no worker running."""
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


PR_SET_PDEATHSIG = 1
WATCHDOG_PERIOD_S = 0.5


def _die_with_parent(parent_pid: int) -> None:
    import signal
    import threading
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass                               # the watchdog below still covers it
    if os.getppid() != parent_pid:             # the parent died before the prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()




def _tick_bar(bar, results: list[EpisodeResult]) -> None:
    if bar is None:
        return
    n = len(results)
    ok = sum(r.success for r in results)
    acc = sum(r.accepted for r in results)
    col = sum(r.outcome == Outcome.COLLISION.value for r in results)
    bar.set_postfix_str(f"success {ok}/{n} accepted {acc} collisions {col}", refresh=False)
    bar.update(1)


def run_summary(config: CollectConfig, results: list[EpisodeResult], wall_s: float, *, complete: bool = True,
                resumed_with: int = 0) -> dict:
    """summarize() plus what the run was (what `parkpilot collect` prints and writes to summary.json).
    `resumed_with`: episodes taken over from the killed run this one resumed (their wall time is not
    in wall_s)."""
    s = summarize(results, wall_s, config.workers, resumed_with=resumed_with)
    s.update({"scene": config.scene, "range": config.range, "seed": config.seed, "out": config.out,
              "cameras": config.cameras, "planned_episodes": config.episodes, "complete": complete,
              "resumed_with": resumed_with or None})
    return s


def summarize(results: list[EpisodeResult], wall_s: float, workers: int = 1, resumed_with: int = 0) -> dict:
    """`resumed_with`: how many of `results` an earlier attempt ran, outside `wall_s`."""
    n = len(results)
    # the rate of this attempt: its wall time covers only the episodes it ran (a resumed run that found
    # every episode done ran none in a few ms, which would otherwise be millions a minute)
    ran = n - resumed_with

    def rate(k: int) -> float:
        return round(k / n, 4) if n else 0.0

    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
    sim = sum(r.sim_s for r in results)
    ep_wall = sum(r.wall_s for r in results)
    succ = [r for r in results if r.success]
    summary = {
        "episodes": n,
        "success": len(succ),
        "tsr": rate(len(succ)),
        "accepted": sum(r.accepted for r in results),
        "accept_rate": rate(sum(r.accepted for r in results)),
        "collisions": outcomes.get(Outcome.COLLISION.value, 0),
        "planning_failures": outcomes.get(PLANNING_FAILURE, 0),
        "timeouts": outcomes.get(Outcome.TIMEOUT.value, 0),
        "outcomes": outcomes,
        "kept": sum(r.kept for r in results),
        "mean_time_s": round(sim / n, 2) if n else 0.0,
        # Standing still (waiting for the first estimate, at cusps, shifting, pre-steering), per episode.
        "mean_still_s": round(sum(r.still_s for r in results) / n, 2) if n else 0.0,
        "mean_position_error_m": round(float(np.mean([r.position_error_m for r in succ])), 4) if succ else None,
        "mean_heading_error_deg": round(float(np.mean([r.heading_error_deg for r in succ])), 3) if succ else None,
        "max_position_error_m": round(max(r.position_error_m for r in succ), 4) if succ else None,
        "max_heading_error_deg": round(max(r.heading_error_deg for r in succ), 3) if succ else None,
        "frames": sum(r.frames for r in results),
        "bytes": sum(r.bytes for r in results),
        "sim_s": round(sim, 1),
        "wall_s": round(wall_s, 2),
        "episodes_per_min": round(60.0 * ran / wall_s, 2) if wall_s > 0 and ran > 0 else 0.0,
        # Simulated seconds per wall second of one worker (cameras included when rendered).
        "realtime_factor": round(sim / ep_wall, 2) if ep_wall > 0 else 0.0,
        "mean_plan_s": round(float(np.mean([r.plan_s for r in results])), 3) if n else 0.0,
        "workers": workers,
    }
    by_range = {}
    for cls in ("short", "long"):
        rs = [r for r in results if r.range == cls]
        if rs:
            by_range[cls] = {"episodes": len(rs), "tsr": round(sum(r.success for r in rs) / len(rs), 4),
                             "accept_rate": round(sum(r.accepted for r in rs) / len(rs), 4),
                             "collisions": sum(r.outcome == Outcome.COLLISION.value for r in rs),
                             "mean_time_s": round(sum(r.sim_s for r in rs) / len(rs), 2),
                             "mean_still_s": round(sum(r.still_s for r in rs) / len(rs), 2)}
    summary["by_range"] = by_range
    reasons: dict[str, int] = {}
    for r in results:
        if not r.accepted:
            # (a log written before reasons existed: the outcome, or "accuracy" for a success)
            why = r.reject_reason or (r.outcome if not r.success else "accuracy")
            reasons[why] = reasons.get(why, 0) + 1
    summary["rejections"] = dict(sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0])))
    failures = [{"seed": r.seed, "range": r.range, "outcome": r.outcome, "reason": r.reject_reason,
                 "target": r.target,
                 "position_error_m": round(r.position_error_m, 3), "heading_error_deg": round(r.heading_error_deg, 2),
                 "detail": r.detail[:160]} for r in results if not r.accepted]
    summary["not_accepted"] = failures[:50]
    return summary

