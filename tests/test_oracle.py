"""`eval --oracle`: the expert's plan in the model's place, through the policy's loop (drivers/oracle.py).
It parks a short-range episode within the acceptance bound, records as its own driver, re-runs in process
replay with 0 differences, and refuses what does not apply to it in one line. The noisy oracle
(--oracle-noise) adds a seeded error of the size asked, persistent from plan to plan, that process replay
rebuilds."""
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from parkpilot.cli import main
from parkpilot.collection import CollectConfig
from parkpilot.drivers.oracle import OracleConfig, PlanNoise
from parkpilot.errors import ConfigError
from parkpilot.learning.data.features import resample_plan
from parkpilot.recording import EpisodeReader


@pytest.fixture(scope="module")
def oracle_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "eval"
    assert main(["eval", "--oracle", "--range", "short", "--episodes", "1", "--seed", "1000000",
                 "--no-cameras", "--quiet", "--out", str(out)]) == 0
    return out


def test_the_oracle_parks_through_the_policy_loop(oracle_eval):
    s = json.loads((oracle_eval / "summary.json").read_text())
    assert s["driver"] == "oracle" and s["planner_latency_s"] == 0.1
    assert s["tsr"] == 1.0 and s["cr"] == 0.0
    assert s["ape_m"] < 0.3                               # the acceptance bound (position)
    rec = next(oracle_eval.glob("oracle_default_1000000.mcap"))
    assert EpisodeReader(rec).metadata.driver == "oracle"


def test_the_oracles_drive_re_runs_with_0_differences(oracle_eval, capsys):
    rec = next(oracle_eval.glob("*.mcap"))
    capsys.readouterr()
    assert main(["replay", str(rec), "--check", "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["check"]
    assert c["ok"] and c["driver"] == "oracle" and c["messages"]["/command/oracle"] > 100


@pytest.mark.parametrize("flag", [["--corrupt", "blur"], ["--hide-past"], ["--ablate", "no-tca"]])
def test_what_the_oracle_does_not_see_is_refused_in_one_line(flag, tmp_path, capsys):
    assert main(["eval", "--oracle", "--episodes", "1", "--out", str(tmp_path / "e"), *flag]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--oracle" in err
    assert not (tmp_path / "e").exists()


@pytest.fixture(scope="module")
def noisy_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("noisy_oracle") / "eval"
    assert main(["eval", "--oracle", "--oracle-noise", "0.5", "--range", "short", "--episodes", "1", "--seed",
                 "1000000", "--timeout", "15", "--no-cameras", "--quiet", "--out", str(out)]) == 0
    return out


def _plans(rec) -> list[dict]:
    return [json.loads(m.data) for _s, _c, m in EpisodeReader(rec).raw_messages("/planning/trajectory")]


def test_the_noisy_oracle_records_its_noise_and_re_runs_with_0_differences(noisy_eval, oracle_eval, capsys):
    s = json.loads((noisy_eval / "summary.json").read_text())
    assert s["driver"] == "oracle" and s["oracle_noise_m"] == 0.5 and "--oracle-noise 0.5" in s["command"]
    rec = next(noisy_eval.glob("*.mcap"))
    assert EpisodeReader(rec).metadata.extra["oracle"]["noise_m"] == 0.5
    capsys.readouterr()
    assert main(["replay", str(rec), "--check", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["check"]["ok"]
    # the same episode and seed: the plans differ from the clean oracle's from the first one on
    clean, noisy = _plans(next(oracle_eval.glob("*.mcap"))), _plans(rec)
    assert clean and noisy and clean[0] != noisy[0]


@settings(derandomize=True, database=None, max_examples=10, deadline=None)
@given(st.sampled_from([0.1, 0.3, 1.0]), st.integers(0, 2**31 - 1))
def test_plan_noise_has_the_size_asked_and_persists(noise_m, seed):
    # independent plans (a correlation time far below the 0.1 s between them): the mean distance is M
    fresh = PlanNoise(OracleConfig(noise_m=noise_m, noise_corr_s=1e-6), seed)
    dist = [np.linalg.norm(fresh.offsets(0.1 * k), axis=1).mean() for k in range(4000)]
    assert np.mean(dist) == pytest.approx(noise_m, rel=0.05)
    # it grows along the plan from ~0 at the car; the same seed gives the same errors
    a, b = PlanNoise(OracleConfig(noise_m=noise_m), seed), PlanNoise(OracleConfig(noise_m=noise_m), seed)
    first = a.offsets(0.0)
    assert np.array_equal(first, b.offsets(0.0)) and np.linalg.norm(first[0]) < np.linalg.norm(first[-1])
    # with the default 1 s correlation time, consecutive plans (0.1 s apart) share most of their error
    ends = np.array([a.offsets(0.1 * k)[-1] for k in range(1, 3001)])
    corr = np.corrcoef(ends[:-1].ravel(), ends[1:].ravel())[0, 1]
    assert corr == pytest.approx(np.exp(-0.1), abs=0.05)


def test_plan_noise_options_are_checked(tmp_path, capsys):
    with pytest.raises(ConfigError, match="noise_m"):
        OracleConfig(noise_m=-0.1)
    with pytest.raises(ConfigError, match="oracle settings"):
        CollectConfig(driver="expert", oracle=OracleConfig(noise_m=0.2))
    for argv in (["--expert", "--oracle-noise", "0.2"], ["--oracle", "--oracle-noise", "nan"]):
        assert main(["eval", *argv, "--episodes", "1", "--out", str(tmp_path / "e")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--oracle-noise" in err
    assert not (tmp_path / "e").exists()


def test_the_oracle_driver_needs_its_policy_settings():
    with pytest.raises(ConfigError, match="oracle driver needs a PolicyConfig"):
        CollectConfig(driver="oracle")


@settings(derandomize=True, database=None, max_examples=50, deadline=None)
@given(st.integers(1, 80), st.sampled_from([0.1, 0.05]), st.integers(1, 40), st.integers(0, 2**31 - 1))
def test_resampling_a_plan_keeps_its_points_and_pads_with_the_last(n, plan_step, count, seed):
    pts = np.random.default_rng(seed).normal(size=(n, 2)).cumsum(axis=0)
    same = resample_plan(pts, plan_step, plan_step, count)
    k = min(n, count)
    assert np.allclose(same[:k], pts[:k], atol=1e-5)
    assert np.allclose(same[k:], pts[-1], atol=1e-5)             # past its end the last point repeats
    double = resample_plan(pts, plan_step, 2 * plan_step, count)
    idx = np.minimum(2 * np.arange(1, count + 1), n) - 1          # every other point
    assert np.allclose(double, pts[idx], atol=1e-5)
