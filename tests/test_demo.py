"""`parkpilot demo` (what `make demo` runs): a model drives short episodes through the MPC and the
supervisor beside one expert episode; the metric table, the path plot with the predicted trajectories, the
video and the recordings come out; bad options are one line. The tiny checkpoint does not park: these test
the plumbing, the shipped model's figures are in its provenance and the README."""
from __future__ import annotations

import json

import numpy as np
import pytest

from parkpilot.cli import main
from parkpilot.recording.plans import _car_frame_points, recorded_descriptions, recorded_plans
from parkpilot.recording.reader import EpisodeReader


@pytest.fixture(scope="module")
def demo_run(tiny_checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, main(["demo", "--model", str(tiny_checkpoint), "--short", "1", "--long", "0", "--workers", "1",
                      "--timeout", "4", "--out", str(out), "--json"])


def test_the_model_drives_beside_one_expert_episode(demo_run, capfd):
    out, rc = demo_run
    assert rc == 0
    run = out / "recordings"
    assert sorted(p.name.split("_")[0] for p in run.glob("*.mcap")) == ["expert", "policy"]
    summary = json.loads((run / "summary.json").read_text())
    rows = {(r["driver"], r["range"]): r for r in summary["closed_loop"]}
    assert set(rows) == {("policy", "short"), ("expert", "short")}
    assert rows["expert", "short"]["tsr"] == 1.0          # the reference parks
    assert rows["policy", "short"]["episodes"] == 1
    assert (out / "demo_paths.png").stat().st_size > 10_000
    mp4 = out / "demo_episode.mp4"
    assert mp4.read_bytes()[4:8] == b"ftyp" and summary["video"]["episode"].split("/")[-1].startswith("policy_")


def test_the_recorded_plans_are_placed_at_the_car(demo_run):
    out, _ = demo_run
    rec = next((out / "recordings").glob("policy_*.mcap"))
    reader = EpisodeReader(rec)
    plans = recorded_plans(reader)
    assert len(plans) >= 10
    poses = {m.tick: m.value for m in reader.messages("/estimation/ego_state")}
    for p in plans:
        ego = poses[p.tick]
        # a 6 s plan starts within a step of the car and is placed in the world frame, not the car's
        assert np.hypot(p.points[0, 0] - ego.x, p.points[0, 1] - ego.y) < 1.5
    thinned = recorded_plans(reader, every_s=2.0)
    assert 1 <= len(thinned) < len(plans) and all(b.t - a.t >= 2.0 for a, b in zip(thinned, thinned[1:]))


def test_the_model_describes_the_scene_for_the_video(demo_run):
    """The demo's model generates its scene description (once a second): it is recorded where it changed,
    for the video's description strip; the expert's recording has none."""
    out, _ = demo_run
    said = recorded_descriptions(EpisodeReader(next((out / "recordings").glob("policy_*.mcap"))))
    assert said and all(t.strip() for t in said.values())
    texts = [said[k] for k in sorted(said)]
    assert all(a != b for a, b in zip(texts, texts[1:]))          # written on a change only
    assert recorded_descriptions(EpisodeReader(next((out / "recordings").glob("expert_*.mcap")))) == {}


@pytest.mark.parametrize("payload", [b"", b"{", b'{"poses": 3}', b'{"poses": [{"position": {"x": "a"}}]}',
                                     b'{"poses": []}', b'{"poses": [{"position": {"x": NaN, "y": 0}}]}'])
def test_a_damaged_plan_message_is_not_drawn(payload):
    assert _car_frame_points(payload) is None


def test_without_a_model_the_expert_drives(tmp_path, capsys):
    assert main(["demo", "--expert-only", "--short", "1", "--long", "0", "--no-cameras", "--out",
                 str(tmp_path), "--json"]) == 0
    out = capsys.readouterr().out
    assert "the scripted expert drives" in out
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and "closed_loop" not in summary
    assert not (tmp_path / "demo_episode.mp4").exists() and (tmp_path / "demo_paths.png").exists()


@pytest.mark.parametrize("extra, field", [(["--model", "{missing}"], "model"),
                                          (["--model", "{ckpt}", "--expert-only"], "--expert-only"),
                                          (["--model", "{ckpt}", "--no-cameras"], "--no-cameras"),
                                          (["--timeout", "0"], "--timeout")])
def test_bad_options_are_one_line_and_nothing_runs(extra, field, tiny_checkpoint, tmp_path, capsys):
    args = [a.format(missing=tmp_path / "no_such_model", ckpt=tiny_checkpoint) for a in extra]
    assert main(["demo", "--short", "1", "--long", "0", "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and field.strip("-") in err, err
    assert not list((tmp_path / "out").rglob("*.mcap"))
