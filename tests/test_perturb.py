"""Perturbed demonstrations (`collect --perturb SIGMA`, drivers/perturb.py) and the `expert_plan` label
(drivers/plan_label.py, /planning/expert_plan, the dataset's label source): bursts on the executed
commands that the recording flags tick by tick, labels that lead back to the expert's path, episodes that
still park, the same seed giving the same file, and one-line errors for a bad SIGMA."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.cli import main
from parkpilot.collection import CollectConfig, run_episode
from parkpilot.drivers.perturb import PerturbConfig, perturb_command
from parkpilot.drivers.plan_label import PlanLabelConfig, _timed, timed_future
from parkpilot.errors import ConfigError
from parkpilot.evaluation.outcome import JudgeConfig
from parkpilot.recording import EpisodeReader, codec
from parkpilot.types import Command, Gear, VehicleParams
from tests.conftest import ROOT

SCENE = str(ROOT / "scenes" / "default.toml")
SIGMA = 1.0
# The episode tests drive whole (or 25 s of) episodes: ~1 min on two free cores, but up to 5 min beside
# a training job, past the suite's 300 s per test.
pytestmark = pytest.mark.timeout(900)


def episode(out, sigma, *, cameras=False, timeout=None, seed=5, range="short"):
    judge = JudgeConfig() if timeout is None else JudgeConfig(timeout_s=timeout)
    cfg = CollectConfig(scene=SCENE, episodes=1, range=range, seed=seed, out=str(out), keep_all=True,
                        cameras=cameras, perturb=sigma, judge=judge)
    return run_episode(cfg, 0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The first 25 s of a long episode (seed 6: the aisle, where bursts happen; a short episode starts
    next to its slot, where none may) driven clean and perturbed (SIGMA 1, with cameras: the dataset
    needs them), ended by the judge's time-out."""
    base = tmp_path_factory.mktemp("perturb")
    clean = episode(base / "clean", 0.0, seed=6, range="long", timeout=25.0)
    perturbed = episode(base / "perturbed", SIGMA, cameras=True, seed=6, range="long", timeout=25.0)
    return clean, perturbed


def ticks(path):
    return list(EpisodeReader(path).iter_ticks(decode_images=False))


def ekf_track(ts):
    return np.array([(t.ego.t, t.ego.x, t.ego.y) for t in ts if t.ego is not None])


def to_world(points, ego):
    c, s = math.cos(ego.yaw), math.sin(ego.yaw)
    p = np.asarray(points, float)
    return np.stack([ego.x + c * p[:, 0] - s * p[:, 1], ego.y + s * p[:, 0] + c * p[:, 1]], axis=-1)


def distance_to(path_xy, pts):
    """Each point's distance to the nearest point of a (densely sampled) path."""
    return np.min(np.linalg.norm(pts[:, None, :] - path_xy[None, :, :], axis=-1), axis=1)


# --- units -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [-0.5, math.nan, math.inf])
def test_a_bad_sigma_is_a_config_error(bad):
    with pytest.raises(ConfigError) as e:
        CollectConfig(perturb=bad)
    assert e.value.field == "perturb"
    with pytest.raises(ConfigError):
        PerturbConfig(sigma=bad)


@pytest.mark.parametrize("arg", ["--perturb=-1", "--perturb=nan", "--perturb=inf"])
def test_a_bad_sigma_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys, arg):
    rc = main(["collect", "--expert", "--scene", SCENE, "--episodes", "1", "--out", str(tmp_path / "x"),
               "--no-cameras", "--quiet", arg])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "perturb" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


def test_the_perturbation_is_in_the_resolved_config_only_when_on():
    from parkpilot.collection import resolved_config
    assert "perturb" not in resolved_config(CollectConfig())["collect"]          # old run folders resume
    r = resolved_config(CollectConfig(perturb=0.5))
    assert r["collect"]["perturb"] == 0.5 and r["perturb"]["sigma"] == 0.5


def test_a_perturbed_command_stays_within_the_cars_limits():
    p = VehicleParams()
    lim = p.max_steering_wheel_angle
    c = perturb_command(Command(lim - 0.1, 0.9, 0.0, Gear.R), 3.0, 0.5, p)
    assert c.steering_wheel_angle == pytest.approx(lim) and c.throttle == 1.0 and c.brake == 0.0
    assert c.gear is Gear.R
    c = perturb_command(Command(0.0, 0.1, 0.0, Gear.D), -1.0, -0.3, p)
    assert c.steering_wheel_angle == -1.0 and c.throttle == 0.0 and c.brake == pytest.approx(0.2)


def test_the_plan_label_follows_the_path_in_time_and_closes_an_offset():
    xy = np.column_stack([np.arange(0, 30.01, 0.1), np.zeros(301)])
    speeds = np.full(301, 2.0)
    cfg = PlanLabelConfig(accel=100.0)
    on = timed_future(xy, speeds, np.zeros(0, int), 0, (0.0, 0.0, 0.0), 2.0, cfg)
    assert on.shape == (80, 2)
    assert np.allclose(on[:, 0], 2.0 * 0.1 * np.arange(1, 81), atol=1e-3) and np.allclose(on[:, 1], 0.0)
    # 0.5 m left of the path: the label starts there and ends on it (to the car's right)
    off = timed_future(xy, speeds, np.zeros(0, int), 0, (0.0, 0.5, 0.0), 2.0, cfg)
    assert off[0, 1] == pytest.approx(-0.5 + 0.5 * math.exp(-0.1), abs=1e-3)
    assert off[-1, 1] == pytest.approx(-0.5, abs=1e-3)
    assert np.all(np.diff(off[:, 1]) < 0)



@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 3000), start=st.floats(0.0, 1.0), n_cusps=st.integers(0, 4),
       speed=st.floats(0.1, 6.0), v0=st.floats(0.0, 6.0), seed=st.integers(0, 2**16),
       count=st.sampled_from([80, 400]))
def test_the_plan_label_of_a_long_path_is_that_of_the_whole_path(n, start, n_cusps, speed, v0, seed, count):
    # timed_future times only a prefix of the path that reaches past its horizon: the label must be
    # the very one the whole path gives, cusps and slow stretches beyond the prefix included.
    rng = np.random.default_rng(seed)
    heading = np.cumsum(rng.normal(0.0, 0.05, n))
    xy = np.cumsum(0.1 * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)
    speeds = speed * rng.uniform(0.2, 1.0, n)
    cusps = np.sort(rng.choice(np.arange(1, n), size=min(n_cusps, n - 1), replace=False))
    i0 = int(start * (n - 1))
    pose = (float(xy[i0, 0]) + 0.2, float(xy[i0, 1]) - 0.1, float(heading[i0]))
    cfg = PlanLabelConfig(count=count)          # 8 s or, reaching past the first prefix, 40 s
    got = timed_future(xy, speeds, cusps, i0, pose, v0, cfg)
    whole, _ = _timed(xy, speeds, cusps, i0, n, pose, v0, cfg)
    assert np.array_equal(got, whole)


# --- the episodes ------------------------------------------------------------------------------------

def test_bursts_are_flagged_tick_by_tick(runs):
    clean, perturbed = runs
    rd = EpisodeReader(perturbed.file)
    info = rd.outcome["perturbation"]
    assert info["sigma"] == SIGMA and info["bursts"] >= 1 and rd.metadata.extra["perturb"]["sigma"] == SIGMA
    ts = ticks(perturbed.file)
    flags = np.array([t.perturbed for t in ts])
    assert flags.sum() == info["perturbed_ticks"] > 0
    assert sum(t.expert_plan is not None for t in ts) > 0.9 * len(ts)
    # flagged ticks come in bursts of at most 1.5 s with clean gaps of at least 2 s between them
    edges = np.flatnonzero(np.diff(np.r_[0, flags.astype(int), 0]))
    starts, ends = edges[::2], edges[1::2]
    assert len(starts) == info["bursts"]
    assert np.all((ends - starts) * 0.02 <= 1.5 + 0.03)
    assert np.all((starts[1:] - ends[:-1]) * 0.02 >= 2.0 - 0.03)
    # the offsets are recorded on exactly the flagged ticks, and never near the slot
    for t in ts:
        p = t.expert_plan
        if p is not None:
            assert p.perturbed == (p.steer_offset != 0.0 or p.pedal_offset != 0.0)
    goal = rd.metadata.target_slot
    for k in np.flatnonzero(flags):
        e = ts[k].ego
        assert math.hypot(e.x - goal["x"], e.y - goal["y"]) >= PerturbConfig().min_goal_distance_m
    # the clean run drives the same until the first burst, then the commands part ways
    cts = ticks(clean.file)
    first = int(starts[0])
    same = [codec.encode_command(a.final, a.t) == codec.encode_command(b.final, b.t)
            for a, b in zip(cts[:first], ts[:first])]
    assert all(same)
    assert codec.encode_command(cts[first].final, 0.0) != codec.encode_command(ts[first].final, 0.0)


def test_the_executed_commands_differ_from_the_experts_exactly_at_the_flagged_ticks(runs, monkeypatch):
    """Process replay with the perturbation off re-runs the same EKF and expert on the recorded sensor
    streams: its expert commands differ from the recorded (executed) ones at the flagged ticks, only."""
    import parkpilot.collection as collection
    from parkpilot.process_replay import replay
    _, perturbed = runs
    flags = np.array([t.perturbed for t in ticks(perturbed.file)])
    assert replay(perturbed.file).ok                    # with the recorded bursts: re-runs exactly
    monkeypatch.setattr(collection, "perturb_config", lambda config: PerturbConfig(sigma=0.0))
    report = replay(perturbed.file)
    assert report.differing["/command/expert"] == flags.sum()
    assert report.first.tick == int(np.flatnonzero(flags)[0]) and report.first.topic == "/command/expert"


def test_labels_at_perturbed_ticks_lead_back_to_the_experts_path(runs):
    """(b): at a perturbed tick the expert_plan label lies closer to the clean run's path than the future
    the perturbed car drove (in the next 6 s, the dataset's horizon). All in the EKF's estimate, which
    the expert drives by (its error is the same in both runs)."""
    clean, perturbed = runs
    clean_path = ekf_track(ticks(clean.file))[:, 1:]
    ts = ticks(perturbed.file)
    track = ekf_track(ts)
    label_d, driven_d = [], []
    for t in ts:
        if not t.perturbed or t.t + 6.0 > track[-1, 0]:
            continue
        q = t.t + 0.2 * np.arange(1, 31)
        label = to_world(np.stack([np.interp(0.2 * np.arange(1, 31), t.expert_plan.step_s * np.arange(0, 81),
                                             np.r_[0.0, t.expert_plan.points[:, k]]) for k in (0, 1)], -1), t.ego)
        driven = np.stack([np.interp(q, track[:, 0], track[:, k]) for k in (1, 2)], -1)
        label_d.append(distance_to(clean_path, label).mean())
        driven_d.append(distance_to(clean_path, driven).mean())
    assert len(label_d) > 10
    assert np.mean(label_d) < 0.6 * np.mean(driven_d), (np.mean(label_d), np.mean(driven_d))


def test_a_perturbed_episode_still_parks_and_its_seed_reproduces_it(tmp_path):
    """(c) a whole short episode, perturbed, parks within the acceptance bound; (d) the same seed again
    gives the same recording: every message, and the outcome but for what the wall clock decides."""
    def content(r):
        rd = EpisodeReader(r.file)
        msgs = [(c.topic, m.log_time, m.data) for _, c, m in rd.raw_messages()]
        # the outcome minus what the wall clock decides (its end time, the planner's seconds)
        o = rd.outcome
        return msgs, {k: o[k] for k in ("outcome", "accepted", "position_error_m", "heading_error_deg", "t",
                                        "events", "replans", "perturbation", "supervisor")}
    a = episode(tmp_path / "a", SIGMA)
    assert a.outcome == "success" and a.accepted, a.detail
    assert EpisodeReader(a.file).outcome["perturbation"]["perturbed_ticks"] > 0
    b = episode(tmp_path / "b", SIGMA)
    assert (a.outcome, a.position_error_m, a.ticks) == (b.outcome, b.position_error_m, b.ticks)
    assert content(a) == content(b)


# --- the dataset -------------------------------------------------------------------------------------

def test_expert_plan_labels_match_the_driven_future_on_clean_recordings(learning_recordings):
    from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
    ds = ParkingDataset([learning_recordings[0].parent], DatasetConfig(label_source="expert_plan"), split="all",
                        workers=1, progress=False)
    assert all(e["has_expert_plan"] and e["perturbed_frames"] == 0 for e in ds.episodes())
    d = ds.label_difference("expert_plan", "ground_truth")
    # 0.31 m on these two short recordings at the expert's speeds (20 / 10 km/h); the label's error grows
    # with the distance a 6 s future covers (plan_label.py), and a badly timed label is over 0.4 m
    assert d["frames"] > 10 and d["l2"] < 0.35, d
    s = ds[len(ds) // 2]
    assert tuple(s["target"].shape) == (30, 2) and s["valid"] == 1.0


def test_perturbed_frames_can_be_kept_or_skipped(runs):
    from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
    _, perturbed = runs
    folder = EpisodeReader(perturbed.file).path.parent
    keep = ParkingDataset([folder], DatasetConfig(label_source="expert_plan"), split="all", workers=1,
                          progress=False)
    ep = keep.episodes()[0]
    assert ep["perturbed_frames"] > 0 and ep["perturbed_ticks"] == EpisodeReader(perturbed.file).outcome[
        "perturbation"]["perturbed_ticks"]
    # the frames before the expert's first plan (the EKF settling) have no label: no loss for them
    assert 0 < ep["frames_without_plan"] < 20
    assert sum(float(keep[i]["valid"]) == 0.0 for i in range(len(keep))) == ep["frames_without_plan"]
    skip = ParkingDataset([folder], DatasetConfig(label_source="expert_plan", perturbed="skip"), split="all",
                          workers=1, progress=False)
    assert sum(float(skip[i]["valid"]) == 0.0 for i in range(len(skip))) == \
        ep["perturbed_frames"] + ep["frames_without_plan"]
    # a driven label skips every frame whose 6 s future holds a burst: more than the bursts' own frames
    driven = ParkingDataset([folder], DatasetConfig(perturbed="skip"), split="all", workers=1, progress=False)
    assert sum(float(driven[i]["valid"]) == 0.0 for i in range(len(driven))) > 3 * ep["perturbed_frames"]
    # the labels at the perturbed frames are the expert's plan, not the driven path
    d = keep.label_difference("expert_plan", "ground_truth", frames="perturbed")
    assert d["frames"] > 0 and d["l2"] > keep.label_difference("expert_plan", "ground_truth", frames="clean")["l2"]
    with pytest.raises(ConfigError):
        DatasetConfig(perturbed="drop")


def test_expert_plan_labels_need_recordings_that_have_them(tmp_path, learning_recordings):
    """A recording without /planning/expert_plan (older than 1.4) is a one-line DatasetError."""
    from parkpilot.errors import DatasetError
    from parkpilot.learning.data.dataset import DatasetConfig, ParkingDataset
    from tests.conftest import copy_recording_without
    src, dst = learning_recordings[0], tmp_path / "old.mcap"
    copy_recording_without(src, dst, lambda topic: topic == codec.EXPERT_PLAN)
    assert all(t.expert_plan is None and not t.perturbed for t in EpisodeReader(dst).iter_ticks(decode_images=False))
    ParkingDataset([dst], DatasetConfig(), split="all", workers=1, progress=False)      # the others still work
    with pytest.raises(DatasetError, match="expert_plan"):
        ParkingDataset([dst], DatasetConfig(label_source="expert_plan"), split="all", workers=1, progress=False)
