"""Process replay (`parkpilot replay FILE --check`) over the committed corpus (tests/data/replay/, made by
make_corpus.py): every file re-runs to 0 differences; a changed EKF or planner parameter shows as the
first difference, with its tick, topic and field; recordings it cannot re-run are one line and exit 2."""
import dataclasses
import json
import math
from pathlib import Path

import pytest

from parkpilot.cli import main
from parkpilot.config import to_dict
from parkpilot.drivers.expert import ExpertDriver
from parkpilot.drivers.planning import PlannerConfig
from parkpilot.drivers.planning.speed import SpeedConfig
from parkpilot.drivers.policy import PolicyConfig
from parkpilot.estimation import Ekf, EkfConfig
from parkpilot.process_replay import replay
from parkpilot.recording import EpisodeReader, EpisodeWriter, codec
from parkpilot.types import Command

CORPUS = Path(__file__).parent / "data" / "replay"
FILES = sorted(CORPUS.glob("*.mcap"))
KEYBOARD, EXPERT = CORPUS / "keyboard.mcap", CORPUS / "expert_short.mcap"


def rewrite(src: Path, dst: Path, *, meta=None, tick_fn=None) -> Path:
    rd = EpisodeReader(src)
    w = EpisodeWriter(dst, meta(rd.metadata) if meta else rd.metadata)
    for tick in rd.iter_ticks(decode_images=False):
        kw = tick.write_kwargs()
        w.write_tick(**(tick_fn(tick.index, kw) if tick_fn else kw))
    return w.finish(rd.outcome)


def one_line(err: str) -> bool:
    return err.count("\n") == 1 and "Traceback" not in err


def test_the_corpus_holds_each_driver_small():
    assert {f.name for f in FILES} == {"expert_short.mcap", "expert_long.mcap", "keyboard.mcap"}
    for f in FILES:
        rd = EpisodeReader(f)
        assert f.stat().st_size < 500_000 and 100 <= rd.ticks <= 500, f
        assert not any(t.startswith(codec.CAMERA_PREFIX) for t in rd.topics()), f
    assert EpisodeReader(KEYBOARD).topics()[codec.KEYS] > 5


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_every_corpus_recording_replays_with_0_differences(path, capsys):
    assert main(["replay", str(path), "--check", "--json"]) == 0
    c = json.loads(capsys.readouterr().out)["check"]
    rd = EpisodeReader(path)
    assert c["ok"] and c["differences"] == 0 and c["first_difference"] is None
    assert c["ticks"] == rd.ticks and c["driver"] == rd.metadata.driver
    # every tick's command sent and mode, and every recorded estimate and driver command, were compared
    topics = rd.topics()
    for topic in (codec.EGO, codec.FINAL_COMMAND, codec.MODE, codec.SUPERVISOR_EVENTS,
                  codec.command_topic(rd.metadata.driver)):
        assert c["messages"][topic] == topics[topic], topic


def test_the_text_report_says_0_differences(capsys):
    assert main(["replay", str(KEYBOARD), "--check"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "process replay of the keyboard drive" in out and ": 0 differences" in out


def test_a_changed_ekf_parameter_shows_at_the_first_estimate(monkeypatch, capsys):
    first_fix = next(t.index for t in EpisodeReader(KEYBOARD).iter_ticks(decode_images=False)
                     if t.ego is not None and math.isfinite(t.ego.x))
    init = Ekf.__init__

    def noisier_gnss(self, params=None, config=None):
        init(self, params, dataclasses.replace(config or EkfConfig(), gnss_white_sigma=0.31))
    monkeypatch.setattr(Ekf, "__init__", noisier_gnss)
    r = replay(KEYBOARD)
    assert not r.ok and r.first.topic == codec.EGO and r.first.tick >= first_fix
    assert r.first.recorded != r.first.recomputed and r.first.field
    assert main(["replay", str(KEYBOARD), "--check"]) == 1
    out = capsys.readouterr().out
    assert f"first at tick {r.first.tick} " in out and f"{codec.EGO} {r.first.field}: recorded " in out


def test_a_changed_planner_parameter_shows_at_the_first_planned_command(monkeypatch):
    init = ExpertDriver.__init__

    def slower(self, scene, target, parked=(), params=None, config=None, **kw):
        # the planner's steering-rate budget: it sets the speed of the first, sharply curved leg
        speed = dataclasses.replace(SpeedConfig(), steer_rate_fraction=0.9 * SpeedConfig().steer_rate_fraction)
        init(self, scene, target, parked, params,
             dataclasses.replace(config, planner=PlannerConfig(park=config.park, speed=speed)), **kw)
    monkeypatch.setattr(ExpertDriver, "__init__", slower)
    r = replay(EXPERT)
    assert not r.ok
    # the estimate is the same until the car moves differently; the expert's command differs first
    assert r.first.topic == codec.command_topic("expert"), r.first
    assert r.first.field in ("steering_wheel_angle", "throttle", "brake", "gear")
    recorded = next(t for t in EpisodeReader(EXPERT).iter_ticks(decode_images=False) if t.index == r.first.tick)
    assert getattr(recorded.commands["expert"], r.first.field) == r.first.recorded


def test_the_tolerance_relaxes_numbers_only(tmp_path, capsys):
    def nudge(i, kw):
        if i == 120:
            c = kw["commands"]["keyboard"]
            kw["commands"]["keyboard"] = dataclasses.replace(c, steering_wheel_angle=c.steering_wheel_angle + 1e-12)
        return kw
    bad = rewrite(KEYBOARD, tmp_path / "nudged.mcap", tick_fn=nudge)
    assert main(["replay", str(bad), "--check", "--json"]) == 1
    d = json.loads(capsys.readouterr().out)["check"]["first_difference"]
    assert (d["tick"], d["topic"], d["field"]) == (120, "/command/keyboard", "steering_wheel_angle")
    assert d["recorded"] - d["recomputed"] == pytest.approx(1e-12, rel=1e-3)
    assert main(["replay", str(bad), "--check", "--tolerance", "1e-9"]) == 0
    assert "0 differences" in capsys.readouterr().out

    def regear(i, kw):
        if i == 120:
            kw["final"] = dataclasses.replace(kw["final"], gear="N")
        return kw
    bad = rewrite(KEYBOARD, tmp_path / "regeared.mcap", tick_fn=regear)
    assert main(["replay", str(bad), "--check", "--tolerance", "1e-9"]) == 1
    assert "first at tick 120 (t=2.42 s) /command/final gear: recorded 'N'" in capsys.readouterr().out


def test_a_missing_message_is_a_difference(tmp_path):
    def drop(i, kw):
        if i == 50:
            kw["ego"] = None
        return kw
    r = replay(rewrite(KEYBOARD, tmp_path / "dropped.mcap", tick_fn=drop))
    assert (r.first.tick, r.first.topic, r.first.recorded, r.first.recomputed) == (50, codec.EGO, "absent", "present")
    assert r.differences == 1


def test_check_sim_still_re_simulates_the_physics(capsys):
    assert main(["replay", str(KEYBOARD), "--check-sim", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["check_sim"]["ok"]


def test_a_damaged_recording_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(EXPERT.read_bytes()[:150_000])
    assert main(["replay", str(bad), "--check"]) == 2
    assert one_line(capsys.readouterr().err)


def _meta(**changes):
    def edit(m):
        extra = dict(m.extra)
        extra.update(changes.pop("extra", {}))
        return dataclasses.replace(m, extra=extra, **changes)
    return edit


@pytest.mark.parametrize("what, meta, argv, message", [
    ("no driver", _meta(driver=""), [], "names no driver"),
    ("no seed", _meta(seed=None), [], "no seed"),
    ("bad park mode", _meta(extra={"park": "sideways"}), [], "extra.park"),
    ("policy, no model", _meta(driver="policy", extra={"policy": to_dict(PolicyConfig(checkpoint="runs/x"))}), [],
     "give --model"),
    ("policy on the wall clock", _meta(driver="policy", extra={"policy": to_dict(PolicyConfig(checkpoint="runs/x"))}),
     ["--model", "runs/x"], "measured latency"),
])
def test_what_cannot_be_re_run_is_one_line_and_exit_2(what, meta, argv, message, tmp_path, capsys):
    bad = rewrite(EXPERT, tmp_path / "bad.mcap", meta=meta)
    assert main(["replay", str(bad), "--check", *argv]) == 2, what
    err = capsys.readouterr().err
    assert one_line(err) and message in err, err


def test_a_drive_with_a_model_is_not_re_runnable(tmp_path, capsys):
    bad = rewrite(KEYBOARD, tmp_path / "model.mcap", meta=_meta(extra={"model": "runs/x/best"}))
    assert main(["replay", str(bad), "--check"]) == 2
    err = capsys.readouterr().err
    assert one_line(err) and "background thread" in err


def test_a_command_nobody_gave_is_caught(tmp_path):
    def brake(i, kw):
        if i == 60:
            kw["final"] = Command(kw["final"].steering_wheel_angle, 0.0, 1.0, kw["final"].gear)
        return kw
    r = replay(rewrite(EXPERT, tmp_path / "braked.mcap", tick_fn=brake))
    assert (r.first.tick, r.first.topic) == (60, codec.FINAL_COMMAND) and r.differences == 1
