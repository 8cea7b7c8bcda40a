"""Crash safety end to end: a recorder process is SIGKILLed mid-episode; `recordings recover` must
give a valid recording holding every tick the recorder had written, except at most the last second."""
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
from parkpilot.recording import EpisodeReader
from parkpilot.recording.synthetic import TICK_DT, synthetic_tick

REPO = Path(__file__).resolve().parents[1]

# The child records 100 Hz sim-time ticks with camera frames as fast as it can and logs each tick
# index to stdout after write_tick returns.
CHILD = r"""
import sys
from parkpilot.recording import EpisodeWriter
from parkpilot.recording.synthetic import synthetic_metadata, synthetic_tick
w = EpisodeWriter(sys.argv[1], synthetic_metadata())
print("ready", flush=True)
i = 0
while True:
    w.write_tick(**synthetic_tick(i))
    print(i, flush=True)
    i += 1
"""

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL (POSIX)")


def record_and_kill(path: Path, *, after_ticks: int | None = None, after_s: float | None = None) -> int:
    """Run the child, SIGKILL it, return the last tick index it reported as written."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        last = -1
        deadline = time.monotonic() + (after_s if after_s is not None else 120.0)
        while True:
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
            last = int(line)
            if (after_ticks is not None and last >= after_ticks) or time.monotonic() >= deadline:
                break
        os.kill(proc.pid, signal.SIGKILL)
        rest = proc.stdout.read().split()          # lines logged before the kill landed
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        return int(rest[-1]) if rest else last
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("kill", [{"after_ticks": 137}, {"after_ticks": 1049}, {"after_s": 1.5}],
                         ids=["early", "mid-chunk", "wall-clock"])
def test_sigkill_then_recover_loses_at_most_one_second(tmp_path, capsys, kill):
    path = tmp_path / "ep_0001.mcap"
    last_logged = record_and_kill(path, **kill)
    partial = tmp_path / "ep_0001.mcap.partial"
    assert partial.exists() and not path.exists()
    before = partial.read_bytes()

    rc = main(["recordings", "recover", str(tmp_path), "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    report = json.loads(out)["recovered"][0]
    assert partial.read_bytes() == before                    # input untouched
    assert Path(report["out_path"]) == path

    r = EpisodeReader(path)
    ticks = list(r.iter_ticks())
    kept = len(ticks)
    assert [t.index for t in ticks] == list(range(kept))     # every tick, in order, no holes
    lost_s = (last_logged + 1 - kept) * TICK_DT
    print(f"logged {last_logged + 1} ticks, recovered {kept}, lost {lost_s:.2f} s, "
          f"dropped {report['dropped_bytes']} bytes")
    assert lost_s <= 1.0
    assert report["kept_ticks"] == kept and report["last_time"] == ticks[-1].t
    # recovered ticks are exactly what was written (spot-check first, middle and last)
    for tick in (ticks[0], ticks[kept // 2], ticks[-1]):
        want = synthetic_tick(tick.index)
        assert tick.t == want["t"] and tick.truth == want["truth"] and tick.final == want["final"]
        assert tick.bundle.imu == want["bundle"].imu and set(tick.bundle.cameras) == set(
            want["bundle"].cameras)
    assert r.outcome is None and r.recovery["source"] == partial.name
