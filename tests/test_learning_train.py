"""Training, checkpoints and the planner at their public seams: `parkpilot train` (single process, resumed
after a kill, two DDP processes, a local pretrained Qwen2 folder), `parkpilot evaluate-open-loop`, the
Planner API, and one-line errors for damaged checkpoints."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from parkpilot.cli import main as cli
from parkpilot.errors import CheckpointError
from parkpilot.learning import checkpoint as ckpt
from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset, collate
from parkpilot.learning.planner import Planner
from tests.conftest import ROOT

TINY = ROOT / "configs" / "tiny.toml"


def _config(tmp_path: Path, name: str = "tiny.toml", **train) -> Path:
    """configs/tiny.toml with [train] values replaced."""
    text = TINY.read_text()
    for key, value in train.items():
        lines = text.splitlines()
        hit = [i for i, l in enumerate(lines) if l.split("=")[0].strip() == key]
        line = f"{key} = {json.dumps(value)}"
        if hit:
            lines[hit[-1]] = line
        else:
            lines.append(line)
        text = "\n".join(lines) + "\n"
    path = tmp_path / name
    path.write_text(text)
    return path


def _train_subprocess(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, str(ROOT / "main.py"), "train", *args, "--quiet"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def one_episode(learning_recordings, tmp_path_factory):
    folder = tmp_path_factory.mktemp("one_episode")
    shutil.copy(learning_recordings[0], folder)
    return folder


@pytest.fixture(scope="module")
def trained(one_episode, tmp_path_factory):
    """A tiny model trained a few steps by the CLI (the checkpoint the other tests load)."""
    tmp = tmp_path_factory.mktemp("trained")
    out = tmp / "run"
    assert cli(["train", "--config", str(_config(tmp, max_steps=4)), "--data", str(one_episode),
                "--out", str(out), "--quiet"]) == 0
    return out


def _open_loop_l2(run: Path, data: Path, capsys) -> float:
    capsys.readouterr()
    assert cli(["evaluate-open-loop", "--model", str(run / "last"), "--data", str(data), "--split", "train",
                "--describe-every", "1000", "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["metrics"]["all"]
    assert m["samples"] > 10
    return m["l2"]


def test_tiny_model_learns_one_short_episode(one_episode, tmp_path, capsys):
    """The whole pipeline learns: a few hundred steps on one 8 s episode cut the open-loop L2 (measured as the
    planner runs, memory streamed) several-fold. (The issue's < 0.05 m memorisation needs several thousand
    steps of this tiny model: longer than `make test` allows on two cores.)"""
    before, after = tmp_path / "before", tmp_path / "after"
    for out, steps in ((before, 1), (after, 300)):
        cfg = _config(tmp_path, name=f"{out.name}.toml", max_steps=steps, lr=3e-3, warmup_steps=20,
                      frame_stride=4)
        assert cli(["train", "--config", str(cfg), "--data", str(one_episode), "--out", str(out), "--quiet"]) == 0
    l2_before, l2_after = _open_loop_l2(before, one_episode, capsys), _open_loop_l2(after, one_episode, capsys)
    assert l2_after < 0.4 and l2_after < l2_before / 5, (l2_before, l2_after)


def test_checkpoint_holds_everything_and_round_trips(trained, one_episode):
    last = trained / "last"
    for name in ("model.safetensors", "config.toml", "provenance.json", "train_state.json"):
        assert (last / name).is_file()
    assert (last / "tokenizer").is_dir()
    prov = ckpt.read_provenance(last)
    assert prov["steps"] == 4 and prov["seed"] == 0 and prov["data"][0]["sha256"]
    assert (trained / "train_log.csv").read_text().count("\n") == 5          # header + 4 steps
    assert (trained / "curves.png").stat().st_size > 0
    # two loads give the same model: identical outputs on the same frames, memory carried
    a, b = Planner.load(last), Planner.load(last)
    ds = ParkingDataset([one_episode], a.run.data, split="all", progress=False)
    ma, mb = a.model.new_memory(1), b.model.new_memory(1)
    for i in range(3):
        batch = collate([ds[i]])
        oa, ma = a.model(batch, ma)
        ob, mb = b.model(batch, mb)
        assert torch.equal(oa["trajectory"], ob["trajectory"])


def test_planner_plans_from_what_a_car_has(trained, learning_recordings):
    from parkpilot.recording import EpisodeReader
    from parkpilot.types import CameraCalibration, Slot, VehicleParams
    planner = Planner.load(trained / "last")
    reader = EpisodeReader(learning_recordings[0])
    cams = [CameraCalibration.from_dict(c) for c in reader.metadata.cameras]
    planner.reset(cams, VehicleParams(**reader.metadata.vehicle))
    goal = Slot(**reader.metadata.target_slot)
    plans = []
    for tick in reader.iter_ticks():
        if tick.ego is None:
            continue
        planner.observe(tick.ego, tick.bundle)
        if tick.bundle is not None and tick.bundle.cameras and planner.ready():
            plans.append(planner.plan(tick.ego, tick.bundle, goal, describe=len(plans) == 0))
        if len(plans) == 3:
            break
    assert len(plans) == 3
    p = plans[0]
    assert p.trajectory.points.shape == (30, 2) and np.isfinite(p.trajectory.points).all()
    assert p.trajectory.dt == pytest.approx(0.2) and p.latency_s > 0
    assert isinstance(p.description, str) and plans[1].description is None
    # the memory holds at most K entries whatever the episode length
    assert planner.memory.feats.shape[1] == planner.run.model.memory.size


def test_evaluate_open_loop_cli(trained, one_episode, tmp_path, capsys):
    png = tmp_path / "traj.png"
    assert cli(["evaluate-open-loop", "--model", str(trained / "last"), "--data", str(one_episode),
                "--split", "all", "--png", str(png), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    m = res["metrics"]
    assert m["all"]["samples"] > 0 and m["short"]["samples"] == m["all"]["samples"]
    assert {"l2", "hausdorff", "fourier"} <= set(m["all"])
    assert m["all"]["hausdorff"] >= m["all"]["l2"] * 0.5
    assert res["description"]["samples"] > 0 and "location" in res["description"]
    assert png.stat().st_size > 0


@pytest.mark.parametrize("damage, message", [
    ("truncate_weights", "damaged or not a safetensors file"),
    ("other_version", "format version"),
    ("other_config", "weights do not match the config"),
    ("no_tokenizer", "no tokenizer"),
    ("not_a_folder", "not a checkpoint folder"),
])
def test_damaged_checkpoints_are_one_line_errors(trained, one_episode, tmp_path, capsys, damage, message):
    bad = tmp_path / "ckpt"
    shutil.copytree(trained / "last", bad)
    if damage == "truncate_weights":
        data = (bad / "model.safetensors").read_bytes()
        (bad / "model.safetensors").write_bytes(data[: len(data) // 2])
    elif damage == "other_version":
        prov = json.loads((bad / "provenance.json").read_text())
        (bad / "provenance.json").write_text(json.dumps({**prov, "format_version": 99}))
    elif damage == "other_config":
        text = (bad / "config.toml").read_text()
        (bad / "config.toml").write_text(text.replace("width = 32", "width = 48", 1))
    elif damage == "no_tokenizer":
        shutil.rmtree(bad / "tokenizer")
    elif damage == "not_a_folder":
        shutil.rmtree(bad)
        bad.write_text("x")
    with pytest.raises(CheckpointError):
        Planner.load(bad)
    rc = cli(["evaluate-open-loop", "--model", str(bad), "--data", str(one_episode)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0] and "Traceback" not in err[0]


def test_init_from_starts_a_new_run_from_a_checkpoints_weights(trained, one_episode, tmp_path, capsys):
    # lr ~ 0: after one step the weights must still be the parent's (a fresh model would differ wholly)
    cfg = _config(tmp_path, max_steps=1, lr=1e-12, weight_decay=0.0)
    out = tmp_path / "tuned"
    assert cli(["train", "--config", str(cfg), "--init-from", str(trained / "last"), "--data", str(one_episode),
                "--out", str(out), "--quiet"]) == 0
    parent = ckpt.read_provenance(trained / "last")
    prov = ckpt.read_provenance(out / "last")
    assert prov["steps"] == 1 and prov["init_from"]["path"] == str(trained / "last")
    assert prov["init_from"]["steps"] == parent["steps"]
    from safetensors.torch import load_file
    a, b = load_file(str(trained / "last" / ckpt.MODEL_FILE)), load_file(str(out / "last" / ckpt.MODEL_FILE))
    assert a.keys() == b.keys()
    params = [k for k in a if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert params and all(torch.allclose(a[k], b[k], atol=1e-6) for k in params)
    # one or the other; and the source must be a checkpoint
    capsys.readouterr()
    assert cli(["train", "--resume", "--init-from", str(trained / "last"), "--data", str(one_episode),
                "--out", str(out)]) == 2
    assert cli(["train", "--init-from", str(tmp_path), "--data", str(one_episode),
                "--out", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--init-from" in err[0] and "provenance.json" in err[1]


def test_warm_start_takes_the_tensors_that_fit_from_another_config(one_episode, tmp_path, capsys):
    """A camera model warm-started from a no-cameras one: all but the vision is the blind model's (lr ~ 0,
    so one step leaves it as loaded), the backbone, adapter and sensor cross-attention start fresh."""
    blind_cfg = tmp_path / "blind.toml"
    tiny = _config(tmp_path, max_steps=2).read_text()
    blind_cfg.write_text(tiny.replace("[model]\n", "[model]\nuse_cameras = false\n", 1))
    blind = tmp_path / "blind"
    assert cli(["train", "--config", str(blind_cfg), "--data", str(one_episode), "--out", str(blind), "--quiet"]) == 0
    cfg = _config(tmp_path, name="warm.toml", max_steps=1, lr=1e-12, weight_decay=0.0)
    out = tmp_path / "warm"
    assert cli(["train", "--config", str(cfg), "--warm-start", str(blind / "last"), "--data", str(one_episode),
                "--out", str(out), "--quiet"]) == 0
    ws = ckpt.read_provenance(out / "last")["warm_start"]
    from safetensors.torch import load_file
    a, b = load_file(str(blind / "last" / ckpt.MODEL_FILE)), load_file(str(out / "last" / ckpt.MODEL_FILE))
    shared = [k for k in a if k in b]
    assert ws["path"] == str(blind / "last") and ws["tensors_loaded"] == len(shared) > 20
    assert {"backbone", "adapter"} <= set(ws["fresh"]) and ws["tensors_fresh"] == len(b) - len(shared)
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in shared)
    assert any(k.startswith("backbone.") for k in b) and not any(k.startswith("backbone.") for k in a)
    # the decoder's new sensor cross-attention starts at zero (silenced), the wholly new adapter does not
    layers = sorted({k.split(".attn.")[0] for k in b if k.startswith("decoder.layers.") and ".attn.o." in k})
    assert layers and ws["silenced"] == layers
    assert all(float(b[f"{n}.attn.o.weight"].abs().max()) < 1e-9 for n in layers)
    assert not any(n.startswith("adapter") for n in ws["silenced"])
    assert any(float(b[k].abs().max()) > 0 for k in b if k.startswith("adapter.") and ".attn.o.weight" in k)
    # warm_start_lr_scale: the loaded tensors learn at lr x scale (0: held), the fresh ones at lr; a resumed
    # run builds the same optimiser groups
    held_cfg = _config(tmp_path, name="held.toml", max_steps=2, lr=1e-3, warm_start_lr_scale=0.0)
    held = tmp_path / "held"
    assert cli(["train", "--config", str(held_cfg), "--warm-start", str(blind / "last"), "--data",
                str(one_episode), "--out", str(held), "--max-minutes", "1e-6", "--quiet"]) == 0
    assert ckpt.read_provenance(held / "last")["steps"] == 1
    assert cli(["train", "--resume", "--data", str(one_episode), "--out", str(held), "--quiet"]) == 0
    c = load_file(str(held / "last" / ckpt.MODEL_FILE))
    assert ckpt.read_provenance(held / "last")["steps"] == 2
    assert all(torch.equal(a[k], c[k]) for k in shared if a[k].is_floating_point())
    moved = [k for k in b if k not in a and not torch.allclose(b[k], c[k])]
    assert any(k.startswith("backbone.") for k in moved) and any(k.startswith("decoder.") for k in moved)
    # a new run only, from a checkpoint
    capsys.readouterr()
    assert cli(["train", "--resume", "--warm-start", str(blind / "last"), "--data", str(one_episode),
                "--out", str(out)]) == 2
    assert cli(["train", "--config", str(cfg), "--warm-start", str(tmp_path), "--data", str(one_episode),
                "--out", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--warm-start" in err[0] and "provenance.json" in err[1]


def test_a_run_is_never_overwritten_and_resume_needs_a_checkpoint(trained, one_episode, tmp_path, capsys):
    assert cli(["train", "--config", str(TINY), "--data", str(one_episode), "--out", str(trained)]) == 2
    assert "already here" in capsys.readouterr().err
    assert cli(["train", "--resume", "--data", str(one_episode), "--out", str(tmp_path / "none")]) == 2


def test_resume_after_a_kill_loses_at_most_the_checkpoint_interval(one_episode, tmp_path):
    cfg = _config(tmp_path, max_steps=40, checkpoint_minutes=0.0)         # a checkpoint after every step
    out = tmp_path / "run"
    proc = _train_subprocess(["--config", str(cfg), "--data", str(one_episode), "--out", str(out)])
    deadline = time.monotonic() + 120
    step = 0
    while time.monotonic() < deadline and step < 3:
        time.sleep(0.2)
        try:
            step = json.loads((out / "last" / "train_state.json").read_text())["progress"]["step"]
        except (OSError, ValueError, KeyError):
            pass
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    assert step >= 3, proc.stderr.read()
    saved = json.loads((out / "last" / "train_state.json").read_text())["progress"]
    logged = (out / "train_log.csv").read_text().count("\n") - 1
    assert logged - saved["step"] <= 1                                   # at most the step in flight lost
    assert cli(["train", "--resume", "--data", str(one_episode), "--out", str(out), "--quiet"]) == 0
    done = ckpt.read_provenance(out / "last")
    assert done["steps"] == 40                                            # the run's own config holds
    steps = [int(l.split(",")[0]) for l in (out / "train_log.csv").read_text().splitlines()[1:]]
    assert steps[-1] == 40 and set(range(1, 41)) <= set(steps)          # no step skipped


def test_two_ddp_processes_on_cpu(one_episode, learning_recordings, tmp_path):
    data = tmp_path / "two"
    data.mkdir()
    for f in learning_recordings:
        shutil.copy(f, data)
    cfg = _config(tmp_path, max_steps=3, batch_streams=1)
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          str(ROOT / "main.py"), "train", "--config", str(cfg), "--data", str(data), "--out",
                          str(out), "--quiet"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr[-2000:]
    prov = ckpt.read_provenance(out / "last")
    assert prov["world_size"] == 2 and prov["steps"] == 3


def test_a_local_pretrained_qwen2_folder_loads_through_llm(one_episode, tmp_path):
    from transformers import Qwen2Config, Qwen2ForCausalLM

    from parkpilot.learning.model.language import train_tokenizer
    folder = tmp_path / "qwen2-small"
    tok = train_tokenizer(["a small pretrained language model for the test", "location: lot"], 300)
    lm = Qwen2ForCausalLM(Qwen2Config(vocab_size=len(tok), hidden_size=48, intermediate_size=96,
                                      num_hidden_layers=2, num_attention_heads=4, num_key_value_heads=2,
                                      pad_token_id=tok.pad_token_id, eos_token_id=tok.eos_token_id))
    lm.save_pretrained(folder)
    tok.save_pretrained(folder)
    out = tmp_path / "run"
    assert cli(["train", "--config", str(_config(tmp_path, max_steps=2)), "--data", str(one_episode),
                "--out", str(out), "--llm", str(folder), "--quiet"]) == 0
    shutil.rmtree(folder)                      # the checkpoint stands alone
    planner = Planner.load(out / "last")
    assert planner.run.model.language.hidden == 48 and planner.run.model.language.pretrained == ""
    weights = ckpt.load_tensors(out / "last" / "model.safetensors", "cpu")
    lm_keys = [k for k in weights if "embed_tokens" in k]
    assert lm_keys and weights[lm_keys[0]].shape[1] == 48
