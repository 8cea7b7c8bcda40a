import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

# Before any test module imports numpy: importing parkpilot pins numpy's and OpenBLAS's CPU kernels
# (parkpilot/cpu_kernels.py), which the process-replay corpus needs to re-run bit for bit. A test module
# that imports numpy first would otherwise load it unpinned for the whole worker.
import parkpilot  # noqa: E402,F401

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


def copy_recording_without(src, dst, drop) -> None:
    """Copy a recording without the messages whose topic `drop(topic)` is true (raw MCAP copy: every other
    byte of every other message, the metadata and the JPEGs stay exactly as they were)."""
    from mcap.reader import make_reader

    from parkpilot.recording.container import LIBRARY, new_mcap_writer
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        writer = new_mcap_writer(out)
        writer.start(profile="", library=LIBRARY)
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, dict(m.metadata))
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if drop(channel.topic):
                continue
            if channel.id not in channels:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id], dict(channel.metadata))
            writer.add_message(channels[channel.id], log_time=msg.log_time, data=msg.data,
                               publish_time=msg.publish_time, sequence=msg.sequence)
        writer.finish()
