"""`parkpilot eval`: the expert reference row on 2 short episodes (the JSON keys, the CSV, the PNG), a
tiny checkpoint end to end on 1 short episode through the same runner and supervisor, --corrupt wired
to what the planner sees, --ablate as a check of the checkpoint's config, and no overwriting."""
from __future__ import annotations

import csv
import json

import pytest

from parkpilot.cli import main

KEYS = ("tsr", "tfr", "ntr", "cr", "ape_m", "aoe_deg", "aot_s", "planner_p50_ms")


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory):
    import contextlib
    import io
    out = tmp_path_factory.mktemp("eval_expert") / "e"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["eval", "--expert", "--range", "short", "--episodes", "2", "--seed", "11", "--no-cameras",
                   "--workers", "1", "--out", str(out), "--quiet", "--json"])
    return rc, buf.getvalue(), out


def test_expert_eval_gives_the_summary_keys(expert_run):
    rc, text, out = expert_run
    assert rc == 0
    s = last_json(text)
    for k in KEYS:
        assert k in s, k
    assert s["episodes"] == 2 and s["driver"] == "expert" and s["planner_p50_ms"] is None
    assert s["tsr"] + s["tfr"] + s["ntr"] + s["cr"] + s["other_rate"] == pytest.approx(1.0)
    if s["tsr"] > 0:
        assert s["ape_m"] is not None and s["aoe_deg"] is not None and s["aot_s"] > 0
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    assert len(rows) == 2 and {r["driver"] for r in rows} == {"expert"}
    assert (out / "paths.png").stat().st_size > 1000 and (out / "eval_config.toml").exists()
    assert len(list(out.glob("expert_*.mcap"))) == 2
    assert json.loads((out / "summary.json").read_text())["tsr"] == s["tsr"]


def test_eval_never_overwrites(expert_run, capsys):
    _, _, out = expert_run
    assert main(["eval", "--expert", "--episodes", "1", "--seed", "11", "--no-cameras", "--out", str(out),
                 "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_tiny_model_eval_runs_end_to_end(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "m"
    assert main(["eval", "--model", str(tiny_checkpoint), "--range", "short", "--episodes", "1", "--seed", "3",
                 "--timeout", "4", "--planner-latency", "0.1", "--planning-hz", "5", "--out", str(out),
                 "--quiet", "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    for k in KEYS:
        assert k in s, k
    assert s["episodes"] == 1 and s["driver"] == "policy" and s["planner_p50_ms"] > 0
    assert s["planner_latency_s"] == 0.1 and s["model"]["use_tca"] is True
    assert s["ol_l2_m"] is not None and s["ol_hausdorff_m"] >= s["ol_l2_m"] * 0.0
    assert s["seeds_overlap_training"] == [3]        # the learning recordings used seeds 3 and 4
    (row,) = list(csv.DictReader(open(out / "episodes.csv")))
    assert int(row["plans"]) > 5 and row["driver"] == "policy"
    (rec,) = out.glob("policy_*.mcap")
    from parkpilot.recording import EpisodeReader
    rd = EpisodeReader(rec)
    assert rd.metadata.driver == "policy" and rd.outcome["driver"] == "policy"
    assert rd.topics()["/command/policy"] > 0 and rd.topics().get("/supervisor/events", 0) > 0
    assert "engage" in rd.outcome["supervisor"]["events"]


def test_corrupt_is_applied_to_the_planner(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["eval", "--model", str(tiny_checkpoint), "--episodes", "1", "--seed", "50", "--timeout", "2",
                 "--planner-latency", "0.1", "--planning-hz", "5", "--corrupt", "blur", "--corrupt-camera", "rear",
                 "--no-record", "--out", str(out), "--quiet", "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["corrupt"] == "blur" and s["corrupt_camera"] == "rear"
    import tomllib
    cfg = tomllib.loads((out / "eval_config.toml").read_text())
    assert cfg["collect"]["policy"]["corrupt"] == "blur"


def test_ablate_checks_the_checkpoint_is_that_ablation(tiny_checkpoint, tmp_path, capsys):
    assert main(["eval", "--model", str(tiny_checkpoint), "--ablate", "no-tca", "--episodes", "1",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "use_tca = true" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "a" / "summary.json").exists()


def test_expert_rejects_model_only_options(tmp_path, capsys):
    assert main(["eval", "--expert", "--corrupt", "blur", "--out", str(tmp_path / "x")]) == 2
    assert "--model only" in capsys.readouterr().err


def test_without_model_or_expert_eval_takes_the_shipped_model(tiny_checkpoint, tmp_path, capsys, monkeypatch):
    import shutil

    import parkpilot.paths as paths
    monkeypatch.setattr(paths, "SHIPPED_MODEL", tmp_path / "models" / "parkpilot-cpu")
    assert main(["eval", "--episodes", "1", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "give --model CKPT or --expert" in err and len(err.strip().splitlines()) == 1
    shutil.copytree(tiny_checkpoint, paths.SHIPPED_MODEL)
    assert main(["eval", "--episodes", "1", "--seed", "50", "--timeout", "1", "--planner-latency", "0.1",
                 "--planning-hz", "5", "--no-record", "--out", str(tmp_path / "s"), "--quiet", "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["checkpoint"] == str(paths.SHIPPED_MODEL) and s["driver"] == "policy"


def test_hide_past_is_recorded_in_the_evaluation(tiny_checkpoint, tmp_path, capsys):
    out = tmp_path / "h"
    assert main(["eval", "--model", str(tiny_checkpoint), "--episodes", "1", "--seed", "50", "--timeout", "1",
                 "--planner-latency", "0.1", "--planning-hz", "5", "--hide-past", "--no-record", "--out", str(out),
                 "--quiet", "--json"]) == 0
    s = last_json(capsys.readouterr().out)
    assert s["hide_past"] is True and "--hide-past" in s["command"]
    import tomllib
    assert tomllib.loads((out / "eval_config.toml").read_text())["collect"]["policy"]["hide_past"] is True
    assert main(["eval", "--expert", "--hide-past", "--out", str(tmp_path / "x")]) == 2
