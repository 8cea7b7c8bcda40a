"""learning.data on real recordings made by the collection runner (two short expert episodes, cut off
by a short time-out so they stay cheap): the contract's sample format, inputs that never come from
ground truth, past/target against the recorded poses, the index cache, the split, the clip loader,
label noise and one-line errors for recordings that give no samples."""
import math
import os
import shutil

import cv2
import numpy as np
import pytest
import torch

from parkpilot.errors import DatasetError, RecordingError
from parkpilot.learning.data import describe
from parkpilot.learning.data.dataset import (ClipBatchSampler, DatasetConfig, FirstIndex, ParkingDataset,
                                             as_clips, collate, split_of)
from parkpilot.learning.data.index import CACHE_DIRNAME, IndexSettings, index_recordings
from parkpilot.recording import EpisodeReader
from tests.conftest import ROOT

INPUTS = ("images", "intrinsics", "cam2ego", "ego", "past", "ego_pose", "goal")
CONTRACT = {"images": (torch.uint8, None), "intrinsics": (torch.float32, (4, 3, 3)),
            "cam2ego": (torch.float32, (4, 4, 4)), "ego": (torch.float32, (9,)),
            "past": (torch.float32, (10, 2)), "ego_pose": (torch.float32, (3,)), "goal": (torch.float32, (5,)),
            "target": (torch.float32, (30, 2)), "desc": (torch.int64, (len(describe.FIELDS),)),
            "episode": (torch.int64, ()), "frame": (torch.int64, ()), "first": (torch.bool, ()),
            "valid": (torch.float32, ()), "range_long": (torch.bool, ()), "near_parked": (torch.bool, ()),
            "t": (torch.float64, ())}


@pytest.fixture(scope="session")
def recordings(learning_recordings):
    return learning_recordings


@pytest.fixture(scope="session")
def dataset(recordings):
    return ParkingDataset([recordings[0].parent], DatasetConfig(), split="all", workers=1, progress=False)


def strip_ground_truth(src, dst):
    """Copy a recording without its /ground_truth/* messages."""
    from tests.conftest import copy_recording_without
    copy_recording_without(src, dst, lambda topic: topic.startswith("/ground_truth/"))
    return dst


# --- samples -----------------------------------------------------------------------------------------

def test_samples_follow_the_contract(dataset):
    assert len(dataset) > 100 and dataset.num_episodes == 2
    s = dataset[5]
    assert set(s) == set(CONTRACT) | {"answer"}
    for key, (dtype, shape) in CONTRACT.items():
        assert s[key].dtype == dtype, key
        if shape is not None:
            assert tuple(s[key].shape) == shape, key
    assert tuple(s["images"].shape) == (4, 3, 120, 160)
    assert s["valid"] == 1.0 and isinstance(s["answer"], str)
    assert describe.parse_answer(s["answer"]) == dataset.fields(5)
    assert dataset[0]["first"] and not dataset[1]["first"] and dataset[0]["frame"] == 0
    pad = dataset[-(5 + 1)]
    assert pad["valid"] == 0.0 and torch.equal(pad["images"], s["images"]) and pad["frame"] == s["frame"]
    info = dataset.episodes()
    assert [i["frames"] for i in info] == [dataset.episode_length(e) for e in range(2)]
    for key in ("path", "sha256", "range", "target_slot", "vehicle", "cameras", "duration_s", "driver",
                "outcome", "labels_from"):
        assert key in info[0], key
    assert info[0]["driver"] == "expert" and info[0]["labels_from"] == "ground_truth"
    # images are RGB: the decoded JPEG (BGR) reversed
    ep = dataset._episodes[0]
    off, n = ep.a["jpeg_offset"][5, 0], ep.a["jpeg_length"][5, 0]
    bgr = cv2.imdecode(np.asarray(ep.blob()[off:off + n]), cv2.IMREAD_COLOR)
    assert np.array_equal(s["images"][0].permute(1, 2, 0).numpy(), bgr[:, :, ::-1])


def test_without_images_the_samples_are_the_same_less_the_images(dataset, recordings, monkeypatch):
    """For a model with use_cameras = false: no JPEG is decoded, every other field is unchanged."""
    blind = ParkingDataset([recordings[0].parent], DatasetConfig(), split="all", workers=1, progress=False,
                           images=False)
    picks = (0, 7, len(dataset) - 1)
    seen = [dataset[i] for i in picks]
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: pytest.fail("decoded a JPEG without images"))
    for i, s in zip(picks, seen):
        b = blind[i]
        assert set(s) - set(b) == {"images"}
        for key in b:
            assert (b[key] == s[key]) if key == "answer" else torch.equal(b[key], s[key]), key


def test_calibrations_and_goal_come_from_the_metadata(dataset, recordings):
    from parkpilot.camera_geometry import camera_to_ego
    from parkpilot.types import CameraCalibration
    meta = EpisodeReader(recordings[0]).metadata
    s = dataset[3]
    cals = [CameraCalibration.from_dict(c) for c in meta.cameras]
    assert [c.name for c in cals] == ["front", "rear", "left", "right"]
    np.testing.assert_allclose(s["cam2ego"].numpy(), np.stack([camera_to_ego(c) for c in cals]), atol=1e-6)
    np.testing.assert_allclose(s["intrinsics"].numpy(), np.stack([c.K for c in cals]), atol=1e-5)
    t = meta.target_slot
    np.testing.assert_allclose(s["goal"].numpy(), [t["x"], t["y"], t["yaw"], t["width"], t["length"]], atol=1e-5)
    assert dataset.fields(3)["target"] == f"{t['row']}{t['index']:02d}"


def test_resized_images_scale_the_intrinsics(recordings):
    ds = ParkingDataset([recordings[0]], DatasetConfig(image_size=(60, 80)), split="all", workers=1,
                        progress=False)
    s = ds[0]
    assert tuple(s["images"].shape) == (4, 3, 60, 80)
    k = s["intrinsics"][0]
    assert k[0, 0] == pytest.approx(56.0166 / 2, rel=1e-4) and k[0, 2] == pytest.approx(39.5, abs=1e-4)


def test_past_and_target_against_the_recorded_poses(dataset, recordings):
    """Hand-computed from the recording itself: EKF states and ground truth read back message by message."""
    r = EpisodeReader(recordings[0])
    ekf = {round(m.t, 3): m.value for m in r.messages("/estimation/ego_state")}
    truth = {round(m.t, 3): m.value for m in r.messages("/ground_truth/vehicle")}

    def ego_frame(px, py, pose):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = px - pose[0], py - pose[1]
        return c * dx + s * dy, -s * dx + c * dy

    gt_ds = ParkingDataset([recordings[0]], DatasetConfig(label_source="ground_truth"), split="all",
                           workers=1, progress=False)
    i = 40
    s = dataset[i]
    t = float(s["t"])
    now = ekf[round(t, 3)]
    np.testing.assert_allclose(s["ego_pose"].numpy(), [now.x, now.y, now.yaw], atol=1e-5)
    for k in (1, 3, 10):
        then = ekf[round(t - 0.2 * k, 3)]         # 50 Hz ticks: t - 0.2 k is a tick
        np.testing.assert_allclose(s["past"][k - 1].numpy(), ego_frame(then.x, then.y, (now.x, now.y, now.yaw)),
                                   atol=1e-4)
    g = gt_ds[i]
    assert float(g["t"]) == t
    gnow = truth[round(t, 3)]
    for k in (1, 5, 30):
        fut = truth.get(round(t + 0.2 * k, 3)) or truth[max(truth)]       # past the end: the last pose
        np.testing.assert_allclose(g["target"][k - 1].numpy(),
                                   ego_frame(fut.x, fut.y, (gnow.x, gnow.y, gnow.yaw)), atol=1e-4)
    # the first frame has no history: every past point is the first EKF pose seen from now
    s0 = dataset[0]
    first = ekf[min(ekf)]
    t0 = float(s0["t"])
    pose0 = ekf[round(t0, 3)]
    expected = ego_frame(first.x, first.y, (pose0.x, pose0.y, pose0.yaw))
    if t0 - 0.2 * 10 < min(ekf):
        np.testing.assert_allclose(s0["past"][-1].numpy(), expected, atol=1e-4)


def test_inputs_never_come_from_ground_truth(dataset, recordings, tmp_path):
    stripped_dir = tmp_path / "no_truth"
    stripped_dir.mkdir()
    for f in recordings:
        strip_ground_truth(f, stripped_dir / f.name)
    assert "/ground_truth/vehicle" not in EpisodeReader(stripped_dir / recordings[0].name).topics()
    blind = ParkingDataset([stripped_dir], DatasetConfig(), split="all", workers=1, progress=False)
    assert len(blind) == len(dataset)
    for i in range(0, len(dataset), 7):
        a, b = dataset[i], blind[i]
        for key in INPUTS + ("target", "t", "frame", "first"):     # ekf_smoothed targets need no truth
            assert torch.equal(a[key], b[key]), (i, key)
    assert all(not e["has_ground_truth"] and e["labels_from"] == "estimate" for e in blind.episodes())
    assert math.isnan(blind.label_noise_l2())
    with pytest.raises(DatasetError, match=recordings[0].name) as err:
        ParkingDataset([stripped_dir], DatasetConfig(label_source="ground_truth"), split="all", workers=1,
                       progress=False)
    assert "ground_truth" in str(err.value) and "\n" not in str(err.value)


def test_label_noise_is_reported(dataset):
    noise = dataset.label_noise()
    assert noise["frames"] == len(dataset)
    assert 0.0 < noise["ekf_smoothed_l2"] < 0.3
    assert noise["ekf_smoothed_l2"] == dataset.label_noise_l2()
    assert len(noise["per_step_l2"]) == 30 and noise["per_step_l2"][0] <= noise["per_step_l2"][-1]
    assert math.isfinite(noise["ekf_raw_l2"])


def test_description_labels(dataset):
    counts = {f: set() for f in describe.FIELDS}
    for i in range(len(dataset)):
        fields = dataset.fields(i)
        for f, v in fields.items():
            counts[f].add(v)
    assert counts["location"] <= {"lot", "entrance", "road"} and None not in counts["location"]
    assert counts["manoeuvre"] <= set(describe.MANOEUVRES) and len(counts["manoeuvre"]) >= 2
    assert len(counts["target"]) == 2                       # one target per episode
    near = np.concatenate([ep.a["near_parked"] for ep in dataset._episodes])
    assert near.dtype == bool


# --- cache and split -----------------------------------------------------------------------------------

def test_cache_is_reused_and_invalidated(recordings, tmp_path):
    d = tmp_path / "recs"
    d.mkdir()
    copies = [shutil.copy2(f, d / f.name) for f in recordings]
    entries, stats = index_recordings([d], workers=2, progress=False)        # parallel (spawned) workers
    assert (stats.indexed, stats.cached) == (2, 0) and stats.index_s_per_file > 0
    cache = d / CACHE_DIRNAME
    assert sorted(p.suffix for p in cache.iterdir()) == [".bin", ".bin", ".json", ".json", ".npz", ".npz"]
    _, stats = index_recordings([d], progress=False)
    assert (stats.indexed, stats.cached) == (0, 2)
    os.utime(copies[0], ns=(1_000_000_000, 1_000_000_000))                     # touched, not changed
    _, stats = index_recordings([d], progress=False)
    assert (stats.indexed, stats.cached) == (0, 2)
    _, stats = index_recordings([d], progress=False, rehash=True)
    assert (stats.indexed, stats.cached) == (0, 2)
    # same size and mtime, other bytes: only rehash=True notices (size + mtime_ns are trusted otherwise)
    st = copies[1].stat()
    with open(copies[1], "r+b") as f:
        f.seek(100)
        byte = f.read(1)
        f.seek(100)
        f.write(bytes([byte[0] ^ 1]))
    os.utime(copies[1], ns=(st.st_atime_ns, st.st_mtime_ns))
    _, stats = index_recordings([d], progress=False)
    assert stats.cached == 2
    with pytest.raises(RecordingError, match=copies[1].name):                 # re-indexed: the flip is found
        index_recordings([d], progress=False, rehash=True)
    shutil.copy2(recordings[1], copies[1])
    before = ParkingDataset([d], split="all", workers=1, progress=False)
    n_before = before.episode_length(0)
    strip_ground_truth(recordings[0], tmp_path / "changed.mcap")               # same name, new content
    os.replace(tmp_path / "changed.mcap", copies[0])
    after = ParkingDataset([d], split="all", workers=1, progress=False)
    assert (after.index_stats.indexed, after.index_stats.cached) == (1, 1)
    assert not after.episodes()[0]["has_ground_truth"] and after.episode_length(0) == n_before
    _, stats = index_recordings([d], settings=IndexSettings(smooth_cutoff_hz=0.5), workers=1, progress=False)
    assert stats.indexed == 2                                                    # other settings: re-index
    assert len(list(cache.glob("*.npz"))) == 2                                   # stale entries removed


def test_one_cache_folder_can_serve_several_folders(recordings, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    shutil.copy2(recordings[0], a / "ep.mcap")
    strip_ground_truth(recordings[0], b / "ep.mcap")                          # same name, other content
    shared = tmp_path / "cache"
    entries, stats = index_recordings([a, b], cache_dir=shared, workers=1, progress=False)
    assert stats.indexed == 2
    assert entries[0].info["has_ground_truth"] and not entries[1].info["has_ground_truth"]
    _, stats = index_recordings([a, b], cache_dir=shared, progress=False)
    assert stats.cached == 2
    assert not (a / CACHE_DIRNAME).exists() and not (b / CACHE_DIRNAME).exists()


def test_split_is_by_episode_and_stable(recordings, tmp_path):
    d = tmp_path / "recs"
    d.mkdir()
    for f in recordings:
        shutil.copy2(f, d / f.name)
    cfg = DatasetConfig(val_fraction=0.5, split_seed=3)
    train = ParkingDataset([d], cfg, split="train", workers=1, progress=False)
    val = ParkingDataset([d], cfg, split="val", workers=1, progress=False)
    whole = ParkingDataset([d], cfg, split="all", workers=1, progress=False)
    assert len(train) + len(val) == len(whole)
    shas = {e["sha256"]: split_of(e["sha256"], 0.5, 3) for e in whole.episodes()}
    assert {e["sha256"] for e in train.episodes()} == {s for s, v in shas.items() if v == "train"}
    # more files: nobody moves
    strip_ground_truth(recordings[0], d / "extra.mcap")
    more_train = ParkingDataset([d], cfg, split="train", workers=1, progress=False)
    assert {e["sha256"] for e in train.episodes()} <= {e["sha256"] for e in more_train.episodes()}
    # a copy of a file is the same episode: skipped, counted once
    shutil.copy2(recordings[1], d / "copy.mcap")
    dup = ParkingDataset([d], cfg, split="all", workers=1, progress=False)
    assert dup.num_episodes == 3 and len(dup.duplicates) == 1


# --- batches -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("workers", [0, 1])
def test_clip_batches_through_a_dataloader(recordings, workers):
    torch.set_num_threads(1)
    ds = ParkingDataset([recordings[0].parent], DatasetConfig(), split="all", workers=1, progress=False)
    B, L = 2, 8
    sampler = ClipBatchSampler(ds, streams=B, clip_len=L, frame_stride=2, seed=0, drop_last=False)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, collate_fn=collate, num_workers=workers)
    batches = list(loader)
    assert len(batches) == len(sampler)
    seen_first = 0
    for batch in batches:
        assert batch["images"].shape == (B * L, 4, 3, 120, 160) and len(batch["answer"]) == B * L
        clips = as_clips(batch, B)
        assert clips["target"].shape == (B, L, 30, 2) and len(clips["answer"][0]) == L
        for s in range(B):
            valid = clips["valid"][s]
            n = int(valid.sum())
            assert torch.all(valid[:n] == 1) and torch.all(valid[n:] == 0)      # padding at the end only
            assert len(set(clips["episode"][s].tolist())) == 1                  # one episode per clip
            frames = clips["frame"][s][:n]
            assert torch.all(frames[1:] - frames[:-1] == 2)                      # every 2nd frame
            assert not clips["first"][s][1:n].any()
            if clips["first"][s][0]:
                assert frames[0] < 2                                             # offset 0 or 1
                seen_first += 1
    assert seen_first == ds.num_episodes                                         # one reset per episode
    # the sampler's FirstIndex mark reaches the sample, through a worker process too
    marked = torch.utils.data.DataLoader(ds, batch_sampler=[[FirstIndex(3), 4, -(4 + 1)]], collate_fn=collate,
                                         num_workers=workers)
    (batch,) = list(marked)
    assert batch["first"].tolist() == [True, False, False] and batch["valid"].tolist() == [1.0, 1.0, 0.0]
    assert batch["frame"].tolist() == [3, 4, 4]


# --- bad input -------------------------------------------------------------------------------------

def _synthetic(path, ticks=30, **changes):
    from parkpilot.recording import EpisodeWriter
    from parkpilot.recording.synthetic import synthetic_metadata, synthetic_tick
    meta_changes = changes.pop("meta", {})
    writer = EpisodeWriter(path, synthetic_metadata(**meta_changes))
    for i in range(ticks):
        kw = synthetic_tick(i, images=False, **{k: v for k, v in changes.items() if k == "cameras"})
        if changes.get("no_ekf"):
            kw["ego"] = None
        writer.write_tick(**kw)
    return writer.finish({"outcome": "success"})


@pytest.mark.parametrize("case, message", [
    ("no_ekf", "no EKF estimate"),
    ("no_camera_frames", "no camera frames"),
    ("no_calibration", "no camera calibrations"),
    ("garbage", "not an MCAP"),
])
def test_recordings_without_samples_are_one_line_errors(tmp_path, case, message):
    path = tmp_path / f"{case}.mcap"
    if case == "no_ekf":
        _synthetic(path, no_ekf=True)
    elif case == "no_camera_frames":
        _synthetic(path, cameras=())
    elif case == "no_calibration":
        _synthetic(path, meta={"cameras": []})
    else:
        path.write_bytes(b"this is not a recording" * 10)
    with pytest.raises((DatasetError, RecordingError), match=message) as err:
        ParkingDataset([path], split="all", workers=1, progress=False)
    assert path.name in str(err.value) and "\n" not in str(err.value)


def test_a_synthetic_recording_without_a_scene_still_gives_samples(tmp_path):
    path = _synthetic(tmp_path / "synthetic.mcap", ticks=60)
    ds = ParkingDataset([path], split="all", workers=1, progress=False)
    assert len(ds) >= 4
    fields = ds.fields(0)
    assert fields["location"] is None and fields["target"] == "A03"          # its scene text is no scene
    assert ds.episodes()[0]["label_notes"]


# --- route guidance (navigation.py) ------------------------------------------------------------------

def test_route_guidance_is_the_guide_over_the_ekf_poses(dataset, recordings, tmp_path):
    from parkpilot.navigation import GuideConfig, RouteGuide, guide_track
    from parkpilot.scene import parse_scene
    cfg = DatasetConfig(route_points=5, route_spacing_m=2.0)
    ds = ParkingDataset([recordings[0].parent], cfg, split="all", workers=1, progress=False, images=False)
    s = ds[4]
    assert s["route"].shape == (5, 2) and s["route"].dtype == torch.float32 and s["route_info"].shape == (2,)
    assert "route" not in dataset[4]                                   # none without route_points
    for e, info in enumerate(ds.episodes()):
        meta = EpisodeReader(info["path"]).metadata
        scene = parse_scene(meta.scene_text)
        idx = ds.clip_indices(e)
        poses = np.stack([ds[int(i)]["ego_pose"].numpy() for i in idx]).astype(float)
        guide = RouteGuide.for_slot(scene, scene.slots[info["target_slot"]["id"]], None, GuideConfig(5, 2.0))
        pts, gi = guide_track(guide, poses)
        got = np.stack([ds[int(i)]["route"].numpy() for i in idx])
        np.testing.assert_allclose(got, pts, atol=1e-3)
        assert np.all(gi[:, 1] == 1.0) and np.all(np.diff(gi[:, 0]) <= 0.5)  # a route all along, followed
    # the route is an input: it never comes from ground truth
    stripped = tmp_path / "no_truth"
    stripped.mkdir()
    for f in recordings:
        strip_ground_truth(f, stripped / f.name)
    blind = ParkingDataset([stripped], cfg, split="all", workers=1, progress=False, images=False)
    for i in range(0, len(ds), 11):
        assert torch.equal(ds[i]["route"], blind[i]["route"]) and torch.equal(ds[i]["route_info"],
                                                                              blind[i]["route_info"])


def test_route_guidance_without_a_scene_is_a_one_line_error(tmp_path):
    path = _synthetic(tmp_path / "synthetic.mcap", ticks=60)
    with pytest.raises(DatasetError, match="scene") as err:
        ParkingDataset([path], DatasetConfig(route_points=4), split="all", workers=1, progress=False)
    assert path.name in str(err.value) and "\n" not in str(err.value)


def test_route_points_of_a_bad_value_are_refused_naming_the_field():
    from parkpilot.errors import ConfigError
    with pytest.raises(ConfigError, match="route_points"):
        DatasetConfig(route_points=-1)
    with pytest.raises(ConfigError, match="route_spacing_m"):
        DatasetConfig(route_spacing_m=0.0)
