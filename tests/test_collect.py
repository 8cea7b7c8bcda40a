"""`parkpilot collect`: recordings, summary files, JSON on the last line, no overwriting."""
import json

import pytest

from parkpilot.cli import main
from parkpilot.collection import CollectConfig, collect, distance_class, summarize
from parkpilot.evaluation.outcome import JudgeConfig
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")


def test_collect_cli_writes_recordings_and_prints_json(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["collect", "--expert", "--scene", SCENE, "--episodes", "1", "--range", "short", "--seed", "5",
               "--workers", "1", "--out", str(out), "--no-cameras", "--keep-all", "--json", "--quiet"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    for key in ("episodes", "tsr", "accept_rate", "collisions", "planning_failures", "realtime_factor"):
        assert key in summary
    assert summary["episodes"] == 1 and summary["collisions"] == 0
    assert (out / "expert_default_5.mcap").exists()
    assert (out / "summary.json").exists() and (out / "collect_config.toml").exists()
    assert json.loads((out / "summary.json").read_text())["episodes"] == 1
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 1
    from parkpilot.recording import EpisodeReader
    reader = EpisodeReader(out / "expert_default_5.mcap")
    assert reader.metadata.driver == "expert"
    # Nothing is overwritten: the same run again is refused (exit 2) and the file is untouched.
    before = (out / "expert_default_5.mcap").stat().st_mtime_ns
    rc = main(["collect", "--scene", SCENE, "--episodes", "1", "--range", "short", "--seed", "5",
               "--out", str(out), "--no-cameras", "--quiet"])
    assert rc == 2
    assert (out / "expert_default_5.mcap").stat().st_mtime_ns == before


def test_episodes_outside_the_acceptance_bound_are_discarded(tmp_path):
    strict = JudgeConfig(accept_position_m=0.0, accept_heading_deg=0.0)
    cfg = CollectConfig(scene=SCENE, episodes=1, range="short", seed=5, out=str(tmp_path), cameras=False,
                        judge=strict)
    results, wall = collect(cfg, progress=False)
    assert results[0].success and not results[0].accepted and not results[0].kept
    assert list(tmp_path.iterdir()) == []              # no .mcap, no .partial left behind
    s = summarize(results, wall)
    assert s["tsr"] == 1.0 and s["accept_rate"] == 0.0 and s["kept"] == 0


def test_mixed_range_alternates():
    cfg = CollectConfig(range="mixed")
    assert [distance_class(cfg, i) for i in range(4)] == ["short", "long", "short", "long"]
    assert distance_class(CollectConfig(range="long"), 0) == "long"


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    rc = main(["collect", "--scene", str(tmp_path / "missing.toml"), "--episodes", "1", "--out", str(tmp_path)])
    assert rc == 2
    assert "missing.toml" in capsys.readouterr().err


@pytest.mark.slow
def test_collect_in_two_worker_processes_with_cameras(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["collect", "--expert", "--scene", SCENE, "--episodes", "2", "--range", "short", "--seed", "0",
               "--workers", "2", "--out", str(out), "--keep-all", "--json", "--quiet"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and summary["frames"] > 0 and summary["bytes"] > 0
    assert sorted(p.name for p in out.glob("*.mcap")) == ["expert_default_0.mcap", "expert_default_1.mcap"]
