"""The CLI over CAN: `parkpilot collect --vehicle sim-can --can-log asc` writes the raw frames beside the
recording; `parkpilot replay LOG` decodes them and reproduces the recorded EKF track."""
import json

from parkpilot.cli import main
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")


def test_collect_over_can_then_replay_the_log(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["collect", "--scene", SCENE, "--episodes", "1", "--range", "short", "--seed", "5", "--out", str(out),
               "--no-cameras", "--keep-all", "--json", "--quiet", "--vehicle", "sim-can", "--can-log", "asc"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["collisions"] == 0
    log = out / "expert_default_5.can.asc"
    assert log.is_file() and (out / "expert_default_5.mcap").is_file()
    rc = main(["replay", str(log), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["can"]
    assert d["faults"] == [] and d["decode_errors"] == 0 and d["ticks"] > 100
    assert d["against"]["max_diff_m"] < 0.01 and d["against"]["matched"] > 100
    rc = main(["replay", str(log)])
    text = capsys.readouterr().out
    assert rc == 0 and "no faults" in text and "largest difference" in text
    assert main(["replay", str(log), "--check"]) == 2


def test_can_log_without_sim_can_is_refused(tmp_path, capsys):
    rc = main(["collect", "--scene", SCENE, "--episodes", "1", "--out", str(tmp_path / "x"), "--quiet",
               "--can-log", "asc"])
    assert rc == 2 and "can_log" in capsys.readouterr().err


def test_drive_over_can_headless(capsys):
    for extra in (["--vehicle", "sim-can"], ["--vehicle", "can", "--can-interface", "virtual", "--can-channel",
                                              "test-drive-can"]):
        rc = main(["drive", "--headless", "--no-record", "--lockstep", "--max-frames", "10", "--json", *extra])
        assert rc == 0
        assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 10


def test_drive_bad_can_interface_is_one_line(capsys):
    rc = main(["drive", "--headless", "--no-record", "--vehicle", "can", "--can-interface", "nope"])
    assert rc == 2 and "CAN bus" in capsys.readouterr().err
