"""Expert demonstration collection (an episode runner, not a driver): run episodes (SimVehicle + Ekf + ExpertDriver in the DriveLoop),
judge them, record them in the episode format, keep the accepted ones.

    results = collect(CollectConfig(scene="scenes/default.toml", episodes=8, workers=2, out="recordings/x"))
    summary = summarize(results, wall_s)

Episode i uses seed `seed + i`; range "mixed" alternates short/long by the episode's parity. Workers are
spawned processes (safe on every platform); each loads the scene once. One file per episode,
`expert_<scene>_<seed>.mcap`; by default only episodes within the acceptance bound are kept.
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from parkpilot.errors import ConfigError, PlanningError
from parkpilot.evaluation.outcome import JudgeConfig, Outcome, judge, slot_errors
from parkpilot.types import VehicleParams

RANGES = ("short", "long", "mixed")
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

    def __post_init__(self):
        if self.range not in RANGES:
            raise ConfigError(f"expected one of {', '.join(RANGES)}, got {self.range!r}", field="range")
        if self.episodes < 0:
            raise ConfigError(f"must be >= 0, got {self.episodes}", field="episodes")
        if self.workers < 1:
            raise ConfigError(f"must be >= 1, got {self.workers}", field="workers")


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

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("path", None)
        return d


def resolved_config(config: CollectConfig) -> dict:
    """Everything that decides how the episodes are driven: the collection settings, the expert's and
    its planner's (margins, radii, speeds), the vehicle."""
    from parkpilot.config import to_dict
    from parkpilot.drivers.expert import ExpertConfig
    from parkpilot.drivers.planning import PlannerConfig
    expert = ExpertConfig(park=config.park)
    return {"collect": to_dict(config), "expert": to_dict(expert),
            "planner": to_dict(expert.planner or PlannerConfig(park=config.park)),
            "vehicle": VehicleParams().to_dict()}


def write_resolved_config(config: CollectConfig, path) -> None:
    import tomli_w
    Path(path).write_text(tomli_w.dumps(resolved_config(config)))


def distance_class(config: CollectConfig, index: int) -> str:
    if config.range != "mixed":
        return config.range
    return "short" if index % 2 == 0 else "long"


# Written next to the recordings by `parkpilot collect`; checked up front like the recordings.
SIDE_FILES = ("collect_config.toml", "summary.json", "episodes.jsonl")


def recording_name(scene_name: str, seed: int) -> str:
    return f"expert_{scene_name}_{seed}.mcap"


# --- one episode -------------------------------------------------------------------------------------

_SCENES: dict[str, object] = {}


def _scene(path: str):
    from parkpilot.scene import load_scene
    if path not in _SCENES:
        _SCENES[path] = load_scene(path)
    return _SCENES[path]


def run_episode(config: CollectConfig, index: int) -> EpisodeResult:
    """Run, judge and (maybe) record episode `index`. Never raises for a bad episode: a start with no
    free path is a planning failure, anything the car hits a collision."""
    from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
    from parkpilot.episode import EpisodeConfig, sample_episode
    from parkpilot.estimation import Ekf
    from parkpilot.loop import DriveLoop
    from parkpilot.sim.vehicle import SimVehicle, SimVehicleConfig

    t_wall = time.perf_counter()
    scene = _scene(config.scene)
    seed = config.seed + index
    cls = distance_class(config, index)
    params = VehicleParams()
    episode = sample_episode(scene, seed, EpisodeConfig(distance_class=cls), params)
    vehicle = SimVehicle(scene, episode, params, SimVehicleConfig(render_cameras=config.cameras))
    ekf = Ekf(params)
    expert = ExpertDriver.for_episode(scene, episode, params, ExpertConfig(park=config.park))
    timeout = config.judge.timeout_s * (config.long_timeout_factor if cls == "long" else 1.0)
    jcfg = JudgeConfig(config.judge.success_position_m, config.judge.success_heading_deg,
                       config.judge.accept_position_m, config.judge.accept_heading_deg, timeout)
    writer = None
    path = Path(config.out) / recording_name(scene.name, seed)
    if config.record:
        from parkpilot.recording import EpisodeWriter
        from parkpilot.recording.metadata import sim_episode_metadata
        meta = sim_episode_metadata(scene, episode, driver="expert", params=params, cameras=vehicle.cameras,
                                    sim_vehicle_config=vehicle.config, extra={"park": config.park})
        writer = EpisodeWriter(path, meta)
    loop = DriveLoop(vehicle, ekf, expert, recorder=writer, mode="autonomous", goal=episode.target)
    frames = ticks = 0
    driven: list[tuple[float, float]] = []
    result_outcome, judgement, collision, detail = None, None, None, ""
    try:
        while True:
            try:
                tick = loop.step()
            except PlanningError as exc:
                result_outcome, detail = PLANNING_FAILURE, str(exc)
                break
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
            stopped = abs(truth.v) < 0.05
            if tick.collisions:
                c = tick.collisions[0]
                collision = f"{c.kind}: {c.name}"
                judgement = judge(scene, episode.target, truth.pose, params, t=truth.t, stopped=True,
                                  collision=collision, config=jcfg)
                break
            if expert.done and stopped:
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
    plan = expert.plans[0] if expert.plans else None
    info = {"outcome": outcome, "success": success, "accepted": accepted, "position_error_m": pos,
            "heading_error_deg": yaw, "t": truth.t, "detail": detail, "collision": collision,
            "replans": expert.replans, "events": [f"{t:.2f}: {e}" for t, e in expert.events][:50],
            "plan": plan.info if plan is not None else None, "driver": "expert"}
    keep = config.keep_all or accepted
    size, file = 0, None
    if writer is not None:
        if keep:
            writer.finish(info)
            size, file = path.stat().st_size, str(path)
        else:
            writer.discard()
    return EpisodeResult(
        index=index, seed=seed, range=cls, outcome=outcome, success=success, accepted=accepted,
        position_error_m=float(pos), heading_error_deg=float(yaw), sim_s=float(truth.t),
        wall_s=time.perf_counter() - t_wall, ticks=ticks, frames=frames, bytes=size, file=file,
        kept=file is not None, target=f"{episode.target.row}{episode.target.index}", detail=detail,
        collision=collision, replans=expert.replans,
        plan_s=float(plan.info.get("plan_s", 0.0)) if plan is not None else 0.0,
        route_m=float(episode.route_distance_m), path=driven if config.keep_paths else None)


def _job(args) -> EpisodeResult:
    config, index = args
    return run_episode(config, index)


# --- many episodes -------------------------------------------------------------------------------------

def collect(config: CollectConfig, progress: bool = True) -> tuple[list[EpisodeResult], float]:
    """Run all episodes (in `workers` spawned processes when > 1); returns results in index order and
    the wall time."""
    from parkpilot.scene import load_scene
    scene = load_scene(config.scene)          # validate up front: a bad file is one clear error
    out = Path(config.out)
    if config.record:
        out.mkdir(parents=True, exist_ok=True)
        taken = [out / name for name in SIDE_FILES]
        for i in range(config.episodes):
            f = out / recording_name(scene.name, config.seed + i)
            taken += [f, f.with_name(f.name + ".partial")]
        for p in taken:
            if p.exists():
                raise ConfigError(f"{p} already exists; nothing is overwritten: choose another --out "
                                  f"or --seed", source=str(out), field="out")
    return run_jobs([(config, i) for i in range(config.episodes)], config.workers, progress)


def run_jobs(jobs: list[tuple[CollectConfig, int]], workers: int, progress: bool = True
             ) -> tuple[list[EpisodeResult], float]:
    """Run (config, episode index) jobs, in `workers` spawned processes when > 1; returns the results in
    the order of `jobs` and the wall time."""
    t0 = time.perf_counter()
    done: dict[int, EpisodeResult] = {}
    bar = _bar(len(jobs), progress)
    try:
        if workers <= 1 or len(jobs) <= 1:
            for k, job in enumerate(jobs):
                done[k] = _job(job)
                _tick_bar(bar, list(done.values()))
        else:
            ctx = mp.get_context("spawn")
            with single_threaded_workers(), ProcessPoolExecutor(
                    max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_worker_init) as pool:
                futures = {pool.submit(_job, job): k for k, job in enumerate(jobs)}
                for f in as_completed(futures):
                    done[futures[f]] = f.result()
                    _tick_bar(bar, list(done.values()))
    finally:
        if bar is not None:
            bar.close()
    results = [done[k] for k in range(len(jobs))]
    return results, time.perf_counter() - t0


def _worker_init() -> None:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


@contextlib.contextmanager
def single_threaded_workers():
    """One BLAS thread per worker: the workers are the parallelism (BLAS threads would fight them).
    Set in the parent, around the pool's creation, because a spawned worker's BLAS reads these before any
    initializer runs."""
    saved = {var: os.environ.get(var) for var in _THREAD_VARS}
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, file=sys.stderr, unit="ep", dynamic_ncols=True, desc="collect")


def _tick_bar(bar, results: list[EpisodeResult]) -> None:
    if bar is None:
        return
    n = len(results)
    ok = sum(r.success for r in results)
    acc = sum(r.accepted for r in results)
    col = sum(r.outcome == Outcome.COLLISION.value for r in results)
    bar.set_postfix_str(f"success {ok}/{n} accepted {acc} collisions {col}", refresh=False)
    bar.update(1)


def summarize(results: list[EpisodeResult], wall_s: float, workers: int = 1) -> dict:
    n = len(results)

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
        "mean_position_error_m": round(float(np.mean([r.position_error_m for r in succ])), 4) if succ else None,
        "mean_heading_error_deg": round(float(np.mean([r.heading_error_deg for r in succ])), 3) if succ else None,
        "max_position_error_m": round(max(r.position_error_m for r in succ), 4) if succ else None,
        "max_heading_error_deg": round(max(r.heading_error_deg for r in succ), 3) if succ else None,
        "frames": sum(r.frames for r in results),
        "bytes": sum(r.bytes for r in results),
        "sim_s": round(sim, 1),
        "wall_s": round(wall_s, 2),
        "episodes_per_min": round(60.0 * n / wall_s, 2) if wall_s > 0 else 0.0,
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
                             "mean_time_s": round(sum(r.sim_s for r in rs) / len(rs), 2)}
    summary["by_range"] = by_range
    failures = [{"seed": r.seed, "range": r.range, "outcome": r.outcome, "target": r.target,
                 "position_error_m": round(r.position_error_m, 3), "heading_error_deg": round(r.heading_error_deg, 2),
                 "detail": r.detail[:160]} for r in results if not r.accepted]
    summary["not_accepted"] = failures[:50]
    return summary

