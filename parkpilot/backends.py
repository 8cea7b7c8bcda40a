"""Where the episodes of `collect` and `eval` run (collection.run_jobs): worker processes on this
machine (`local`, the default) or tasks on a Ray cluster (`ray`, the optional extra `parkpilot[ray]`).

    backend = BackendConfig(kind="ray", address="10.0.0.5:6379")     # address None: a local Ray instance
    results, wall = run_jobs(jobs, workers=2, backend=backend)

Both backends give the same episodes for the same seeds: an episode depends only on (config, index) (its
seed is config.seed + index; each process loads the scene itself; nothing reads the worker's identity or
the order in which episodes run). Results reach `run_jobs` in completion order, as the local pool's do.

Ray, one task per episode:
- num_cpus=1 and one BLAS/OpenMP thread (workers.worker_env, through runtime_env): the tasks are the
  parallelism, as the local workers are.
- A task whose worker dies (killed, out of memory, node lost) runs again, up to `max_retries` times. An
  exception inside the episode is not retried (the same seed fails the same way); it is raised here as
  the local backend raises it.
- Idempotent per episode index: each attempt records into its own folder OUT/.attempts/INDEX.ID/ and
  moves its files into OUT (os.replace) only after its recording is finished and renamed there. A dead
  attempt's half-written .partial therefore stays in its own folder (removed at the end of the run) and
  an attempt that died after moving its file is replaced by the retry's file of the same episode: never
  two files, never a stale .partial beside a finished recording.
- OUT (and the scene, and a checkpoint) must be on a filesystem every node sees at the same path; the
  nodes need parkpilot installed. Relative paths are resolved in this process's working folder.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import socket
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from parkpilot.errors import BackendError, ConfigError

BACKENDS = ("local", "ray")
ATTEMPTS = ".attempts"            # hidden: find_recordings (learning/data/index.py) skips it
RAY_EXTRA = "parkpilot[ray]"
REACH_TIMEOUT_S = 5.0             # ray.init on an address nobody answers waits ~2 minutes, then exits


@dataclass(frozen=True)
class BackendConfig:
    kind: str = "local"            # local | ray
    address: str | None = None     # ray: HOST:PORT of a cluster's head, or "auto"; None: a local instance
    max_retries: int = 3           # ray: re-runs of an episode whose worker was lost
    object_store_mb: int = 128     # ray, local instance: results are small; Ray's default takes 30 % of RAM

    def __post_init__(self):
        if self.kind not in BACKENDS:
            raise ConfigError(f"expected one of {', '.join(BACKENDS)}, got {self.kind!r}", field="--backend")
        if self.address is not None and self.kind != "ray":
            raise ConfigError("a cluster address needs --backend ray", field="--address")
        if self.address is not None:
            _split_address(self.address)
        if self.max_retries < 0:
            raise ConfigError(f"must be >= 0, got {self.max_retries}", field="max_retries")
        if self.object_store_mb < 80:      # Ray refuses less than 75 MiB
            raise ConfigError(f"must be >= 80, got {self.object_store_mb}", field="object_store_mb")


def add_arguments(p) -> None:
    """--backend and --address, the same on `collect` and `eval`."""
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="where episodes run: local worker processes (default) or Ray tasks, one CPU each "
                        f"(needs the extra: pip install '{RAY_EXTRA}')")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --backend ray: the cluster to run on, HOST:PORT of its head (`ray start --head`) "
                        "or auto; --out must then be on a filesystem every node sees. Default: start a "
                        "local Ray instance with --workers CPUs")


def from_args(args) -> BackendConfig:
    return BackendConfig(kind=args.backend, address=args.address)


def check(config: BackendConfig) -> None:
    """Fail early, before a command writes anything: Ray is installed and the cluster answers."""
    if config.kind == "ray":
        _import_ray()
        if config.address is not None:
            _check_reachable(config.address)


# --- the driver's side -----------------------------------------------------------------------------

def run_ray(jobs: list, workers: int, config: BackendConfig, finished: Callable[[int, object], None]) -> None:
    """Run (CollectConfig, index) jobs as Ray tasks; `finished(k, result)` in this process as each ends."""
    ray = _import_ray()
    started = _connect(ray, config, workers)
    try:
        task = ray.remote(num_cpus=1, max_retries=config.max_retries, retry_exceptions=False,
                          runtime_env={"env_vars": _worker_env()})(episode_attempt)
        outs = sorted({Path(c.out) for c, _ in jobs if c.record})
        for out in outs:                   # attempts of a killed earlier run (before --resume)
            shutil.rmtree(out / ATTEMPTS, ignore_errors=True)
        cwd = os.getcwd()
        keys = {task.remote(c, i, cwd): k for k, (c, i) in enumerate(jobs)}
        pending = list(keys)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    k = keys[ref]
                    finished(k, _result(ray, ref, jobs[k], config))
        finally:
            for ref in pending:            # an error or Ctrl-C here: stop what still runs on the cluster
                try:
                    ray.cancel(ref, force=True)
                except Exception:          # already finished, or the cluster is gone
                    pass
        for out in outs:                   # every attempt has ended: what is left is from dead ones
            shutil.rmtree(out / ATTEMPTS, ignore_errors=True)
    finally:
        if started:
            ray.shutdown()


def _result(ray, ref, job, config: BackendConfig):
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, Exception):   # as the local pool raises it (a ParkpilotError: one line)
            raise cause from exc
        raise
    except ray.exceptions.RayError as exc:     # workers lost more often than the retries allow
        c, index = job
        raise BackendError(f"episode {index} (seed {c.seed + index}) lost its Ray worker "
                           f"{config.max_retries + 1} times ({type(exc).__name__}); the episodes finished so far "
                           f"are kept (collect: continue with --resume)", field="--backend") from None


def _connect(ray, config: BackendConfig, workers: int) -> bool:
    """Connect this process to Ray; True if it started the instance (and shuts it down at the end)."""
    if ray.is_initialized():               # this process is connected already (a script, the tests)
        return False
    kwargs: dict = {"logging_level": logging.WARNING, "log_to_driver": True}
    if config.address is None:
        # A private instance for this run; it reports no usage statistics unless the user says so.
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs.update(address="local", num_cpus=workers, include_dashboard=False,
                      object_store_memory=config.object_store_mb * 2**20)
    else:
        _check_reachable(config.address)
        kwargs["address"] = config.address
    try:
        ray.init(**kwargs)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError, SystemExit) as exc:
        where = f"the Ray cluster at {config.address}" if config.address else "a local Ray instance"
        msg = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise BackendError(f"cannot connect to {where}: {msg}",
                           field="--address" if config.address else "--backend") from None
    return True


def _import_ray():
    try:
        import ray
    except ImportError:
        raise BackendError(f"--backend ray needs Ray, the optional extra: pip install '{RAY_EXTRA}'",
                           field="--backend") from None
    return ray


def _split_address(address: str) -> tuple[str, int] | None:
    """(host, port) of HOST:PORT, None for auto; a ConfigError for anything else."""
    if address == "auto":
        return None
    host, sep, port = address.rpartition(":")
    host = host.strip("[]")                # [::1]:6379
    if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
        raise ConfigError(f"expected HOST:PORT of a Ray head or auto, got {address!r}", field="--address")
    return host, int(port)


def _check_reachable(address: str) -> None:
    hp = _split_address(address)
    if hp is None:                         # auto: Ray finds the local cluster, or says at once it has none
        return
    try:
        socket.create_connection(hp, timeout=REACH_TIMEOUT_S).close()
    except OSError as exc:
        raise BackendError(f"no Ray cluster answers at {address} ({exc.strerror or type(exc).__name__})",
                           field="--address") from None


def _worker_env() -> dict[str, str]:
    from parkpilot.workers import worker_env
    return worker_env()


# --- the task, on a Ray worker --------------------------------------------------------------------

def episode_attempt(config, index: int, cwd: str):
    """One attempt at episode `index` (see the module doc for why it records into a folder of its own)."""
    from parkpilot.collection import run_episode
    from parkpilot.paths import inside
    _enter(cwd)
    if not config.record:
        return run_episode(config, index)
    out = Path(config.out)
    attempt = out / ATTEMPTS / f"{index}.{uuid.uuid4().hex[:12]}"
    attempt.mkdir(parents=True)
    try:
        result = run_episode(dataclasses.replace(config, out=str(attempt)), index)
    finally:
        # after an exception too: its .partial is evidence, kept where the local backend keeps it
        _move_files(attempt, out)
    if result.file is not None:            # the name the local backend gives it
        result.file = str(inside(config.out, Path(result.file).name, field="out"))
    return result


def _enter(cwd: str) -> None:
    """Work in the driver's folder, so relative --out/--scene paths mean what they mean there. On a node
    without it, absolute paths still work, and a relative one fails naming its file."""
    try:
        if os.getcwd() != cwd:
            os.chdir(cwd)
    except OSError:
        pass


def _move_files(attempt: Path, out: Path) -> None:
    from parkpilot.recording.durable import sync_dir
    # The recording last: its name in OUT is what marks the episode done (collect --resume).
    for f in sorted(attempt.iterdir(), key=lambda p: (p.name.endswith(".mcap"), p.name)):
        os.replace(f, out / f.name)        # over a file an earlier, dead attempt moved: the same episode
    sync_dir(out)
    attempt.rmdir()
