"""The training dataset: one sample per camera frame (10 Hz), in the shared contract's format
(/work/notes/learning_contract.md), plus the clip sampler that feeds a memory model whole episodes.

    ds = ParkingDataset(["recordings/expert"], DatasetConfig(), split="train")
    sampler = ClipBatchSampler(ds, streams=8, clip_len=4, frame_stride=2, seed=0)
    loader = DataLoader(ds, batch_sampler=sampler, collate_fn=collate, num_workers=2)
    for epoch in ...:
        sampler.set_epoch(epoch)
        for batch in loader:              # B*L samples, stream-major: batch[k].view(B, L, ...)
            ...

Inputs (images, intrinsics, cam2ego, ego, past, ego_pose, goal, route) come only from the EKF estimate
(/estimation/ego_state), the camera streams and the metadata; /ground_truth/* feeds labels only
(`target` with label_source="ground_truth", desc/answer, near_parked), never an input.

Label source. `ekf_smoothed` (default, as the issue asks): the EKF track smoothed offline (index.py),
the only label a real-car recording can have, so simulator and real data train alike.
`ground_truth`: the simulator's true track; every file must have it (DatasetError otherwise). Each
source's future is expressed in its own current frame (smoothed pose / true pose at t), i.e. the
trajectory as that source sees it; `label_noise()` measures how far the two are apart.
`expert_plan`: the scripted expert's plan from the frame's estimate, as recorded at that tick
(/planning/expert_plan, schema 1.4; drivers/plan_label.py: the path ahead timed by its speed profile,
the car's offset from it closing), resampled in time to the same points, in the frame of the frame's EKF
estimate (the one the expert planned from). It is the label for perturbed demonstrations
(collect --perturb): at a perturbed state it says where the expert would take the car, where the driven
future says where the noise took it. Frames without a plan get valid = 0.0 (no loss, no metric; the
model still sees them in order): before the expert's first plan the car stands while the expert waits
for the EKF to settle, and that driven future ("stand, then go") teaches a policy that replans every
0.1 s from a standing car to wait forever (the policy is engaged only once the estimate is good, so it
never needs that wait); in a DAgger rollout (drivers/dagger.py) the driven future is the policy's own,
and after the first plan a missing one is a state the expert could not plan from. Their `target` is
the `ekf_smoothed` future, for the record only. A recording without any plan (older than 1.4, or not
the expert's) is a DatasetError.

Perturbed frames (DatasetConfig.perturbed): "keep" (default) uses them like any other; "skip" keeps
them in the episode (a memory model still sees every frame in order) but with valid = 0.0, so they
count in no loss or metric. Which frames "skip" drops depends on the label: with `expert_plan` the
frames whose own tick was perturbed (their label is still the expert's plan, so "keep" is the sensible
choice there: those states are what perturbing is for); with a driven label (`ekf_smoothed`,
`ground_truth`) every frame whose future window holds a perturbed tick, since that label would teach
the noise.

Split: by episode, from sha256(file sha256 + split_seed) alone, so an episode keeps its split when
files are added or removed (a copy of a file lands in the same split as the original).

Indices from ClipBatchSampler: a negative index is padding, dataset[-(i+1)] = sample i with
valid = 0.0; FirstIndex(i) marks the first frame a stream feeds of an episode (with a frame stride S
and offset o in [0, S) that is frame o), and its sample has first = True. A plain index i has
first = (frame == 0), as the contract says.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np
import torch

from parkpilot.camera_geometry import camera_to_ego
from parkpilot.errors import ConfigError, DatasetError, RecordingError
from parkpilot.learning.data import describe
from parkpilot.learning.data.features import (ego_vector, future_points, goal_vector, image_chw, intrinsics,
                                              past_points, resample_plan)
from parkpilot.learning.data.index import (EGO_COLUMNS, GEARS, EpisodeIndex, IndexSettings, IndexStats,
                                           index_recordings)
from parkpilot.navigation import GuideConfig, RouteGuide, guide_track
from parkpilot.types import CameraCalibration, EgoState, Gear, VehicleParams

LABEL_SOURCES = ("ekf_smoothed", "ground_truth", "expert_plan")
PERTURBED = ("keep", "skip")
SPLITS = ("train", "val", "all")
_COL = {name: k for k, name in enumerate(EGO_COLUMNS)}


@dataclass(frozen=True)
class DatasetConfig:
    future_step_s: float = 0.2
    future_count: int = 30
    past_step_s: float = 0.2
    past_count: int = 10
    label_source: str = "ekf_smoothed"          # "ekf_smoothed" | "ground_truth" | "expert_plan" (docstring)
    perturbed: str = "keep"                     # "keep" | "skip" perturbed frames (module docstring)
    val_fraction: float = 0.25
    split_seed: int = 0
    image_size: tuple[int, int] | None = None   # (H, W) to resize to (intrinsics scaled); None: as recorded
    # route guidance (navigation.py): 0 = none; else each sample carries the next `route_points` points of
    # the route to the slot, `route_spacing_m` apart ("route", world frame) and [length left, ok]
    # ("route_info"), from the guide run over the episode's EKF poses
    route_points: int = 0
    route_spacing_m: float = 3.0

    def __post_init__(self):
        for name in ("future_step_s", "past_step_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)}", field=name)
        if self.route_points < 0:
            raise ConfigError(f"must be >= 0, got {self.route_points}", field="route_points")
        if not self.route_spacing_m > 0:
            raise ConfigError(f"must be > 0, got {self.route_spacing_m}", field="route_spacing_m")
        for name in ("future_count", "past_count"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        if self.label_source not in LABEL_SOURCES:
            raise ConfigError(f"expected one of {', '.join(LABEL_SOURCES)}, got {self.label_source!r}",
                              field="label_source")
        if self.perturbed not in PERTURBED:
            raise ConfigError(f"expected one of {', '.join(PERTURBED)}, got {self.perturbed!r}", field="perturbed")
        if not 0.0 <= self.val_fraction <= 1.0:
            raise ConfigError(f"must be in [0, 1], got {self.val_fraction}", field="val_fraction")
        if self.image_size is not None:
            if len(self.image_size) != 2 or min(self.image_size) < 1:
                raise ConfigError(f"expected (H, W) with H, W >= 1, got {self.image_size}", field="image_size")
            object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))   # TOML gives a list


def split_of(sha256: str, val_fraction: float, seed: int) -> str:
    """'train' or 'val' for an episode, from its file's sha256 and the seed alone."""
    u = int.from_bytes(hashlib.sha256(f"{seed}:{sha256}".encode()).digest()[:8], "big") / 2.0 ** 64
    return "val" if u < val_fraction else "train"


class _Episode:
    """One episode's arrays plus the constants of its samples (calibrations, goal, vehicle)."""

    def __init__(self, entry: EpisodeIndex, image_size: tuple[int, int] | None):
        self.info = entry.info
        self.a = entry.arrays
        self.blob_path = entry.blob_path
        self.vehicle = VehicleParams(**entry.info["vehicle"])
        cals = [CameraCalibration.from_dict(c) for c in entry.info["cameras"]]
        self.cam2ego = np.stack([camera_to_ego(c) for c in cals]).astype(np.float32)
        self.intrinsics = np.stack([intrinsics(c, image_size) for c in cals])
        self.image_size = image_size
        self.goal = goal_vector(entry.info["target_slot"])
        self.range_long = entry.info.get("range") == "long"
        self.target_label = entry.info.get("target_label")
        self._blob: np.memmap | None = None
        self._blob_pid = -1
        self.route: np.ndarray | None = None          # (F, K, 2), (F, 2): DatasetConfig.route_points > 0
        self.route_info: np.ndarray | None = None

    def blob(self) -> np.memmap:
        # opened lazily in each process (DataLoader workers), never pickled
        if self._blob is None or self._blob_pid != os.getpid():
            self._blob = np.memmap(self.blob_path, dtype=np.uint8, mode="r")
            self._blob_pid = os.getpid()
        return self._blob

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_blob"] = None
        return state

    def images(self, f: int) -> np.ndarray:
        """(N, 3, H, W) uint8 RGB of frame f."""
        blob = self.blob()
        out = []
        for off, length in zip(self.a["jpeg_offset"][f], self.a["jpeg_length"][f]):
            img = cv2.imdecode(np.asarray(blob[off:off + length]), cv2.IMREAD_COLOR)
            if img is None:
                raise DatasetError(f"frame {f}: a cached JPEG does not decode; delete the cache folder",
                                   source=str(self.blob_path))
            out.append(image_chw(img, self.image_size))
        return np.stack(out)

    def ego_state(self, f: int) -> EgoState:
        r = self.a["frame_ego"][f]
        c = _COL
        return EgoState(t=float(self.a["frame_t"][f]), x=r[c["x"]], y=r[c["y"]], yaw=r[c["yaw"]], v=r[c["v"]],
                        yaw_rate=r[c["yaw_rate"]], accel=r[c["accel"]],
                        steering_wheel_angle=r[c["steering_wheel_angle"]], wheel_angle=r[c["wheel_angle"]],
                        throttle=r[c["throttle"]], brake=r[c["brake"]], gear=Gear(GEARS[int(r[c["gear"]])]))

    def label_track(self, source: str) -> tuple[np.ndarray, np.ndarray]:
        if source == "ground_truth":
            return self.a["gt_t"], self.a["gt_pose"]
        return self.a["track_t"], self.a["track_smooth"]

    def unlabelled(self) -> np.ndarray:
        """(F,) frames without an expert plan: with `expert_plan` they get no loss (module docstring)."""
        return ~np.asarray(self.a["plan_ok"], bool)

    def skipped(self, source: str, step: float, count: int) -> np.ndarray:
        """(F,) frames DatasetConfig.perturbed = "skip" drops (module docstring)."""
        if source == "expert_plan":
            return np.asarray(self.a["frame_perturbed"], bool)
        pt = self.a["perturbed_t"]
        t = self.a["frame_t"]
        # any perturbed tick in [t, t + horizon]: the driven future holds the noise
        return np.searchsorted(pt, t + step * count, side="right") > np.searchsorted(pt, t, side="left")

    def plan_future(self, f: int, step: float, count: int) -> np.ndarray:
        """The recorded plan resampled to t + k*step, k = 1..count (the plan starts at the car: 0 at t;
        past its end the last point repeats)."""
        return resample_plan(self.a["plan_points"][f], float(self.info["plan_step_s"]), step, count)

    def future(self, f: int, source: str, step: float, count: int) -> np.ndarray:
        if source == "expert_plan" and bool(self.a["plan_ok"][f]):
            return self.plan_future(f, step, count)
        if source == "expert_plan":
            source = "ekf_smoothed"      # no plan: valid = 0.0, this target is not trained on (docstring)
        t_now = float(self.a["frame_t"][f])
        times, poses = self.label_track(source)
        pose_now = _pose_at(times, poses, t_now)
        return future_points(times, poses, t_now, pose_now, step, count)


def _add_routes(episodes: list["_Episode"], config: GuideConfig) -> None:
    """Each episode's route guidance (navigation.py) over its frames' EKF poses, as the policy's planner
    computes it while driving. The map is the scene stored in the recording (parsed once per scene)."""
    from parkpilot.recording.reader import EpisodeReader
    scenes: dict[str, object] = {}
    for ep in episodes:
        src = ep.info["source"]["path"]
        sha = ep.info.get("scene_sha256") or src
        if sha not in scenes:
            try:
                with EpisodeReader(src) as reader:
                    scenes[sha] = reader.metadata.scene(src)
            except RecordingError as exc:
                raise DatasetError(f"route guidance needs the recording's scene: {exc.message}", source=src,
                                   field="route_points") from None
            except OSError as exc:
                raise DatasetError(f"route guidance needs the recording's scene: {exc}", source=src) from None
        scene = scenes[sha]
        slot_id = int(ep.info["target_slot"]["id"])
        if not 0 <= slot_id < len(scene.slots):
            raise DatasetError(f"target slot {slot_id} is not in the recording's scene", source=src,
                               field="target_slot")
        r = ep.a["frame_ego"]
        poses = np.stack([r[:, _COL["x"]], r[:, _COL["y"]], r[:, _COL["yaw"]]], -1)
        ep.route, ep.route_info = guide_track(RouteGuide.for_slot(scene, scene.slots[slot_id], ep.vehicle, config),
                                              poses)


def _pose_at(times: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, times, poses[:, k]) for k in range(3)])


class ParkingDataset(torch.utils.data.Dataset):
    """Samples from recordings (files and/or folders of *.mcap, searched recursively), indexed once
    into their caches (index.py) and read from there.

    split: "train" | "val" | "all" (by episode, see split_of). cache_dir: one cache folder for all
    (default: DIR/.parkpilot-cache beside each recording). workers: indexing processes (default: all
    cores). rehash: hash every file even when its size and mtime_ns are unchanged (~4 s per GB).
    A file whose content equals an earlier one's is skipped (listed in `duplicates`).
    `index_stats`: files, cached, indexed, wall_s, index_s_per_file of this construction."""

    def __init__(self, paths_or_dirs, config: DatasetConfig = DatasetConfig(), split: str = "train", *,
                 cache_dir: str | Path | None = None, workers: int | None = None, progress: bool = True,
                 rehash: bool = False, settings: IndexSettings = IndexSettings(), images: bool = True):
        """images=False: samples carry no "images" (for a model built with use_cameras = false), so no
        JPEG is decoded; the loader then costs a fraction of a camera model's."""
        if split not in SPLITS:
            raise ConfigError(f"expected one of {', '.join(SPLITS)}, got {split!r}", field="split")
        self.config = config
        self.split = split
        self.images = images
        entries, self.index_stats = index_recordings(paths_or_dirs, cache_dir=cache_dir, settings=settings,
                                                     workers=workers, progress=progress, rehash=rehash)
        seen: dict[str, str] = {}
        kept: list[EpisodeIndex] = []
        self.duplicates: list[tuple[str, str]] = []       # (skipped path, kept path): same content
        for e in entries:
            sha = e.info["source"]["sha256"]
            if sha in seen:
                self.duplicates.append((e.info["source"]["path"], seen[sha]))
                continue
            seen[sha] = e.info["source"]["path"]
            if split == "all" or split_of(sha, config.val_fraction, config.split_seed) == split:
                kept.append(e)
        if config.label_source == "expert_plan":
            lacking = [e.info["source"]["path"] for e in kept if not e.info.get("has_expert_plan")]
            if lacking:
                raise DatasetError("label_source 'expert_plan' but the recording has no /planning/expert_plan "
                                   "(recorded by the expert from schema 1.4 on); use 'ekf_smoothed'",
                                   source=lacking[0], field="label_source")
        if config.label_source == "ground_truth":
            lacking = [e.info["source"]["path"] for e in kept if not e.info["has_ground_truth"]]
            if lacking:
                raise DatasetError("label_source 'ground_truth' but the recording has no "
                                   "/ground_truth/vehicle (a real-car recording?); use 'ekf_smoothed'",
                                   source=lacking[0], field="label_source")
        self._episodes = [_Episode(e, config.image_size) for e in kept]
        if config.route_points:
            _add_routes(self._episodes, GuideConfig(points=config.route_points, spacing_m=config.route_spacing_m))
        # samples are stacked into batches: every episode needs the same cameras and image sizes
        def cameras(ep: _Episode):
            shapes = tuple(map(tuple, ep.info["image_shapes"]))
            return shapes if config.image_size is None else len(shapes)
        odd = next((ep for ep in self._episodes if cameras(ep) != cameras(self._episodes[0])), None)
        if odd is not None:
            first = self._episodes[0]
            raise DatasetError(f"cameras {odd.info['camera_names']} {odd.info['image_shapes']} differ from "
                               f"{first.info['camera_names']} {first.info['image_shapes']} of "
                               f"{first.info['source']['name']}; set DatasetConfig.image_size if only the sizes "
                               f"differ", source=odd.info["source"]["path"])
        self._skip = [ep.skipped(config.label_source, config.future_step_s, config.future_count)
                      if config.perturbed == "skip" else np.zeros(len(ep.a["frame_t"]), bool)
                      for ep in self._episodes]
        if config.label_source == "expert_plan":
            self._skip = [skip | ep.unlabelled() for skip, ep in zip(self._skip, self._episodes)]
        lengths = np.array([len(ep.a["frame_t"]) for ep in self._episodes], np.int64)
        self._starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)

    # --- structure -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._starts[-1])

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    def episodes(self) -> list[dict]:
        """Per-episode info: path, sha256, range, target slot and label, vehicle, calibrations,
        duration, driver, outcome, frames, has_ground_truth, labels_from (+ `start`, `stop`: its
        dataset indices)."""
        out = []
        for k, ep in enumerate(self._episodes):
            i = dict(ep.info)
            i.update(path=ep.info["source"]["path"], sha256=ep.info["source"]["sha256"],
                     start=int(self._starts[k]), stop=int(self._starts[k + 1]))
            out.append(i)
        return out

    def episode_length(self, episode: int) -> int:
        return int(self._starts[episode + 1] - self._starts[episode])

    def clip_indices(self, episode: int, stride: int = 1, offset: int = 0) -> np.ndarray:
        """Dataset indices of an episode's frames offset, offset + stride, ..."""
        return np.arange(self._starts[episode] + offset, self._starts[episode + 1], stride, dtype=np.int64)

    def locate(self, index: int) -> tuple[int, int]:
        """(episode, frame) of a dataset index (>= 0)."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        e = int(np.searchsorted(self._starts, index, side="right") - 1)
        return e, int(index - self._starts[e])

    # --- samples ---------------------------------------------------------------------------------

    def __getitem__(self, index: int) -> dict:
        marked_first = isinstance(index, FirstIndex)
        index = int(index)
        valid = 1.0
        if index < 0:                      # padding copy of sample -(index+1) (ClipBatchSampler)
            index, valid = -index - 1, 0.0
        e, f = self.locate(index)
        ep = self._episodes[e]
        cfg = self.config
        a = ep.a
        if self._skip[e][f]:               # perturbed = "skip", or no expert label: seen, counted nowhere
            valid = 0.0
        ego = ep.ego_state(f)
        pose = np.array([ego.x, ego.y, ego.yaw])
        t = float(a["frame_t"][f])
        fields = describe.decode_fields(a["desc"][f], target=ep.target_label)
        sample = {"images": torch.from_numpy(ep.images(f))} if self.images else {}
        return sample | {
            "intrinsics": torch.from_numpy(ep.intrinsics),
            "cam2ego": torch.from_numpy(ep.cam2ego),
            "ego": torch.from_numpy(ego_vector(ego, ep.vehicle)),
            "past": torch.from_numpy(past_points(a["track_t"], a["track_ekf"], t, pose, cfg.past_step_s,
                                                 cfg.past_count)),
            "ego_pose": torch.tensor(pose, dtype=torch.float32),
            "goal": torch.from_numpy(ep.goal),
            **({"route": torch.from_numpy(ep.route[f]), "route_info": torch.from_numpy(ep.route_info[f])}
               if cfg.route_points else {}),
            "target": torch.from_numpy(ep.future(f, cfg.label_source, cfg.future_step_s, cfg.future_count)),
            "desc": torch.from_numpy(a["desc"][f].astype(np.int64)),
            "answer": describe.format_answer(fields),
            "episode": torch.tensor(e, dtype=torch.int64),
            "frame": torch.tensor(f, dtype=torch.int64),
            "first": torch.tensor(marked_first or f == 0),
            "valid": torch.tensor(valid, dtype=torch.float32),
            "range_long": torch.tensor(ep.range_long),
            "near_parked": torch.tensor(bool(a["near_parked"][f])),
            "t": torch.tensor(t, dtype=torch.float64),
        }

    def answer_texts(self) -> list[str]:
        """The answer text of every frame, in dataset order (e.g. to train a tokenizer)."""
        out = []
        for ep in self._episodes:
            out.extend(describe.format_answer(describe.decode_fields(row, target=ep.target_label))
                       for row in ep.a["desc"])
        return out

    def fields(self, index: int) -> dict:
        """The description fields of a sample as a dict (for field_accuracy)."""
        e, f = self.locate(index if index >= 0 else -index - 1)
        ep = self._episodes[e]
        return describe.decode_fields(ep.a["desc"][f], target=ep.target_label)

    # --- label quality ---------------------------------------------------------------------------

    def label_noise(self) -> dict:
        """How far the `ekf_smoothed` labels are from the truth, over the frames of episodes with
        ground truth: mean L2 (m) between the ekf_smoothed and ground_truth future trajectories (each
        in its own current frame, as `target` is), per horizon step, and the same for the raw EKF
        track for comparison. nan when no episode has ground truth."""
        cfg = self.config
        sm, raw, per_k, n = [], [], [], 0
        for ep in self._episodes:
            if not ep.info["has_ground_truth"]:
                continue
            a = ep.a
            for f in range(len(a["frame_t"])):
                t = float(a["frame_t"][f])
                gt = future_points(a["gt_t"], a["gt_pose"], t, _pose_at(a["gt_t"], a["gt_pose"], t),
                                   cfg.future_step_s, cfg.future_count)
                s = future_points(a["track_t"], a["track_smooth"], t,
                                  _pose_at(a["track_t"], a["track_smooth"], t), cfg.future_step_s,
                                  cfg.future_count)
                r = future_points(a["track_t"], a["track_ekf"], t, _pose_at(a["track_t"], a["track_ekf"], t),
                                  cfg.future_step_s, cfg.future_count)
                d = np.linalg.norm(s - gt, axis=-1)
                per_k.append(d)
                sm.append(d.mean())
                raw.append(np.linalg.norm(r - gt, axis=-1).mean())
                n += 1
        if not n:
            return {"frames": 0, "ekf_smoothed_l2": math.nan, "ekf_raw_l2": math.nan, "per_step_l2": []}
        return {"frames": n, "ekf_smoothed_l2": float(np.mean(sm)), "ekf_raw_l2": float(np.mean(raw)),
                "per_step_l2": [float(x) for x in np.mean(per_k, axis=0)]}

    def label_difference(self, a: str, b: str, *, frames: str = "all") -> dict:
        """Mean L2 (m) between two label sources' `target`s over this dataset's frames (`frames`: "all",
        "perturbed" or "clean", by the frame's own tick), overall, at the last point and per step. Only
        frames whose whole horizon lies within the recording count: past its end a driven label pads
        with the last pose (a recording cut off by a time-out), where a plan goes on."""
        cfg = self.config
        d_all, n = [], 0
        horizon = cfg.future_step_s * cfg.future_count
        for ep in self._episodes:
            pert = np.asarray(ep.a["frame_perturbed"], bool)
            end = float(ep.a["track_t"][-1])
            for f in range(len(ep.a["frame_t"])):
                if (frames == "perturbed" and not pert[f]) or (frames == "clean" and pert[f]):
                    continue
                if float(ep.a["frame_t"][f]) + horizon > end + 1e-6:
                    continue
                la = ep.future(f, a, cfg.future_step_s, cfg.future_count)
                lb = ep.future(f, b, cfg.future_step_s, cfg.future_count)
                d_all.append(np.linalg.norm(la - lb, axis=-1))
                n += 1
        if not n:
            return {"frames": 0, "l2": math.nan, "final_l2": math.nan, "per_step_l2": []}
        d = np.stack(d_all)
        return {"frames": n, "l2": float(d.mean()), "final_l2": float(d[:, -1].mean()),
                "per_step_l2": [float(x) for x in d.mean(axis=0)]}

    def label_noise_l2(self) -> float:
        """Mean L2 (m) between the ekf_smoothed and ground_truth future trajectories (label_noise)."""
        return self.label_noise()["ekf_smoothed_l2"]


# --- batching ------------------------------------------------------------------------------------

class FirstIndex(int):
    """A dataset index that ClipBatchSampler marks as the first frame a stream feeds of an episode:
    dataset[FirstIndex(i)] is sample i with first = True. Otherwise it is the plain int i (equal to it,
    hashes like it, pickles to the DataLoader's workers)."""

    def __repr__(self) -> str:
        return f"FirstIndex({int(self)})"

    def __reduce__(self):
        return (FirstIndex, (int(self),))


class ClipBatchSampler(torch.utils.data.Sampler):
    """Batches of B parallel streams x L consecutive frames, for a model with memory.

    Each stream walks whole episodes in order, every S-th frame from an offset in [0, S) (random per
    episode and epoch; 0 with random_offset=False). A batch is a flat list of B*L dataset indices,
    stream-major (stream 0's L frames, then stream 1's, ...). When a stream's episode ends mid-clip, the
    clip is padded with -(i+1) (i = the episode's last fed frame: a copy with valid = 0.0), and the
    stream takes the next episode from the queue at its NEXT clip, so a clip never mixes episodes. A new
    episode's first clip starts at its first strided frame, emitted as FirstIndex(i): that sample has
    first = True (the training loop resets the stream's memory when a clip's first sample has it).

    The epoch ends when a stream needs a new episode and the queue is empty (drop_last=True, default);
    with drop_last=False it goes on until every stream is done, idle streams feeding padding only.
    Episode order is shuffled per epoch from (seed, epoch): call set_epoch(e) before each epoch.
    `episodes`: indices into dataset.episodes() to walk (default: all). rank / world_size: each rank
    walks a disjoint share of the (shuffled) episodes, and every rank yields the same number of batches
    (drop_last: the fewest of any rank; else the most, the others padded), as DDP requires."""

    def __init__(self, dataset, streams: int, clip_len: int, frame_stride: int = 1, shuffle: bool = True,
                 seed: int = 0, drop_last: bool = True, *, episodes: Sequence[int] | None = None,
                 random_offset: bool = True, rank: int = 0, world_size: int = 1):
        for name, value in (("streams", streams), ("clip_len", clip_len), ("frame_stride", frame_stride),
                            ("world_size", world_size)):
            if int(value) < 1:
                raise ConfigError(f"must be >= 1, got {value}", field=name)
        if not 0 <= rank < world_size:
            raise ConfigError(f"must be in [0, {world_size}), got {rank}", field="rank")
        n = dataset.num_episodes
        self.episode_ids = list(range(n)) if episodes is None else [int(e) for e in episodes]
        bad = [e for e in self.episode_ids if not 0 <= e < n]
        if bad:
            raise ConfigError(f"episode {bad[0]} does not exist (dataset has {n})", field="episodes")
        self.dataset = dataset
        self.streams, self.clip_len, self.stride = int(streams), int(clip_len), int(frame_stride)
        self.shuffle, self.seed, self.drop_last = shuffle, int(seed), drop_last
        self.random_offset = random_offset
        self.rank, self.world_size = int(rank), int(world_size)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _walks(self) -> list[np.ndarray]:
        """The strided frame indices of every episode this epoch, in queue order (all ranks)."""
        order = list(self.episode_ids)
        if self.shuffle:
            np.random.default_rng([self.seed, self.epoch]).shuffle(order)
        walks = []
        for e in order:
            n = self.dataset.episode_length(e)
            offset = 0
            if self.random_offset and self.stride > 1 and n:
                # per (seed, epoch, episode): independent of the order, the rank and the other episodes
                offset = int(np.random.default_rng([self.seed, self.epoch, e, 1]).integers(min(self.stride, n)))
            idx = self.dataset.clip_indices(e, self.stride, offset)
            if len(idx):
                walks.append(idx)
        return walks

    def _rank_batches(self, queue: list[np.ndarray]) -> list[list[int]]:
        queue = list(reversed(queue))                    # pop() from the end = next in order
        B, L = self.streams, self.clip_len
        current: list[np.ndarray | None] = [None] * B
        pos = [0] * B
        last = [0] * B                                   # a stream's last fed index (for padding)
        batches: list[list[int]] = []
        while True:
            for s in range(B):
                if current[s] is None or pos[s] >= len(current[s]):
                    if queue:
                        current[s], pos[s] = queue.pop(), 0
                    elif self.drop_last:
                        return batches
                    else:
                        current[s] = None
            if all(c is None for c in current):
                return batches
            batch: list[int] = []
            for s in range(B):
                if current[s] is None:
                    batch.extend([-(last[s] + 1)] * L)
                    continue
                clip = [int(i) for i in current[s][pos[s]:pos[s] + L]]
                if pos[s] == 0:
                    clip[0] = FirstIndex(clip[0])
                pos[s] += len(clip)
                last[s] = int(clip[-1])
                batch.extend(clip)
                batch.extend([-(last[s] + 1)] * (L - len(clip)))
            batches.append(batch)

    def _plan(self) -> list[list[int]]:
        walks = self._walks()
        if self.world_size == 1:
            return self._rank_batches(walks)
        plans = [self._rank_batches(walks[r::self.world_size]) for r in range(self.world_size)]
        mine = plans[self.rank]
        if self.drop_last:
            return mine[:min(len(p) for p in plans)]
        longest = max(len(p) for p in plans)
        # the other ranks still have batches: repeat this rank's last batch as padding copies
        pad = [i if i < 0 else -(int(i) + 1) for i in mine[-1]] if mine else [-1] * (self.streams * self.clip_len)
        return mine + [list(pad) for _ in range(longest - len(mine))]

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self._plan())

    def __len__(self) -> int:
        return len(self._plan())


def collate(samples: Sequence[dict]) -> dict:
    """Stack a list of samples into a batch: tensors stacked along a new first dim, `answer` a list."""
    if not samples:
        raise ValueError("collate: empty batch")
    out = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        out[key] = values if key == "answer" else torch.stack(values)
    return out


def as_clips(batch: dict, streams: int) -> dict:
    """A ClipBatchSampler batch reshaped to (B, L, ...) tensors (`answer`: B lists of L strings)."""
    out = {}
    for key, value in batch.items():
        if key == "answer":
            L = len(value) // streams
            out[key] = [value[s * L:(s + 1) * L] for s in range(streams)]
        else:
            out[key] = value.view(streams, -1, *value.shape[1:])
    return out


__all__ = ["DatasetConfig", "ParkingDataset", "ClipBatchSampler", "FirstIndex", "collate", "as_clips", "split_of",
           "LABEL_SOURCES", "PERTURBED", "IndexStats"]
