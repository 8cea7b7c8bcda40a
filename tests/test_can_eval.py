"""`parkpilot eval --vehicle sim-can`: the closed-loop evaluation through the simulated car's CAN bus (the
vehicles of `collect --vehicle`), with the same outcome as on SimVehicle for the same seed."""
from __future__ import annotations

import json

import pytest

from parkpilot.cli import main
from parkpilot.recording import EpisodeReader


def test_expert_eval_over_can_matches_sim(tmp_path, capsys):
    summary = {}
    for vehicle in ("sim", "sim-can"):
        out = tmp_path / vehicle
        assert main(["eval", "--expert", "--vehicle", vehicle, "--episodes", "1", "--range", "short", "--no-cameras",
                     "--out", str(out), "--quiet", "--json"]) == 0
        summary[vehicle] = s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert s["vehicle"] == vehicle and (f"--vehicle {vehicle}" in s["command"]) == (vehicle != "sim")
        (rec,) = out.glob("expert_*.mcap")
        assert ("/can/frames" in EpisodeReader(rec).topics()) == (vehicle == "sim-can")
    a, b = summary["sim"], summary["sim-can"]
    assert a["outcomes"] == b["outcomes"] == {"success": 1}
    assert abs(a["ape_m"] - b["ape_m"]) < 0.1 and abs(a["aot_s"] - b["aot_s"]) < 1.0
    assert b["soft_stops"] == 0 and b["emergency_stops"] == 0
    assert 'vehicle = "sim-can"' in (tmp_path / "sim-can" / "eval_config.toml").read_text()


def test_eval_refuses_the_real_car(tmp_path, capsys):
    """A real car cannot be judged (no ground truth): eval offers the two simulated vehicles only."""
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--expert", "--vehicle", "can", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "--vehicle" in capsys.readouterr().err
