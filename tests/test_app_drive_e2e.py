"""End to end, headless: posted key events drive the car from a short episode into its slot, the
episode is saved, `parkpilot inspect` reports its streams, `parkpilot replay --check-sim` re-simulates it
exactly and `parkpilot replay --check` (process replay: the keys through the keyboard, the EKF and the
supervisor) reports 0 differences."""
import json

import pytest

from parkpilot.app.keyscript import BotConfig, ParkingKeyBot, find_parking_seed
from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.app.window import AppConfig, DriveApp
from parkpilot.cli import main
from parkpilot.episode import EpisodeConfig
from parkpilot.recording import EpisodeReader
from parkpilot.scene import DEFAULT_SCENE, load_scene

CFG = EpisodeConfig(occupancy=0.0, distance_class="short")   # a free lot: the bot drives one simple arc


@pytest.fixture(scope="module")
def parked(tmp_path_factory):
    out = tmp_path_factory.mktemp("drive")
    seed = find_parking_seed(load_scene(DEFAULT_SCENE), CFG)
    session = DriveSession(DriveOptions(seed=seed, out=str(out), episode_config=CFG))
    bot = ParkingKeyBot(session.scene, session.episode, session.params, BotConfig(quit_after_save=True))
    app = DriveApp(session, AppConfig(headless=True, lockstep=True))
    result = app.run(max_frames=1200, script=bot)
    return result, bot, out


def test_keys_park_the_car_and_the_episode_is_saved(parked):
    result, bot, out = parked
    assert bot.saved                                          # the bot pressed Enter once parked
    assert len(result["saved"]) == 1                          # the next (untouched) episode is not kept
    assert result["frames"] < 1200                            # the bot closed the window after saving
    rd = EpisodeReader(result["saved"][0])
    assert rd.outcome["outcome"] == "success", rd.outcome
    assert rd.outcome["position_error_m"] < 0.6 and rd.outcome["heading_error_deg"] < 10.0
    assert rd.outcome["slot_id"] == rd.metadata.target_slot["id"]
    assert not list(out.glob("*.partial"))


def test_inspect_reports_the_streams(parked, capsys):
    path = parked[0]["saved"][0]
    assert main(["inspect", path, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    frames = info["frames"]
    for topic in ("/tick", "/sensors/imu", "/sensors/wheel_speed", "/sensors/gnss", "/estimation/ego_state",
                  "/command/keyboard", "/command/final", "/input/keys", "/ground_truth/vehicle",
                  "/camera/front", "/camera/rear", "/camera/left", "/camera/right"):
        assert frames.get(topic, 0) > 0, topic
    assert abs(info["rates"]["/tick"] - 50.0) < 0.5
    assert abs(info["rates"]["/camera/front"] - 10.0) < 0.5


def test_replay_check_is_exact(parked, capsys):
    path = parked[0]["saved"][0]
    assert main(["replay", path, "--check", "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["check"]
    assert c["ok"] and c["differences"] == 0 and c["messages"]["/command/keyboard"] > 100
    assert main(["replay", path, "--check-sim", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["check_sim"]
    assert out["ok"] and out["compared"] == out["ticks"] > 100
    assert out["max_position_diff_m"] == 0.0 and out["max_yaw_diff_rad"] == 0.0
    assert out["first_diff_tick"] is None and out["sensor_mismatches"] == 0
