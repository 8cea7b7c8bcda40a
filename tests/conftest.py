import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def default_scene():
    from parkpilot.scene import load_scene
    return load_scene(ROOT / "scenes" / "default.toml")


@pytest.fixture(scope="session")
def compact_scene():
    from parkpilot.scene import load_scene
    return load_scene(ROOT / "scenes" / "compact.toml")


@pytest.fixture(scope="session")
def learning_recordings(tmp_path_factory):
    """Two short expert recordings with cameras (8 s and 12 s of driving, ended by the judge's time-out),
    shared by the learning tests: cheap (~3 s) and real (the collection runner wrote them)."""
    from parkpilot.collection import CollectConfig, run_episode
    from parkpilot.evaluation.outcome import JudgeConfig
    out = tmp_path_factory.mktemp("learning_recordings")
    for i, timeout in enumerate((8.0, 12.0)):
        cfg = CollectConfig(scene=str(ROOT / "scenes" / "default.toml"), episodes=2, range="short", seed=3,
                            out=str(out), keep_all=True, judge=JudgeConfig(timeout_s=timeout))
        run_episode(cfg, i)
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 2
    return files


@pytest.fixture(scope="session")
def tiny_checkpoint(learning_recordings, tmp_path_factory):
    """A TINY ParkingTransformer trained for 5 steps on the two learning recordings (configs/tiny.toml):
    it will not park, but it plans through the real Planner, for the policy/eval/app plumbing tests."""
    from parkpilot.cli import main
    run = tmp_path_factory.mktemp("tiny_run") / "run"
    assert main(["train", "--config", str(ROOT / "configs" / "tiny.toml"), "--data",
                 str(learning_recordings[0].parent), "--out", str(run), "--max-steps", "5", "--quiet"]) == 0
    ckpt = run / "last"
    assert (ckpt / "model.safetensors").exists()
    return ckpt


def drive_and_save(options, ticks: int = 90):
    """A DriveSession with these options, W held for `ticks` ticks, the episode saved; its SaveResult."""
    from parkpilot.app.session import DriveSession
    s = DriveSession(options)
    s.key("w", True)
    for _ in range(ticks):
        s.tick()
    r = s.save_and_next()
    s.close(save=False)
    assert r.saved
    return r
