"""DAgger (issue 13): the rollout driver (drivers/dagger.py: the policy drives, the expert labels, a seeded
beta schedule mixes them), the dataset giving unlabelled frames no loss, and `parkpilot dagger` end to end
on a tiny config (rollout -> fine-tune on the aggregate -> evaluation, a table and a plot, resumable)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from parkpilot.cli import main
from parkpilot.collection import CollectConfig, run_episode
from parkpilot.drivers.dagger import DaggerConfig, DaggerDriver
from parkpilot.drivers.policy import PolicyConfig
from parkpilot.errors import ConfigError, PlanningError
from parkpilot.evaluation.outcome import JudgeConfig
from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
from parkpilot.loop import PlanStatus
from parkpilot.recording import EpisodeReader
from parkpilot.types import Command, EgoState, Gear, VehicleParams
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")
pytestmark = pytest.mark.timeout(600)


# --- the mixing schedule, on stand-in drivers ------------------------------------------------------

class StandInPolicy:
    params = VehicleParams()

    def act(self, ego, bundle=None):
        return Command(0.0, 0.1, 0.0, Gear.D)

    def plan_status(self, ego):
        return PlanStatus(ego.t, np.zeros((2, 2)))


class StandInExpert:
    """Has a plan from the start, or fails to plan at `fail_at` s."""

    def __init__(self, fail_at=None):
        self.plan, self.failure, self.fail_at = object(), None, fail_at
        self.replans = self.replan_failures = 0

    def act(self, ego, bundle=None):
        if self.failure is not None:
            return Command(0.0, 0.0, 1.0, Gear.D)
        if self.fail_at is not None and ego.t >= self.fail_at:
            self.failure = PlanningError("no free path")
            raise self.failure
        return Command(0.0, 0.0, 0.5, Gear.D)

    def plan_status(self, ego):
        return PlanStatus(None)          # no label: these tests are about who drives


def schedule(seed, beta, expert=None, ticks=500):
    d = DaggerDriver(expert or StandInExpert(), StandInPolicy(), seed, DaggerConfig(beta=beta, segment_s=0.2))
    who = []
    for k in range(ticks):
        ego = EgoState(0.02 * k, 0.0, 0.0, 0.0, 0.0)
        cmd = d.act(ego)
        d.plan_status(ego)
        who.append(d.drove)
        assert cmd.brake == (0.5 if d.drove == "expert" else 0.0)      # the driver's own command went out
    return who, d


def test_beta_zero_is_the_policy_and_beta_one_the_expert():
    assert set(schedule(1, 0.0)[0]) == {"policy"}
    assert set(schedule(1, 1.0)[0]) == {"expert"}


def test_the_schedule_is_seeded_drawn_per_segment_and_near_beta():
    a, d = schedule(7, 0.5)
    assert a == schedule(7, 0.5)[0] and a != schedule(8, 0.5)[0]
    # 500 ticks of 0.02 s in segments of 0.2 s: the driver changes only at segment starts
    changes = [k for k in range(1, len(a)) if a[k] != a[k - 1]]
    assert changes and all(k % 10 == 0 for k in changes)
    assert 0.3 < a.count("expert") / len(a) < 0.7
    assert d.summary()["expert_ticks"] == a.count("expert")


def test_where_the_expert_cannot_plan_the_policy_drives_on_and_it_is_reported():
    who, d = schedule(3, 1.0, StandInExpert(fail_at=2.0))
    assert set(who[:100]) == {"expert"} and set(who[100:]) == {"policy"}
    assert d.summary()["expert_failure"] == "no free path"
    # the stand-in never labels: every tick once it has a plan counts as unlabelled, the failed ones too
    assert d.unlabelled_ticks == 500 and d.labelled_ticks == 0


@pytest.mark.parametrize("field, value", [("beta", 1.5), ("beta", -0.1), ("segment_s", 0.0),
                                          ("max_label_offset_m", float("nan")), ("max_replans", -1)])
def test_bad_dagger_settings_are_config_errors(field, value):
    with pytest.raises(ConfigError, match=field):
        DaggerConfig(**{field: value})


# --- a real rollout: the tiny model drives, the expert labels -------------------------------------

def rollout(out, checkpoint, beta, **dagger):
    cfg = CollectConfig(scene=SCENE, episodes=1, range="short", seed=3, out=str(out), keep_all=True,
                        driver="dagger", judge=JudgeConfig(timeout_s=6.0),
                        policy=PolicyConfig(checkpoint=str(checkpoint), planner_latency_s=0.05),
                        dagger=DaggerConfig(beta=beta, **dagger))
    return run_episode(cfg, 0)


def test_a_rollout_records_the_experts_labels_and_who_drove(tmp_path, tiny_checkpoint):
    res = rollout(tmp_path / "policy", tiny_checkpoint, 0.0)
    reader = EpisodeReader(res.file)
    assert reader.metadata.driver == "dagger"
    info = reader.outcome["dagger"]
    ticks = list(reader.iter_ticks(decode_images=False))
    labelled = [t for t in ticks if t.expert_plan is not None]
    assert info["expert_ticks"] == 0 and info["labelled_ticks"] == len(labelled) > 100
    # the policy drove every labelled tick: each is flagged as not the expert's command
    assert all(t.perturbed for t in labelled)
    assert all(len(t.expert_plan.points) == 80 for t in labelled)
    # the commands sent were the policy's: its /planning/trajectory is its own plan
    assert "dagger" in ticks[-1].commands


def test_frames_the_expert_could_not_label_get_no_loss(tmp_path, tiny_checkpoint):
    # a label offset below the path's own point spacing: most ticks after the first plan go unlabelled
    res = rollout(tmp_path / "strict", tiny_checkpoint, 0.0, max_label_offset_m=0.01)
    info = EpisodeReader(res.file).outcome["dagger"]
    assert info["unlabelled_ticks"] > 0
    ds = ParkingDataset([str(tmp_path / "strict")], DatasetConfig(label_source="expert_plan", val_fraction=0.0),
                        split="all", progress=False)
    ep = ds._episodes[0]
    ok = np.asarray(ep.a["plan_ok"], bool)
    first = int(np.argmax(ok))
    valid = np.array([float(ds[i]["valid"]) for i in range(len(ds))])
    assert first > 0 and (~ok[first:]).any()      # before the expert's first plan, and after it
    assert np.all(valid[~ok] == 0.0) and np.all(valid[ok] == 1.0)


# --- parkpilot dagger, end to end -------------------------------------------------------------------

def test_a_dagger_round_runs_end_to_end_and_resumes(tmp_path, tiny_checkpoint, learning_recordings, capsys):
    out = tmp_path / "dagger"
    args = ["dagger", "--model", str(tiny_checkpoint), "--data", str(learning_recordings[0].parent),
            "--out", str(out), "--rounds", "1", "--episodes", "1", "--range", "short", "--workers", "1",
            "--train-config", str(ROOT / "configs" / "tiny.toml"), "--max-steps", "2", "--eval-episodes", "1",
            "--eval-ranges", "short", "--timeout", "4", "--quiet"]
    assert main(args) == 0
    state = json.loads((out / "dagger.json").read_text())
    r0, r1 = state["rounds"]["0"], state["rounds"]["1"]
    assert r0["eval"]["done"] and r1["rollout"]["done"] and r1["train"]["done"] and r1["eval"]["done"]
    assert r1["rollout"]["beta"] == 0.5 and r1["rollout"]["labelled_ticks"] > 0
    assert r1["eval"]["short"]["episodes"] == 1
    prov = json.loads((out / "round_1" / "train" / "last" / "provenance.json").read_text())
    assert prov["init_from"]["path"] == str(tiny_checkpoint)
    run_cfg = (out / "round_1" / "train" / "last" / "config.toml").read_text()
    assert 'label_source = "expert_plan"' in run_cfg
    assert len(r1["train"]["data"]) == 2           # the earlier data and round 1's rollouts
    table = (out / "dagger.md").read_text()
    assert "| 0 | – | 0 |" in table and "| 1 | 0.5 | 1 |" in table
    assert (out / "dagger.png").stat().st_size > 1000
    capsys.readouterr()
    assert main(args) == 0                         # again: every step done earlier, nothing rerun
    text = capsys.readouterr().out
    assert "round 1: train done earlier" in text and "round 1: rollout done earlier" in text
    other = args + ["--beta", "0.25"]
    assert main(other) == 2
    assert "differs in beta" in capsys.readouterr().err
    # more rounds and another training budget are not other options: the run goes on (checked, not run)
    from parkpilot.dagger import Dagger, DaggerRunConfig
    state = Dagger(DaggerRunConfig(**{**json.loads((out / "dagger.json").read_text())["config"], "rounds": 2,
                                      "train_minutes": 7.0,
                                      "data": (str(learning_recordings[0].parent),), "eval_ranges": ("short",)}),
                   out).state
    assert state["rounds"]["1"]["eval"]["done"]
