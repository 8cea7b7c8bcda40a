"""learning.data without recordings: feature builders against hand-computed poses, the description
format (property test), manoeuvre rules, smoothing, and the clip sampler's stream/clip/padding/first
semantics on a stand-in dataset."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.learning.data import describe
from parkpilot.learning.data.dataset import ClipBatchSampler, DatasetConfig, FirstIndex, split_of
from parkpilot.learning.data.features import (PoseHistory, ego_vector, future_points, goal_vector,
                                              past_points)
from parkpilot.learning.data.index import smooth_track
from parkpilot.types import EgoState, Gear, Slot, VehicleParams


# --- features ------------------------------------------------------------------------------------

def _line_track(yaw=0.0, speed=1.0, t_end=10.0):
    """Driving straight from the origin along heading `yaw` at `speed` for t in [0, t_end]."""
    t = np.arange(0.0, t_end + 1e-9, 0.02)
    poses = np.stack([speed * t * math.cos(yaw), speed * t * math.sin(yaw), np.full_like(t, yaw)], axis=1)
    return t, poses


def test_past_and_future_points_on_a_straight_line():
    t, poses = _line_track(t_end=12.0)
    past = past_points(t, poses, 5.0, (5.0, 0.0, 0.0))
    future = future_points(t, poses, 5.0, (5.0, 0.0, 0.0))
    assert past.shape == (10, 2) and future.shape == (30, 2)
    assert past.dtype == np.float32 and future.dtype == np.float32
    np.testing.assert_allclose(past[:, 0], -0.2 * np.arange(1, 11), atol=1e-6)       # row 0 = t - 0.2
    np.testing.assert_allclose(future[:, 0], 0.2 * np.arange(1, 31), atol=1e-6)
    np.testing.assert_allclose(past[:, 1], 0.0, atol=1e-6)


def test_points_are_in_the_current_ego_frame():
    # heading north: world +y is ego +x; a pose 1 m to the east of the car is ego (0, -1)
    t, poses = _line_track(yaw=math.pi / 2)
    future = future_points(t, poses, 2.0, (0.0, 2.0, math.pi / 2), step=0.5, count=2)
    np.testing.assert_allclose(future, [[0.5, 0.0], [1.0, 0.0]], atol=1e-6)
    shifted = future_points(t, poses, 2.0, (1.0, 2.0, math.pi / 2), step=0.5, count=1)
    np.testing.assert_allclose(shifted, [[0.5, 1.0]], atol=1e-6)     # the track is 1 m to the car's left


def test_before_the_start_the_first_pose_repeats_and_past_the_end_the_last():
    t, poses = _line_track(t_end=4.0)
    past = past_points(t, poses, 0.3, (0.3, 0.0, 0.0))
    np.testing.assert_allclose(past[0], [-0.2, 0.0], atol=1e-6)       # t = 0.1 is on the track
    np.testing.assert_allclose(past[1:], [[-0.3, 0.0]] * 9, atol=1e-6)  # t < 0: the first pose (origin)
    future = future_points(t, poses, 3.5, (3.5, 0.0, 0.0))
    np.testing.assert_allclose(future[:2, 0], [0.2, 0.4], atol=1e-6)
    np.testing.assert_allclose(future[2:, 0], 0.5, atol=1e-6)          # padded with the last pose (4, 0)


def test_linear_interpolation_between_samples():
    t = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    np.testing.assert_allclose(future_points(t, poses, 0.0, (0, 0, 0), step=0.25, count=2),
                               [[0.25, 0.5], [0.5, 1.0]], atol=1e-6)


def test_ego_and_goal_vectors():
    ego = EgoState(t=1.0, x=3.0, y=4.0, yaw=0.1, v=-1.2, yaw_rate=0.05, accel=0.3, steering_wheel_angle=-2.0,
                   throttle=0.1, brake=0.2, gear=Gear.R)
    v = ego_vector(ego, VehicleParams(width=1.8, length=4.5))
    assert v.dtype == np.float32 and v.shape == (9,)
    np.testing.assert_allclose(v, [0.3, 0.05, -1.2, 1.8, 4.5, -2.0, 0.1, 0.2, -1.0], rtol=1e-6)
    assert ego_vector(EgoState(0, 0, 0, 0, 0, gear=Gear.D), VehicleParams())[8] == 1.0
    assert ego_vector(EgoState(0, 0, 0, 0, 0, gear=Gear.P), VehicleParams())[8] == 0.0
    slot = Slot(3, "B", 7, 10.0, 20.0, 1.5, 2.5, 5.0)
    np.testing.assert_allclose(goal_vector(slot), [10.0, 20.0, 1.5, 2.5, 5.0], rtol=1e-6)
    np.testing.assert_allclose(goal_vector({"x": 10.0, "y": 20.0, "yaw": 1.5, "width": 2.5, "length": 5.0,
                                            "row": "B"}), goal_vector(slot))


def test_pose_history_gives_the_datasets_past_points():
    t, poses = _line_track(yaw=0.4)
    h = PoseHistory(horizon_s=2.0)
    for k in range(len(t)):
        if t[k] > 6.0 + 1e-9:
            break
        h.append(t[k], poses[k])
    now = poses[300]
    np.testing.assert_allclose(h.past(6.0, now), past_points(t, poses, 6.0, now), atol=1e-6)
    assert len(h) < 110                                        # bounded: ~2 s of 50 Hz samples
    assert np.all(PoseHistory().past(0.0, (1, 2, 3)) == 0.0)   # no history: every past pose is now


# --- description format ------------------------------------------------------------------------------

_targets = st.builds(lambda row, n: f"{row}{n:02d}", st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZ", min_size=1, max_size=2),
                     st.integers(0, 999))
_answers = st.fixed_dictionaries({
    name: st.one_of(st.none(), _targets if name == "target" else st.sampled_from(describe.VOCAB[name]))
    for name in describe.FIELDS})


@settings(max_examples=200, deadline=None)
@given(_answers)
def test_parse_of_format_is_identity(fields):
    text = describe.format_answer(fields)
    assert describe.parse_answer(text) == fields
    codes = describe.encode_fields(fields)
    assert codes.dtype == np.int64 and codes.shape == (len(describe.FIELDS),)
    decoded = describe.decode_fields(codes, target=fields["target"])
    assert decoded == fields


def test_answer_format_is_fixed():
    fields = {"location": "lot", "congestion": "medium", "manoeuvre": "reverse", "target": "B07",
              "bearing": "rear_left", "distance": "near"}
    assert describe.format_answer(fields) == ("location: lot; congestion: medium; manoeuvre: reverse; "
                                              "target: B07; bearing: rear_left; distance: near")
    assert describe.format_answer({}) == "; ".join(f"{f}: unknown" for f in describe.FIELDS)
    with pytest.raises(ValueError):
        describe.format_answer({"location": "garage"})
    for f in describe.FIELDS:
        assert f in describe.PROMPT


def test_parse_is_tolerant():
    got = describe.parse_answer("Maneuver = Turn Left,\nLOCATION: Entrance; target: b7; distance: far.; "
                                "bearing: rear-left; congestion: gridlock")
    assert got == {"location": "entrance", "congestion": None, "manoeuvre": "turn_left", "target": "B07",
                   "bearing": "rear_left", "distance": "far"}
    assert describe.parse_answer("") == {f: None for f in describe.FIELDS}
    assert describe.parse_answer("location: lot; location: road")["location"] == "lot"


def test_field_accuracy():
    truth = [{"location": "lot", "manoeuvre": "stop", "target": "A01"},
             {"location": "road", "manoeuvre": "forward", "target": None}]
    preds = ["location: lot; manoeuvre: stop; target: A01", "location: lot; manoeuvre: forward"]
    acc = describe.field_accuracy(preds, truth)
    assert acc["location"] == 0.5 and acc["manoeuvre"] == 1.0 and acc["target"] == 1.0
    assert math.isnan(acc["bearing"]) and acc["all"] == 0.5 and acc["n"] == 2


def test_target_vocabulary_is_fixed():
    assert describe.encode_fields({"target": "A00"})[3] == 0
    assert describe.encode_fields({"target": "B07"})[3] == 107
    assert describe.encode_fields({"target": "row1-07"})[3] == -1


# --- label rules -------------------------------------------------------------------------------------

def _track(fn, t_end=6.0, dt=0.02):
    t = np.arange(0.0, t_end + 1e-9, dt)
    return t, np.array([fn(x) for x in t])


def test_manoeuvre_rules():
    at = np.array([1.0])
    cases = {
        "forward": lambda t: (2.0 * t, 0.0, 0.0),
        "stop": lambda t: (0.05 * t, 0.0, 0.0),
        "reverse": lambda t: (-1.0 * t, 0.0, 0.0),
        "turn_left": lambda t: (5 * math.sin(0.4 * t), 5 * (1 - math.cos(0.4 * t)), 0.4 * t),   # 46 deg in 2 s
        "turn_right": lambda t: (5 * math.sin(0.4 * t), -5 * (1 - math.cos(0.4 * t)), -0.4 * t),
    }
    for expected, fn in cases.items():
        t, p = _track(fn)
        assert describe.manoeuvres(t, p, at) == [expected], expected

    def lane(sign):
        # 1.5 m sideways over 2 s at 3 m/s, heading following the path
        def f(t):
            s = np.clip((t - 1.0) / 2.0, 0.0, 1.0)
            y = sign * 1.5 * (s - math.sin(2 * math.pi * s) / (2 * math.pi))
            dy = sign * 1.5 * (1 - math.cos(2 * math.pi * s)) / 2.0 if 0 < s < 1 else 0.0
            return (3.0 * t, y, math.atan2(dy, 3.0))
        return f
    for sign, expected in ((1, "change_lane_left"), (-1, "change_lane_right")):
        t, p = _track(lane(sign))
        assert describe.manoeuvres(t, p, at) == [expected]
    # a long gentle curve (14 deg in 2 s at 3.5 m/s) ends 0.84 m to the side, all of it explained by
    # the arc: "forward", not a lane change
    w, r = 0.12, 3.5 / 0.12
    t, p = _track(lambda t: (r * math.sin(w * t), r * (1 - math.cos(w * t)), w * t))
    assert describe.manoeuvres(t, p, at) == ["forward"]


def test_bearing_sectors():
    assert describe.bearing_of(1, 0) == "front"
    assert describe.bearing_of(1, 1) == "front_left"
    assert describe.bearing_of(0, 1) == "left"
    assert describe.bearing_of(-1, 0.1) == "rear"
    assert describe.bearing_of(-1, -1) == "rear_right"
    assert describe.bearing_of(0.2, -1) == "right"
    assert describe.bearing_of(1, -0.8) == "front_right"


def test_label_frames_without_a_scene_leaves_scene_fields_unknown():
    t, p = _track(lambda t: (t, 0.0, 0.0))
    fields, near = describe.label_frames(t, p, np.array([1.0, 2.0]), vehicle=VehicleParams(),
                                         target={"x": 25.0, "y": 0.0, "row": "C", "index": 3})
    assert [f["location"] for f in fields] == [None, None]
    assert [f["congestion"] for f in fields] == [None, None]
    assert fields[0]["target"] == "C03" and fields[0]["bearing"] == "front" and fields[0]["distance"] == "mid"
    assert not near.any()


def test_smoothing_removes_jitter_and_keeps_the_motion():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 20.0, 0.02)
    truth = np.stack([np.sin(0.3 * t) * 5, 0.5 * t, 0.1 * t], axis=1)
    noisy = truth + rng.normal(0, 0.05, truth.shape)
    smooth = smooth_track(t, noisy, cutoff_hz=1.0)
    inner = slice(50, -50)
    assert np.abs(smooth - truth)[inner].mean() < 0.4 * np.abs(noisy - truth)[inner].mean()
    assert np.abs(smooth - truth)[inner].max() < 0.05
    short = noisy[:5]
    np.testing.assert_array_equal(smooth_track(t[:5], short), short)    # too short to filter: unchanged


# --- split and sampler -------------------------------------------------------------------------------

def test_split_depends_on_the_episode_and_seed_only():
    shas = [f"{k:064x}" for k in range(400)]
    splits = [split_of(s, 0.25, 0) for s in shas]
    assert 0.18 < splits.count("val") / 400 < 0.32
    assert splits == [split_of(s, 0.25, 0) for s in shas]
    assert splits != [split_of(s, 0.25, 1) for s in shas]
    assert all(split_of(s, 0.0, 0) == "train" for s in shas)


class _FakeDataset:
    """What ClipBatchSampler needs of a ParkingDataset: episode lengths and their index ranges."""

    def __init__(self, lengths):
        self.lengths = list(lengths)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)])

    num_episodes = property(lambda self: len(self.lengths))

    def episode_length(self, e):
        return self.lengths[e]

    def clip_indices(self, e, stride=1, offset=0):
        return np.arange(self.starts[e] + offset, self.starts[e + 1], stride)

    def where(self, i):
        e = int(np.searchsorted(self.starts, int(i), side="right") - 1)
        return e, int(i - self.starts[e])


def _clips(sampler, batch):
    B, L = sampler.streams, sampler.clip_len
    assert len(batch) == B * L
    return [batch[s * L:(s + 1) * L] for s in range(B)]


@pytest.mark.parametrize("stride", [1, 3])
def test_sampler_walks_whole_episodes_in_parallel_streams(stride):
    ds = _FakeDataset([7, 3, 10, 1, 5, 8])
    sampler = ClipBatchSampler(ds, streams=2, clip_len=3, frame_stride=stride, seed=1, drop_last=False)
    batches = list(sampler)
    assert len(batches) == len(sampler)
    fed: dict[int, list[int]] = {}
    stream_of: dict[int, int] = {}
    for batch in batches:
        for s, clip in enumerate(_clips(sampler, batch)):
            real = [i for i in clip if i >= 0]
            pad = clip[len(real):]
            assert all(i >= 0 for i in clip[:len(real)])                   # padding only at the end
            assert all(i < 0 and not isinstance(i, FirstIndex) for i in pad)
            if not real:
                continue
            episodes = {ds.where(i)[0] for i in real}
            assert len(episodes) == 1                                      # a clip never mixes episodes
            e = episodes.pop()
            if pad:
                assert set(pad) == {-(real[-1] + 1)}                       # copies of the last fed frame
            assert stream_of.setdefault(e, s) == s                         # an episode stays in its stream
            assert not any(isinstance(i, FirstIndex) for i in real[1:])
            if isinstance(real[0], FirstIndex):                            # first: only at an episode's start
                assert e not in fed
            else:
                assert e in fed
            fed.setdefault(e, []).extend(real)
    assert sorted(fed) == list(range(ds.num_episodes))                     # drop_last=False: all fed
    for e, idx in fed.items():
        frames = [ds.where(i)[1] for i in idx]
        assert frames[0] < stride and np.all(np.diff(frames) == stride)   # every S-th, in order
        assert frames[-1] + stride >= ds.lengths[e]                        # to the episode's end


def test_sampler_offsets_are_random_per_episode_and_epoch():
    ds = _FakeDataset([30] * 12)
    sampler = ClipBatchSampler(ds, streams=3, clip_len=4, frame_stride=3, seed=2, drop_last=False)

    def starts():
        return {ds.where(i)[0]: ds.where(i)[1] for b in sampler for i in b if isinstance(i, FirstIndex)}
    first = starts()
    assert sorted(first) == list(range(12)) and set(first.values()) == {0, 1, 2}
    sampler.set_epoch(1)
    assert starts() != first
    fixed = ClipBatchSampler(ds, streams=3, clip_len=4, frame_stride=3, drop_last=False, random_offset=False)
    assert set({ds.where(i)[1] for b in fixed for i in b if isinstance(i, FirstIndex)}) == {0}


def test_sampler_epochs_are_seeded_and_drop_last_ends_when_a_stream_runs_dry():
    ds = _FakeDataset([4, 6, 5, 12, 3, 9, 7])
    a = ClipBatchSampler(ds, streams=3, clip_len=2, seed=5)
    b = ClipBatchSampler(ds, streams=3, clip_len=2, seed=5)
    assert list(a) == list(b)
    first = list(a)
    a.set_epoch(1)
    assert list(a) != first
    a.set_epoch(0)
    assert list(a) == first
    # drop_last: the epoch ends at the first batch in which a stream needs an episode and none is left
    full = list(ClipBatchSampler(ds, streams=3, clip_len=2, seed=5, drop_last=False))
    assert len(first) < len(full) and full[:len(first)] == first
    unshuffled = list(ClipBatchSampler(ds, streams=1, clip_len=4, shuffle=False))
    assert unshuffled[:3] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, -10, -10]]     # episodes of 4 and 6
    assert [isinstance(b[0], FirstIndex) for b in unshuffled[:4]] == [True, True, False, True]


def test_sampler_episode_subset_and_ranks():
    ds = _FakeDataset([5, 8, 3, 9, 6, 4, 7])
    sub = ClipBatchSampler(ds, streams=1, clip_len=3, shuffle=False, drop_last=False, episodes=[2, 0])
    assert [ds.where(i)[0] for b in sub for i in b if i >= 0] == [2] * 3 + [0] * 5
    for drop_last in (True, False):
        ranks = [ClipBatchSampler(ds, streams=2, clip_len=2, seed=4, drop_last=drop_last, rank=r, world_size=2)
                 for r in range(2)]
        plans = [list(r) for r in ranks]
        assert len(plans[0]) == len(plans[1]) == len(ranks[0])             # DDP: the same number of steps
        eps = [{ds.where(i)[0] for b in p for i in b if i >= 0} for p in plans]
        assert not eps[0] & eps[1]                                         # disjoint episodes
        if not drop_last:
            assert eps[0] | eps[1] == set(range(7))


def test_sampler_arguments_are_checked():
    from parkpilot.errors import ConfigError
    with pytest.raises(ConfigError, match="episodes"):
        ClipBatchSampler(_FakeDataset([5]), streams=1, clip_len=2, episodes=[3])
    with pytest.raises(ConfigError, match="rank"):
        ClipBatchSampler(_FakeDataset([5]), streams=1, clip_len=2, rank=2, world_size=2)
    with pytest.raises(ConfigError, match="clip_len"):
        ClipBatchSampler(_FakeDataset([5]), streams=1, clip_len=0)


def test_first_index_is_an_int_that_survives_pickling():
    import pickle
    i = FirstIndex(7)
    assert i == 7 and hash(i) == hash(7) and int(i) + 1 == 8
    j = pickle.loads(pickle.dumps(i))
    assert isinstance(j, FirstIndex) and j == 7


def test_example_answers_cover_every_value():
    answers = describe.example_answers()
    assert len(answers) == len(describe.TARGETS)
    parsed = [describe.parse_answer(a) for a in answers]
    for f in describe.FIELDS:
        assert {p[f] for p in parsed} == set(describe.VOCAB[f])


def test_dataset_config_is_checked():
    from parkpilot.errors import ConfigError
    with pytest.raises(ConfigError, match="label_source"):
        DatasetConfig(label_source="gt")
    with pytest.raises(ConfigError, match="val_fraction"):
        DatasetConfig(val_fraction=1.5)
    with pytest.raises(ConfigError, match="image_size"):
        DatasetConfig(image_size=(0, 10))
