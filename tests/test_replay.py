"""`parkpilot replay`: the physics determinism check (--check-sim, and that it catches a difference), the
process replay of a fresh drive (--check), playing the recorded streams through the EKF (also for
real-car recordings without ground truth or scene), video. The process replay's own tests:
test_process_replay.py."""
import dataclasses
import json

import cv2
import pytest

from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.cli import main
from parkpilot.errors import RecordingError
from parkpilot.recording import EpisodeReader, EpisodeWriter
from parkpilot.recording.replay import check_determinism, play
from parkpilot.types import Command


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    s = DriveSession(DriveOptions(seed=5, out=str(out)))
    s.key("w", True)
    for i in range(150):
        if i == 40:
            s.key("a", True)
        if i == 90:
            s.key("a", False)
        s.tick()
    return s.close().path


def rewrite(src, dst, *, meta=None, tick_fn=None):
    rd = EpisodeReader(src)
    w = EpisodeWriter(dst, meta(rd.metadata) if meta else rd.metadata)
    for tick in rd.iter_ticks():
        kw = tick.write_kwargs()
        if tick_fn:
            kw = tick_fn(tick.index, kw)
        w.write_tick(**kw)
    return w.finish(rd.outcome)


@pytest.fixture(scope="module")
def real_car(recording, tmp_path_factory):
    """The same drive as a real car would record it: no ground truth, no scene, no seed."""
    def meta(m):
        # a real car's drive records its keyboard settings as any drive does
        keep = {k: v for k, v in m.extra.items() if k == "keyboard_config"}
        return dataclasses.replace(m, scene_text="", scene_sha256="", seed=None, extra=keep)

    def strip(i, kw):
        kw["truth"] = None
        return kw
    return rewrite(recording, tmp_path_factory.mktemp("real") / "car.mcap", meta=meta, tick_fn=strip)


def test_check_reports_zero_for_our_recording(recording):
    r = check_determinism(recording)
    assert r.ok and r.max_position_diff_m == 0.0 and r.compared == r.ticks == 150


def test_check_catches_a_changed_command(recording, tmp_path, capsys):
    def tamper(i, kw):
        if i == 60:
            c = kw["final"]
            kw["final"] = Command(c.steering_wheel_angle, 0.0, 1.0, c.gear)     # a brake nobody pressed
        return kw
    bad = rewrite(recording, tmp_path / "bad.mcap", tick_fn=tamper)
    assert main(["replay", str(bad), "--check-sim", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)["check_sim"]
    assert not out["ok"] and out["max_position_diff_m"] > 0.01
    assert out["first_diff_tick"] == 61                       # the command acts during the next read


def test_check_needs_a_simulator_recording(real_car, capsys):
    assert main(["replay", str(real_car), "--check-sim"]) == 2
    assert "no ground truth" in capsys.readouterr().err


def test_process_replay_of_a_fresh_drive_and_of_the_same_drive_as_a_real_car(recording, real_car, capsys):
    # the keyboard needs no scene: a real car's keyboard drive re-runs as well (no ground truth read)
    for path in (recording, real_car):
        assert main(["replay", str(path), "--check", "--json"]) == 0
        c = json.loads(capsys.readouterr().out)["check"]
        assert c["ok"] and c["ticks"] == 150 and c["messages"]["/command/keyboard"] == 150


def test_check_names_the_missing_episode_config(recording, tmp_path):
    def meta(m):
        extra = dict(m.extra)
        extra.pop("episode_config")
        return dataclasses.replace(m, extra=extra)
    p = rewrite(recording, tmp_path / "old.mcap", meta=meta)
    with pytest.raises(RecordingError, match="episode_config"):
        check_determinism(p)


def test_play_runs_the_ekf_over_the_recorded_streams(recording):
    r = play(recording)
    assert r.ticks == 150 and r.has_ground_truth
    assert r.initialized_at_s is not None and r.initialized_at_s < 0.5
    assert r.path_length_m > 1.0
    assert r.max_diff_to_recorded_ego_m == pytest.approx(0.0, abs=1e-9)    # same EKF, same inputs
    assert r.max_diff_to_truth_m < 2.0
    assert r.camera_frames == {"front": 30, "rear": 30, "left": 30, "right": 30}


def test_play_a_real_car_recording(real_car, capsys):
    seen = []
    r = play(real_car, on_tick=lambda tick, ego: seen.append(tick.index))
    assert not r.has_ground_truth and r.max_diff_to_truth_m is None
    assert seen == list(range(150)) and r.path_length_m > 1.0 and r.end is not None
    assert main(["replay", str(real_car), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["play"]
    assert out["ticks"] == 150 and out["estimated_path_points"] == len(out["estimated_path"]) > 10


@pytest.mark.parametrize("which", ["recording", "real_car"])
def test_video(which, request, tmp_path, capsys):
    src = request.getfixturevalue(which)
    out = tmp_path / "v.mp4"
    assert main(["replay", str(src), "--video", str(out)] + (["--check"] if which == "recording" else [])) == 0
    cap = cv2.VideoCapture(str(out))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n += 1
        shape = frame.shape
    # 3 s at 25 fps; without ground truth, drawing starts when the EKF initialises (first GNSS fix)
    assert n == 75 if which == "recording" else 65 <= n < 75
    assert shape[0] == 480 and shape[1] > 640                 # view + camera column
    assert "wrote" in capsys.readouterr().out
