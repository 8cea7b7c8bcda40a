"""`collect` after a crash: workers die with a killed parent, the run log is current, `--resume` finishes
the run with every episode exactly once."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from parkpilot.cli import main
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")
ARGS = ["collect", "--scene", SCENE, "--episodes", "4", "--range", "short", "--seed", "0",
        "--no-cameras", "--keep-all", "--quiet"]

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    state = next((line.split()[1] for line in status.splitlines() if line.startswith("State:")), "X")
    return state not in ("Z", "X")          # a zombie has exited; only its parent has not reaped it


def _logged(out: Path) -> list[int]:
    f = out / "episodes.jsonl"
    if not f.exists():
        return []
    return [json.loads(line)["index"] for line in f.read_text().splitlines() if line.strip()]


def test_killed_collect_leaves_no_worker_and_resume_completes_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, str(ROOT / "main.py")] + ARGS + ["--workers", "2", "--out", str(out)],
                            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not _logged(out):              # the log is written as episodes finish, not at the end
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no episode finished in time"
            time.sleep(0.1)
        logged = _logged(out)
        summary = json.loads((out / "summary.json").read_text())
        # summary.json is rewritten before the log, so it counts at least what the log we read held
        # (another episode may finish between the two reads)
        assert summary["complete"] is False and summary["episodes"] >= len(logged) >= 1
        workers = [p for p in _children(proc.pid) if _alive(p)]
        assert workers, "expected live worker processes"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 5.0
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [p for p in workers if _alive(p)], "workers outlived their parent by 5 s"

    logged_before = _logged(out)
    # A different configuration is refused (one line, exit 2); the folder is untouched.
    other = [a if a != "0" else "1" for a in ARGS]        # --seed 1
    assert main(other + ["--out", str(out), "--resume"]) == 2
    assert "different configuration" in capsys.readouterr().err
    assert main(ARGS + ["--workers", "1", "--out", str(out), "--resume", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 4 and summary["complete"] is True
    assert summary["resumed_with"] >= len(logged_before)
    assert sorted(_logged(out)) == [0, 1, 2, 3]
    assert sorted(p.name for p in out.glob("*.mcap")) == [f"expert_default_{i}.mcap" for i in range(4)]
    assert not list(out.glob("*.partial"))
    assert json.loads((out / "summary.json").read_text()) == summary
    ran = 4 - summary["resumed_with"]                     # the rate is of the episodes this attempt ran
    # (wall_s is rounded to 10 ms in the summary: the rate computed from it again agrees to 1 %)
    assert summary["episodes_per_min"] == (pytest.approx(60.0 * ran / summary["wall_s"], rel=0.01) if ran else 0.0)
    # Resuming a finished run runs nothing and changes no figure but the rate of that (empty) attempt.
    assert main(ARGS + ["--workers", "1", "--out", str(out), "--resume", "--json"]) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["resumed_with"] == 4 and again["episodes_per_min"] == 0.0
    assert {k: v for k, v in again.items() if k not in ("wall_s", "episodes_per_min", "resumed_with")} == \
        {k: v for k, v in summary.items() if k not in ("wall_s", "episodes_per_min", "resumed_with")}
