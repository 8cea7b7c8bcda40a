"""`parkpilot pipeline`: collect -> pretrain -> train -> ship -> eval -> report on a tiny config, resumable
by stage; and the shipped format (int8 / fp16 weights) that the planner loads."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from parkpilot.cli import main
from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.run_config import RunConfig
from parkpilot.learning.ship import quantize, ship

ROOT = Path(__file__).resolve().parents[1]

TINY_PIPELINE = """
[pipeline]
scene = "scenes/compact.toml"
episodes = 1
range = "short"
perturb = 0.3
seed = 0
workers = 1
pretrain_config = "{pretrain}"
pretrain_minutes = 5.0
train_config = "{train}"
train_minutes = 5.0
train_processes = 1
max_steps = 3
eval_episodes = 1
expert_eval_episodes = 1
eval_timeout_s = 4.0
"""


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pipeline")
    cfg = tmp / "pipeline.toml"
    tiny = (ROOT / "configs" / "tiny.toml").read_text()
    blind = tmp / "tiny_no_cameras.toml"                  # the pretrain stage's model: tiny.toml without cameras
    blind.write_text(tiny.replace("[model]\n", "[model]\nuse_cameras = false\n", 1))
    cfg.write_text(TINY_PIPELINE.format(pretrain=blind, train=ROOT / "configs" / "tiny.toml"))
    out = tmp / "run"
    assert main(["pipeline", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    return cfg, out


def test_pipeline_runs_every_stage_and_reports(pipeline_run):
    cfg, out = pipeline_run
    state = json.loads((out / "pipeline.json").read_text())
    assert all(state["stages"][s]["done"] for s in ("collect", "pretrain", "train", "ship", "eval", "report"))
    assert state["stages"]["collect"]["episodes"] == 1
    # the camera model was warm-started from the no-cameras one the pretrain stage trained
    assert ckpt.read_provenance(out / "pretrain" / "last")["steps"] == 3
    assert ckpt.read_run_config(out / "pretrain" / "last", RunConfig).model.use_cameras is False
    assert ckpt.read_run_config(out / "train" / "last", RunConfig).model.use_cameras is True
    warm = ckpt.read_provenance(out / "train" / "last")["warm_start"]
    assert Path(warm["path"]).resolve() == (out / "pretrain" / "last").resolve()
    collected = (out / "data" / "collect_config.toml").read_text()       # the pipeline's range and perturb
    assert 'range = "short"' in collected and "perturb = 0.3" in collected
    assert (out / "train" / "last" / "model.safetensors").exists()
    prov = ckpt.read_provenance(out / "model")
    assert prov["shipped"]["weights"] == "int8"
    assert set(prov["figures_shipped"]) == {"eval_short", "eval_long"}
    for name in ("eval_short", "eval_long", "expert_short", "expert_long"):
        s = json.loads((out / name / "summary.json").read_text())
        assert s["episodes"] == 1 and (out / name / "paths.png").exists()
    report = (out / "report.md").read_text()
    assert "| shipped model (`model/`) | short | 1 |" in report
    assert "| expert (reference) | long | 1 |" in report
    assert "train/curves.png" in report and "pretrain/curves.png" in report
    assert "Pretraining (`pretrain/`" in report and "short range, perturbed (sigma 0.3)" in report


def test_pipeline_resumes_only_unfinished_stages(pipeline_run, capsys):
    cfg, out = pipeline_run
    state = json.loads((out / "pipeline.json").read_text())
    state["stages"]["report"]["done"] = False          # as if killed while writing the report
    (out / "pipeline.json").write_text(json.dumps(state))
    (out / "report.md").unlink()
    before = (out / "model" / "model.safetensors").stat().st_mtime_ns
    assert main(["pipeline", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert all(f"{s}: done earlier" in text for s in ("collect", "pretrain", "train", "eval"))
    assert (out / "report.md").exists()
    assert (out / "model" / "model.safetensors").stat().st_mtime_ns == before


def test_pipeline_refuses_other_config_and_foreign_folder(pipeline_run, tmp_path, capsys):
    cfg, out = pipeline_run
    other = tmp_path / "other.toml"
    other.write_text(cfg.read_text().replace("\nepisodes = 1", "\nepisodes = 3"))
    capsys.readouterr()
    assert main(["pipeline", "--config", str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "differs in episodes)" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    assert main(["pipeline", "--config", str(cfg), "--out", str(tmp_path / "x")]) == 2
    assert "notes.txt" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    for line, field in (("weights = 'int4'", "pipeline.weights"), ("range = 'medium'", "pipeline.range"),
                        ("perturb = -0.1", "pipeline.perturb"), ("perturb = true", "pipeline.perturb"),
                        ("pretrain_minutes = 10.0", "pipeline.pretrain_minutes"),
                        ("pretrain_config = 'configs/tiny.toml'", "pipeline.pretrain_minutes")):
        bad.write_text(f"[pipeline]\n{line}\n")
        assert main(["pipeline", "--config", str(bad), "--out", str(tmp_path / "y")]) == 2
        err = capsys.readouterr().err
        assert field in err and len(err.strip().splitlines()) == 1, (line, err)
        assert not (tmp_path / "y").exists()


def test_pipeline_without_a_pretrain_config_skips_that_stage(tmp_path, capsys):
    cfg = tmp_path / "pipeline.toml"
    text = TINY_PIPELINE.format(pretrain="", train=ROOT / "configs" / "tiny.toml")
    cfg.write_text(text.replace('pretrain_config = ""\npretrain_minutes = 5.0\n', ""))
    assert main(["pipeline", "--config", str(cfg), "--out", str(tmp_path / "run"), "--until", "pretrain",
                 "--quiet"]) == 0
    state = json.loads((tmp_path / "run" / "pipeline.json").read_text())
    assert state["stages"]["pretrain"]["skipped"] is True and state["stages"]["pretrain"]["done"] is True
    assert "train" not in state["stages"] and not (tmp_path / "run" / "pretrain").exists()


@pytest.mark.parametrize("scheme, tol, ratio", [("int8", 0.02, 3.0), ("fp16", 1e-3, 1.8)])
def test_shipped_weights_are_smaller_and_load_close(pipeline_run, tmp_path, scheme, tol, ratio):
    _, out = pipeline_run
    src = out / "train" / "last"
    dst = ship(src, tmp_path / scheme, weights=scheme)
    full = ckpt.load_tensors(src / "model.safetensors")
    size_src, size_dst = ((d / "model.safetensors").stat().st_size for d in (src, dst))
    assert size_src / size_dst > ratio
    from parkpilot.learning.planner import Planner
    planner = Planner.load(dst)                            # the strict loader accepts the shipped file
    loaded = planner.model.state_dict()
    for k, w in full.items():
        if w.is_floating_point() and w.numel() > 0:
            err = (loaded[k].float() - w.float()).abs().max().item()
            assert err <= tol * max(w.abs().max().item(), 1e-6), k
    assert "train_state.json" not in {p.name for p in dst.iterdir()}


def test_int8_is_per_row_and_exact_on_representable_values():
    w = torch.tensor([[1.0, -0.5, 0.25] * 2000, [100.0, 50.0, -25.0] * 2000])
    q = quantize({"w": w, "b": torch.ones(3)}, "int8")
    assert q["w"].dtype == torch.int8 and q["b"].dtype == torch.float16
    back = ckpt.dequantize(q)
    assert torch.allclose(back["w"], w, rtol=0.01)          # each row has its own scale
    assert back["b"].dtype == torch.float32


def test_ship_command_writes_a_loadable_folder_and_refuses_other_folders(pipeline_run, tmp_path, capsys):
    _, out = pipeline_run
    assert main(["ship", str(out / "train" / "last"), "--out", str(tmp_path / "m")]) == 0
    assert "int8 weights" in capsys.readouterr().out
    assert ckpt.read_provenance(tmp_path / "m")["shipped"]["weights"] == "int8"
    (tmp_path / "notes").mkdir()
    assert main(["ship", str(out / "train" / "last"), "--out", str(tmp_path / "notes")]) == 2
    assert main(["ship", str(tmp_path / "nothing"), "--out", str(tmp_path / "n")]) == 2
    assert "not a checkpoint folder" in capsys.readouterr().err
