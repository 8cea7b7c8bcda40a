"""Drives over CAN record their raw frames on /can/frames beside the decoded streams: every frame of every
tick (the same frames the CAN log beside it holds), replayable by `parkpilot replay REC --can` exactly as
the log is, with the model's planner along (`--model`) fed the recorded camera frames; old readers skip
the channel, and such a recording trains like any other."""
from __future__ import annotations

import json
import shutil

import can
import pytest

from parkpilot.can_replay import compare_tracks, recorded_track, replay_can_log
from parkpilot.cli import main
from parkpilot.collection import CollectConfig, run_episode
from parkpilot.evaluation.outcome import JudgeConfig
from parkpilot.recording import EpisodeReader
from parkpilot.recording import codec
from parkpilot.vehicle.codec import default_codec
from tests.conftest import ROOT, drive_and_save

TX = len(default_codec().profile.tx)           # command frames per tick (STEER, LONG, GEAR, HEARTBEAT)


@pytest.fixture(scope="module")
def can_drive(tmp_path_factory):
    """One 8 s expert drive over sim-can with cameras, recorded with its CAN log beside it (~5 s)."""
    out = tmp_path_factory.mktemp("can_drive")
    r = run_episode(CollectConfig(episodes=1, range="short", seed=3, out=str(out), keep_all=True, cameras=True,
                                  vehicle="sim-can", can_log="asc", judge=JudgeConfig(timeout_s=8.0)), 0)
    assert r.kept
    return out / "expert_default_3.mcap", out / "expert_default_3.can.asc"


def _frame(t: float, m) -> tuple:
    return round(t, 6), m.arbitration_id, bytes(m.data), m.dlc, m.is_rx, m.is_extended_id, m.is_error_frame


def test_the_recording_holds_every_frame_of_its_ticks(can_drive):
    rec, log = can_drive
    ticks = list(EpisodeReader(rec).iter_ticks(decode_images=False))
    recorded = [_frame(f.t, f) for tick in ticks for f in tick.can_frames]
    logged = [_frame(m.timestamp, m) for m in can.LogReader(str(log))]
    # the log also has the frames close() sends after the last tick (one last heartbeat set)
    assert recorded == logged[:-TX] and len(logged) == len(recorded) + TX
    tx = [sum(not f.is_rx for f in tick.can_frames) for tick in ticks]
    assert tx[0] == 2 * TX and set(tx[1:]) == {TX}     # tick 0 also holds the t = 0 announcement
    hb = default_codec().by_name["HEARTBEAT"].frame_id
    assert all(tick.can_frames[-1].arbitration_id == hb for tick in ticks)
    assert all(f.t <= tick.t + 1e-9 for tick in ticks for f in tick.can_frames)


def test_a_keyboard_drive_over_can_records_its_frames(tmp_path):
    """`parkpilot drive --vehicle sim-can`: the app's recorder gets the frames through the same loop."""
    from parkpilot.app.session import DriveOptions
    r = drive_and_save(DriveOptions(scene=str(ROOT / "scenes" / "compact.toml"), seed=4, out=str(tmp_path),
                                    vehicle="sim-can", render_cameras=False))
    d = replay_can_log(r.path).to_dict()
    assert d["ticks"] == EpisodeReader(r.path).ticks and d["faults"] == []
    assert compare_tracks(recorded_track(r.path), d["track"])["max_diff_m"] == 0.0


def test_replaying_the_recording_is_replaying_its_log(can_drive):
    rec, log = can_drive
    a, b = replay_can_log(log).to_dict(), replay_can_log(rec).to_dict()
    assert a["frames"] == b["frames"] + TX                  # close()'s frames, after the last tick
    assert a["autonomy_states"][:-1] == b["autonomy_states"] and a["autonomy_states"][-1][1] == "manual"
    for key in ("frames", "autonomy_states", "path"):
        a.pop(key), b.pop(key)
    assert a == b and b["ticks"] > 300 and b["track"]
    cmp = compare_tracks(recorded_track(rec), b["track"])
    assert cmp["matched"] == cmp["of"] > 300 and cmp["max_diff_m"] == 0.0    # the recorded EKF, exactly


def test_replay_cli_takes_a_recording_as_a_can_source(can_drive, tmp_path, capsys):
    rec, _ = can_drive
    assert main(["replay", str(rec), "--can", "--json"]) == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["can"]
    assert d["tick_source"] == "heartbeat" and d["faults"] == [] and d["decode_errors"] == 0
    assert d["against"]["recording"] == str(rec) and d["against"]["max_diff_m"] == 0.0
    assert d["planner"] is None
    sim = run_episode(CollectConfig(episodes=1, range="short", seed=3, out=str(tmp_path), keep_all=True,
                                    cameras=False, judge=JudgeConfig(timeout_s=1.0)), 0)
    assert "/can/frames" not in EpisodeReader(sim.file).topics()             # a simulator drive has none
    assert main(["replay", sim.file, "--can"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no raw CAN frames" in err and len(err.splitlines()) == 1
    assert main(["replay", str(rec), "--can", "--check"]) == 2
    assert main(["replay", str(rec), "--model", "x"]) == 2 and "--can" in capsys.readouterr().err


def test_old_readers_skip_the_channel(can_drive, monkeypatch):
    """A reader without the CanFrame schema (a 1.1 parkpilot) reads the rest of the file unchanged."""
    rec, _ = can_drive
    new = list(EpisodeReader(rec).iter_ticks(decode_images=False))
    monkeypatch.delitem(codec._DECODERS, "parkpilot.CanFrame")
    old = list(EpisodeReader(rec).iter_ticks(decode_images=False))
    assert len(old) == len(new) and all(t.can_frames == [] for t in old)

    def rest(ticks):
        return [(t.t, t.final, t.mode, t.ego and (t.ego.x, t.ego.y, t.ego.yaw), t.bundle and len(t.bundle.imu))
                for t in ticks]

    assert rest(old) == rest(new)


def test_the_frame_schema_is_one_foxglove_reads():
    from tests.test_recording_roundtrip import _check_foxglove_schema
    _check_foxglove_schema(json.loads(codec.schema_bytes("parkpilot.CanFrame")), "parkpilot.CanFrame")


def test_replay_with_a_model_plans_from_the_recorded_cameras(can_drive, tiny_checkpoint, capsys):
    rec, _ = can_drive
    # 1 Hz keeps it quick: one plan of even the tiny model takes ~0.1-0.5 s on a shared 2-core machine
    args = ["replay", str(rec), "--can", "--model", str(tiny_checkpoint), "--planning-hz", "1"]
    assert main(args + ["--json"]) == 0
    p = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["can"]["planner"]
    assert p["errors"] == 0 and 6 <= p["plans"] <= 8           # 1 Hz over ~7 s of EKF state
    assert 0 < p["latency_p50_ms"] <= p["latency_p99_ms"]
    assert main(args[:-1] + ["0"]) == 2 and "--planning-hz" in capsys.readouterr().err


def test_replay_with_a_model_refuses_a_source_without_camera_frames(can_drive, tiny_checkpoint, tmp_path, capsys):
    _, log = can_drive
    assert main(["replay", str(log), "--model", str(tiny_checkpoint)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no camera frames" in err and "model needs them" in err
    blind = run_episode(CollectConfig(episodes=1, range="short", seed=3, out=str(tmp_path), keep_all=True,
                                      cameras=False, vehicle="sim-can", judge=JudgeConfig(timeout_s=1.0)), 0)
    assert main(["replay", blind.file, "--can", "--model", str(tiny_checkpoint)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no camera frames" in err and "model needs them" in err


def test_a_sim_can_recording_trains_like_any_other(can_drive, tmp_path):
    from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
    rec, _ = can_drive
    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(rec, data)
    ds = ParkingDataset([data], DatasetConfig(), split="all", workers=1, progress=False)
    assert len(ds) > 20 and ds[0]["images"].shape[0] == 4
    run = tmp_path / "run"
    assert main(["train", "--config", str(ROOT / "configs" / "tiny.toml"), "--data", str(data), "--out", str(run),
                 "--max-steps", "2", "--quiet"]) == 0
    assert (run / "last" / "model.safetensors").is_file()
