"""collect/eval --backend ray: the same episodes as the local backend for the same seeds, a worker killed
mid-episode retried without losing or duplicating an episode, and one-line errors (no Ray, bad address).

Episodes are cut short by the judge's time-out (2 s simulated, no cameras: ~1-2 s of CPU each), so the
whole file stays well under two minutes on two cores. The eval test starts its own local Ray instance
through the CLI (the default, no --address) and shuts it down; the collect tests share one instance.
The tests run in file order: the CLI test needs a process not yet connected to Ray.
"""
import hashlib
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import pytest

from parkpilot.backends import ATTEMPTS, BackendConfig
from parkpilot.cli import main
from parkpilot.collection import CollectConfig, collect
from parkpilot.evaluation.outcome import JudgeConfig
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")
EPISODES = 8
SEED = 5
SHORT = JudgeConfig(timeout_s=2.0)       # every episode plans, drives about 1 s, records 2 s, then times out
# Wall-clock figures: they differ between any two runs, on any backend.
WALL_KEYS = {"wall_s", "plan_s"}


def _config(out: Path) -> CollectConfig:
    return CollectConfig(scene=SCENE, episodes=EPISODES, range="short", seed=SEED, out=str(out),
                         cameras=False, keep_all=True, judge=SHORT)


def _without_wall(d):
    if isinstance(d, dict):
        return {k: _without_wall(v) for k, v in d.items() if k not in WALL_KEYS}
    if isinstance(d, list):
        return [_without_wall(v) for v in d]
    return d


def _outcome_hashes(out: Path) -> dict[str, str]:
    """File name -> hash of its outcome record (less wall-clock figures) and tick count."""
    from parkpilot.recording import EpisodeReader
    hashes = {}
    for f in sorted(out.glob("*.mcap")):
        r = EpisodeReader(f)
        body = json.dumps([_without_wall(r.outcome), r.ticks], sort_keys=True)
        hashes[f.name] = hashlib.sha256(body.encode()).hexdigest()
    return hashes


def _logged(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def _comparable(rows: list[dict]) -> list[dict]:
    keep = []
    for r in sorted(rows, key=lambda r: r["index"]):
        r = _without_wall(r)
        r["file"] = Path(r["file"]).name if r.get("file") else None
        r.pop("bytes", None)             # the file's size: it holds its wall-clock start and end times
        keep.append(r)
    return keep


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    results, _ = collect(_config(out), progress=False, log=True)
    assert len(results) == EPISODES
    return out


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20,
                 logging_level="WARNING", log_to_driver=False)
    yield ray
    ray.shutdown()


def _eval_args(out: Path, *extra: str) -> list[str]:
    return ["eval", "--expert", "--scene", SCENE, "--range", "short", "--episodes", "3", "--seed", "11",
            "--no-cameras", "--no-record", "--timeout", "2", "--quiet", "--json", "--out", str(out), *extra]


@pytest.mark.slow        # ~80 s (a Ray instance of its own); eval shares collect's backend, tested below
def test_eval_on_ray_gives_the_local_summary(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()
    assert main(_eval_args(tmp_path / "local")) == 0
    local = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # the CLI's default: a local Ray instance with --workers CPUs, shut down at the end
    assert main(_eval_args(tmp_path / "ray", "--backend", "ray", "--workers", "2")) == 0
    remote = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert not ray.is_initialized()
    assert remote["backend"] == "ray" and local["backend"] == "local"
    assert "--backend ray" in remote["command"]
    differ = {"wall_s", "out", "command", "workers", "backend"}
    assert {k: v for k, v in remote.items() if k not in differ} == \
        {k: v for k, v in local.items() if k not in differ}
    assert local["episodes"] == 3


def test_collect_on_ray_gives_the_local_episodes(tmp_path, local_run, ray_instance):
    out = tmp_path / "ray"
    results, _ = collect(_config(out), progress=False, log=True, backend=BackendConfig(kind="ray"))
    assert [r.index for r in results] == list(range(EPISODES))
    hashes = _outcome_hashes(out)
    assert len(hashes) == EPISODES and hashes == _outcome_hashes(local_run)
    assert _comparable(_logged(out)) == _comparable(_logged(local_run))
    assert results[0].file == str(out.resolve() / Path(results[0].file).name)
    assert not (out / ATTEMPTS).exists()
    assert json.loads((out / "summary.json").read_text())["complete"] is True


def _holders_of_partials(folder: Path) -> list[int]:
    """Pids of processes that have a .partial recording under `folder` open (a worker mid-episode)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            for fd in (d / "fd").iterdir():
                target = os.readlink(fd)
                if target.endswith(".partial") and target.startswith(str(folder)):
                    pids.append(int(d.name))
                    break
        except OSError:                  # gone, or not ours to read
            continue
    return pids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the worker through /proc")
def test_a_worker_killed_mid_episode_is_retried(tmp_path, local_run, ray_instance):
    out = (tmp_path / "ray").resolve()
    killed: list[int] = []
    stop = threading.Event()

    def kill_one_writer() -> None:
        while not stop.is_set() and not killed:
            for pid in _holders_of_partials(out / ATTEMPTS):
                os.kill(pid, signal.SIGKILL)     # mid-recording: its .partial is half written
                killed.append(pid)
                break
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_writer, daemon=True)
    killer.start()
    try:
        results, _ = collect(_config(out), progress=False, log=True, backend=BackendConfig(kind="ray"))
    finally:
        stop.set()
        killer.join()
    assert killed, "no worker was caught writing a recording"
    assert [r.index for r in results] == list(range(EPISODES))
    logged = _logged(out)
    assert sorted(r["index"] for r in logged) == list(range(EPISODES))        # each once
    assert _outcome_hashes(out) == _outcome_hashes(local_run)                    # all 8, as locally
    assert sorted(p.name for p in out.rglob("*.mcap*")) == sorted(_outcome_hashes(local_run))
    assert not (out / ATTEMPTS).exists()          # the dead attempt's half-written file is gone


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _collect_args(out: Path, *extra: str) -> list[str]:
    return ["collect", "--scene", SCENE, "--episodes", "1", "--no-cameras", "--quiet", "--out", str(out), *extra]


def test_without_ray_the_backend_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)         # `import ray` raises ImportError
    assert main(_collect_args(tmp_path / "c", "--backend", "ray")) == 2
    assert "parkpilot[ray]" in _one_line_error(capsys)
    assert main(_eval_args(tmp_path / "e", "--backend", "ray")) == 2
    assert "parkpilot[ray]" in _one_line_error(capsys)
    assert not (tmp_path / "c").exists() and not (tmp_path / "e").exists()      # nothing written


def test_bad_addresses_are_one_line_errors(tmp_path, capsys):
    pytest.importorskip("ray")
    port = _free_port()                   # nobody listens there: refused at once
    t0 = time.perf_counter()
    assert main(_collect_args(tmp_path / "c", "--backend", "ray", "--address", f"127.0.0.1:{port}")) == 2
    assert f"127.0.0.1:{port}" in _one_line_error(capsys)
    assert time.perf_counter() - t0 < 10
    assert main(_eval_args(tmp_path / "e", "--backend", "ray", "--address", "no-port-here")) == 2
    assert "HOST:PORT" in _one_line_error(capsys)
    assert main(_collect_args(tmp_path / "c", "--address", f"127.0.0.1:{port}")) == 2     # local + address
    assert "--backend ray" in _one_line_error(capsys)
    assert not (tmp_path / "c").exists() and not (tmp_path / "e").exists()
