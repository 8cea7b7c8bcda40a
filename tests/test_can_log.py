"""CAN logs: the raw frames of a drive over CAN written beside its recording (ASC, BLF, candump .log via
python-can's writers), replayed headless (LogReader -> CanDecoder -> EKF) to the recorded EKF track
within 1 cm, with every injected fault reported at its time."""
from __future__ import annotations

import can
import pytest

from parkpilot.can_replay import compare_tracks, recorded_track, recording_beside, replay_can_log
from parkpilot.collection import CollectConfig, run_episode
from parkpilot.drivers.expert import ExpertConfig, ExpertDriver
from parkpilot.episode import EpisodeConfig, sample_episode
from parkpilot.errors import ConfigError, RecordingError
from parkpilot.estimation import Ekf
from parkpilot.evaluation.outcome import JudgeConfig
from parkpilot.loop import DriveLoop
from parkpilot.sim.vehicle import SimVehicleConfig
from parkpilot.sim_can import SimCanVehicle
from parkpilot.types import VehicleParams


def _drive(scene, log, seconds=5.0, seed=1, faults=()):
    p = VehicleParams()
    ep = sample_episode(scene, seed, EpisodeConfig(distance_class="short"), p)
    v = SimCanVehicle(scene, ep, p, SimVehicleConfig(render_cameras=False), autonomy="engaged", log=str(log))
    for kind, message, kw in faults:
        v.inject(kind, message, **kw)
    loop = DriveLoop(v, Ekf(p), ExpertDriver.for_episode(scene, ep, p, ExpertConfig()), goal=ep.target,
                     auto_engage=True)
    track = []
    try:
        while v.t < seconds - 1e-9:
            tick = loop.step()
            if tick.ego is not None:
                track.append((tick.t, tick.ego.x, tick.ego.y, tick.ego.yaw))
    finally:
        v.close()
    return track, [e.to_dict() for e in v.fault_events]


@pytest.mark.parametrize("fmt", ["asc", "blf", "log"])
def test_log_replay_reproduces_the_ekf_track(default_scene, tmp_path, fmt):
    log = tmp_path / f"drive.can.{fmt}"
    track, _ = _drive(default_scene, log)
    report = replay_can_log(log)
    cmp = compare_tracks(track, report.track)
    assert cmp["matched"] == len(track) > 100
    assert cmp["max_diff_m"] < 0.01
    assert report.tick_source == "heartbeat" and report.decode_errors == 0 and report.faults == []
    assert report.autonomy_states[0] == (0.0, "engaged")


def test_collect_sim_can_writes_the_log_beside_the_recording(default_scene, tmp_path):
    cfg = CollectConfig(episodes=1, range="short", seed=5, out=str(tmp_path), keep_all=True, cameras=False,
                        vehicle="sim-can", can_log="asc", judge=JudgeConfig(timeout_s=10.0))
    r = run_episode(cfg, 0)
    log = tmp_path / "expert_default_5.can.asc"
    assert r.kept and log.is_file()
    assert recording_beside(log) == tmp_path / "expert_default_5.mcap"
    report = replay_can_log(log)
    cmp = compare_tracks(recorded_track(recording_beside(log)), report.track)
    assert cmp["matched"] >= 0.95 * cmp["of"] and cmp["of"] > 100
    assert cmp["max_diff_m"] < 0.01                       # the recorded EKF track, within 1 cm


def test_discarded_episode_leaves_no_log(tmp_path):
    cfg = CollectConfig(episodes=1, range="short", seed=5, out=str(tmp_path), cameras=False,
                        vehicle="sim-can", can_log="log", judge=JudgeConfig(timeout_s=2.0))
    r = run_episode(cfg, 0)
    assert not r.kept and list(tmp_path.iterdir()) == []


def test_can_log_needs_sim_can():
    with pytest.raises(ConfigError, match="can_log"):
        CollectConfig(can_log="asc")
    with pytest.raises(ConfigError, match="vehicle"):
        CollectConfig(vehicle="boat")


def test_injected_faults_are_reported_with_their_time(default_scene, tmp_path):
    log = tmp_path / "faults.can.asc"
    faults = [("checksum", "ESC_IMU", {"start": 1.0, "count": 1}),
              ("drop", "STEERING_SENSOR", {"start": 2.0, "duration": 0.3}),
              ("babbling", None, {"start": 3.0, "duration": 0.1})]
    _, live = _drive(default_scene, log, seconds=4.0, faults=faults)
    report = replay_can_log(log)
    got = {f["fault"]: f["t"] for f in report.faults}
    assert got["checksum:ESC_IMU"] == pytest.approx(1.0, abs=0.011)
    assert 2.0 < got["timeout:STEERING_SENSOR"] <= 2.1 + 1e-6
    assert got["babbling:0x001"] == pytest.approx(3.0, abs=0.02)
    assert report.timeouts and report.decode_errors >= 1 and report.foreign_frames > 0
    assert [(f["fault"], f["t"]) for f in report.faults] == [(f["fault"], f["t"]) for f in live]
    sup = [e for e in report.supervisor_events if e["kind"] == "fault"]    # what the supervisor saw, when
    assert any("checksum:ESC_IMU" in r for e in sup for r in e["reasons"])
    assert sup[0]["t"] == pytest.approx(got["checksum:ESC_IMU"], abs=0.021)


def test_log_of_the_car_alone_is_cut_by_period(default_scene, tmp_path):
    full = tmp_path / "full.can.log"
    _drive(default_scene, full, seconds=3.0)
    car_only = tmp_path / "car.log"
    from parkpilot.vehicle.codec import default_codec
    tx = default_codec().tx_ids
    w = can.Logger(str(car_only))
    for m in can.LogReader(str(full)):
        if m.arbitration_id not in tx:
            w.on_message_received(m)
    w.stop()
    report = replay_can_log(car_only)
    assert report.tick_source == "period" and report.initialized_at_s is not None
    assert report.ticks == pytest.approx(3.0 / 0.02, abs=3)


def test_unreadable_logs(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        replay_can_log(tmp_path / "missing.asc")
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"LOGG" + bytes(40))
    with pytest.raises(RecordingError):
        replay_can_log(bad)
    empty = tmp_path / "empty.log"
    empty.write_text("")
    with pytest.raises(RecordingError, match="no frames"):
        replay_can_log(empty)


def test_sim_can_recordings_have_the_sim_channels(tmp_path):
    """Recordings over CAN are like any other (the training reads them the same way), plus the raw frames
    on their own channel; a simulator recording has no such channel."""
    from parkpilot.recording import EpisodeReader
    topics = {}
    for vehicle in ("sim", "sim-can"):
        out = tmp_path / vehicle
        cfg = CollectConfig(episodes=1, range="short", seed=5, out=str(out), keep_all=True, cameras=True,
                            vehicle=vehicle, judge=JudgeConfig(timeout_s=2.0))
        r = run_episode(cfg, 0)
        assert r.kept and r.frames > 0
        with EpisodeReader(r.file) as reader:
            topics[vehicle] = set(reader.topics())
    assert topics["sim-can"] == topics["sim"] | {"/can/frames"} and "/can/frames" not in topics["sim"]
