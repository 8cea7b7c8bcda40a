"""Process replay of the model's drives (slow: trains tiny models). A drive of `parkpilot eval` with a
modelled planner latency, by a model that plans from the ego state alone, re-runs through the planner,
the MPC and the supervisor with 0 differences; a model that saw the camera frames cannot be re-run
exactly (the recording holds only their JPEG encoding) and says so in one line."""
import json
from pathlib import Path

import pytest

from parkpilot.cli import main

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent


def _eval(ckpt: Path, out: Path, *, cameras: bool = False) -> Path:
    assert main(["eval", "--model", str(ckpt), "--range", "short", "--episodes", "1", "--seed", "11",
                 "--workers", "1", "--out", str(out), "--planner-latency", "0.05", "--timeout", "4"]
                + ([] if cameras else ["--no-cameras"])) == 0
    return next(out.glob("*.mcap"))


@pytest.fixture(scope="module")
def egocentric(learning_recordings, tmp_path_factory):
    """A tiny model without cameras (configs/tiny.toml, use_cameras = false), 3 steps, and its drive."""
    tmp = tmp_path_factory.mktemp("egocentric")
    cfg = tmp / "tiny_no_cameras.toml"
    cfg.write_text((ROOT / "configs" / "tiny.toml").read_text().replace("[model]\n", "[model]\nuse_cameras = false\n", 1))
    assert main(["train", "--config", str(cfg), "--data", str(learning_recordings[0].parent), "--out",
                 str(tmp / "run"), "--max-steps", "3", "--quiet"]) == 0
    ckpt = tmp / "run" / "last"
    return ckpt, _eval(ckpt, tmp / "eval")


def test_the_models_drive_re_runs_with_0_differences(egocentric, capsys):
    ckpt, rec = egocentric
    capsys.readouterr()
    assert main(["replay", str(rec), "--check", "--model", str(ckpt), "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["check"]
    assert c["ok"] and c["driver"] == "policy" and c["messages"]["/command/policy"] > 100


def test_without_the_model_it_is_one_line_and_exit_2(egocentric, capsys):
    capsys.readouterr()
    assert main(["replay", str(egocentric[1]), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "give --model" in err


def test_a_model_that_saw_the_cameras_is_not_re_runnable(tiny_checkpoint, tmp_path, capsys):
    rec = _eval(tiny_checkpoint, tmp_path / "eval", cameras=True)
    capsys.readouterr()
    assert main(["replay", str(rec), "--check", "--model", str(tiny_checkpoint)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "JPEG" in err
