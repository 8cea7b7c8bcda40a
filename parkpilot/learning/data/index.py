"""Index recordings once into a cache beside them, so training never parses MCAP/JSON again.

For each recording `DIR/NAME.mcap` the cache folder `DIR/.parkpilot-cache/` holds

    NAME.json               manifest + episode info (written last: it commits the entry)
    NAME.<key>.npz          numeric arrays (per frame and per tick, below)
    NAME.<key>.jpg.bin      the frames' JPEG bytes, concatenated; offsets/lengths in the npz

`key` hashes the file's sha256, INDEX_VERSION and the label settings (IndexSettings + the thresholds
in describe.py), so a changed file or a changed indexer gives a new entry; the manifest also stores the
file's size and mtime_ns. An entry is reused when version and settings match and the file's size and
mtime_ns are those recorded; when they are not, the file is hashed and re-indexed unless its sha256 is
unchanged (only touched: the entry is kept). By default an unchanged size + mtime_ns is trusted, as
make and rsync do (`rehash=True` hashes every file on every open: ~4 s per GB, i.e. ~8 s for 200
recordings, twice per training run since train and val each open the data). Reads open the blob with
np.memmap, so memory stays bounded; JPEGs are decoded on demand (dataset.py).

Cost: ~0.0085 CPU-s per second of recording (0.3-0.8 s per 40-95 s expert episode, measured), spread
over worker processes (spawned, one BLAS thread each); 200 recordings of ~65 s take about a minute on
two free cores. A current cache opens in ~0.7 s for 200 files.

Frames are camera frames: a tick at which every camera (in the metadata's order) has delivered a new
image since the previous frame (10 Hz in the simulator, where all four arrive in the same tick) and the
EKF has a state (/estimation/ego_state of that tick); earlier camera ticks are skipped and counted.

Arrays (F frames, M EKF ticks, K ground-truth ticks; tracks keep yaw unwrapped so they interpolate):
    frame_t (F,) float64 = the EKF state's t;  frame_tick (F,) int64
    frame_ego (F, 11) float64, columns EGO_COLUMNS (gear as an index into GEARS)
    jpeg_offset (F, N) int64, jpeg_length (F, N) int64
    desc (F, 6) int64 (describe.encode_fields), near_parked (F,) bool
    track_t (M,), track_ekf (M, 3)        the raw EKF track (inputs: past points)
    track_smooth (M, 3)                   `ekf_smoothed` labels: the EKF track low-passed offline, forward
                                          and backward (scipy.signal.filtfilt, Butterworth; zero phase,
                                          so a label is not delayed; see smooth_track)
    gt_t (K,), gt_pose (K, 3)             `ground_truth` labels (simulator recordings only; K = 0 else)
    plan_points (F, P, 2) float32         `expert_plan` labels: the expert's timed plan recorded at the
                                          frame's tick (/planning/expert_plan, schema 1.4), ego frame of
                                          the frame's estimate, at k * plan_step_s (info), k = 1..P
    plan_ok (F,) bool                     the frame's tick has a plan (False before the first plan, in
                                          recordings older than 1.4 and of other drivers: P = 0 then)
    frame_perturbed (F,) bool             the frame's tick was perturbed (collect --perturb)
    perturbed_t (Q,)                      the times of every perturbed tick (for DatasetConfig.perturbed)
"""
from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
import json
import math
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parkpilot.progress import progress_bar
from parkpilot.workers import single_threaded_workers
from parkpilot.errors import DatasetError, ParkpilotError
from parkpilot.learning.data import describe

INDEX_VERSION = 2                    # 2: plan_points, plan_ok, frame_perturbed, perturbed_t
CACHE_DIRNAME = ".parkpilot-cache"
EGO_COLUMNS = ("x", "y", "yaw", "v", "yaw_rate", "accel", "steering_wheel_angle", "wheel_angle",
               "throttle", "brake", "gear")
GEARS = ("P", "R", "N", "D")
# Stand-in parked-car size when an episode's cars cannot be re-sampled (only its occupied slots known).
_NOMINAL_CAR = (4.6, 1.8)


@dataclass(frozen=True)
class IndexSettings:
    """What the cached labels depend on besides the file (part of the cache key).

    smooth_cutoff_hz: the `ekf_smoothed` low-pass (Butterworth, forward-backward). 1 Hz keeps a
    parking manoeuvre's motion (the car needs >= 1 s to change direction at a cusp) and removes the
    EKF's GNSS-update steps and jitter. Measured on three 40-50 s expert episodes (ParkingDataset.
    label_noise, 30 x 0.2 s futures vs ground truth): raw EKF 0.0329 m; cut-off 0.3 Hz 0.0469, 0.5 Hz
    0.0326, 0.7 Hz 0.0311, 1 Hz 0.0312, 2 Hz 0.0317, 3 Hz 0.0320 m. Most of the EKF's error is a
    slowly varying offset, which no smoother of the estimate alone removes and which moves the whole
    future (in its own frame) very little."""

    smooth_cutoff_hz: float = 1.0
    smooth_order: int = 2

    def key(self) -> str:
        blob = json.dumps({"version": INDEX_VERSION, "settings": dataclasses.asdict(self),
                           "describe": describe.SETTINGS}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class EpisodeIndex:
    """One indexed recording: its info (JSON-able dict), arrays and the path of its JPEG blob."""

    info: dict
    arrays: dict[str, np.ndarray]
    blob_path: Path

    @property
    def frames(self) -> int:
        return len(self.arrays["frame_t"])


# --- files ---------------------------------------------------------------------------------------

def find_recordings(paths_or_dirs) -> list[Path]:
    """Recordings named by files and folders (searched recursively for *.mcap, skipping hidden
    folders such as the cache), sorted, each once."""
    if isinstance(paths_or_dirs, (str, os.PathLike)):
        paths_or_dirs = [paths_or_dirs]
    found: list[Path] = []
    for item in paths_or_dirs:
        p = Path(item)
        if p.is_dir():
            for f in sorted(p.rglob("*.mcap")):
                if not any(part.startswith(".") for part in f.relative_to(p).parts[:-1]):
                    found.append(f)
        elif p.is_file():
            found.append(p)
        else:
            raise DatasetError("no such file or folder", source=str(p))
    out, seen = [], set()
    for f in found:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 22):
            h.update(block)
    return h.hexdigest()


def default_cache_dir(path: Path) -> Path:
    return Path(path).parent / CACHE_DIRNAME


def _entry_name(path: Path, cache_dir: Path) -> str:
    """The file name in its own folder's cache (so the cache survives moving the folder); in a cache
    folder elsewhere, which may serve several folders, the name plus a hash of the file's path."""
    if cache_dir.resolve() == default_cache_dir(path).resolve():
        return path.name
    return f"{path.name}-{hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:10]}"


def _entry_paths(cache_dir: Path, name: str, key: str) -> tuple[Path, Path, Path]:
    return (cache_dir / f"{name}.json", cache_dir / f"{name}.{key}.npz", cache_dir / f"{name}.{key}.jpg.bin")


def _entry_key(sha256: str, settings: IndexSettings) -> str:
    return hashlib.sha256(f"{sha256}:{settings.key()}".encode()).hexdigest()[:16]


def _read_manifest(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def load_cached(path: Path, cache_dir: Path | None = None, settings: IndexSettings = IndexSettings(),
                rehash: bool = False) -> tuple[EpisodeIndex | None, str | None]:
    """(the cached index of `path` if it is current, else None; the file's sha256 if computed)."""
    path = Path(path)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir(path)
    name = _entry_name(path, cache_dir)
    manifest_path = cache_dir / f"{name}.json"
    manifest = _read_manifest(manifest_path)
    try:
        st = path.stat()
    except OSError as exc:
        raise DatasetError(f"cannot read: {exc.strerror}", source=str(path)) from None
    sha = None
    if manifest is None or manifest.get("index_version") != INDEX_VERSION \
            or manifest.get("settings_key") != settings.key():
        return None, sha
    src = manifest.get("source", {})
    same_stat = src.get("size") == st.st_size and src.get("mtime_ns") == st.st_mtime_ns
    if rehash or not same_stat:
        sha = file_sha256(path)
        if sha != src.get("sha256"):
            return None, sha
    _, npz_path, blob_path = _entry_paths(cache_dir, name, manifest.get("key", ""))
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if blob_path.stat().st_size != manifest["blob_bytes"]:
            return None, sha
    except (OSError, ValueError, KeyError):
        return None, sha
    if not same_stat:                  # touched, not changed: keep the entry, note the new stat
        src.update(size=st.st_size, mtime_ns=st.st_mtime_ns)
        manifest["source"]["path"] = str(path)
        with contextlib.suppress(OSError):           # a read-only cache still serves; it rehashes next time
            _write_atomic(manifest_path, json.dumps(manifest, indent=1).encode())
    manifest["source"]["path"] = str(path)
    return EpisodeIndex(manifest, arrays, blob_path), sha


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# --- smoothing -------------------------------------------------------------------------------------

def smooth_track(t: np.ndarray, poses: np.ndarray, cutoff_hz: float = 1.0, order: int = 2) -> np.ndarray:
    """Zero-phase low-pass of a pose track (x, y, unwrapped yaw): resampled onto a uniform grid at the
    track's median step, filtered forward and backward (scipy.signal.filtfilt: no lag, so a label at
    time t is not shifted in time), interpolated back to the track's own times. A track too short
    for the filter's padding is returned unchanged."""
    from scipy.signal import butter, filtfilt

    t = np.asarray(t, float)
    poses = np.asarray(poses, float)
    if len(t) < 2:
        return poses.copy()
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    nyquist = 0.5 / dt
    if cutoff_hz <= 0 or cutoff_hz >= nyquist:
        return poses.copy()
    b, a = butter(order, cutoff_hz / nyquist)
    padlen = 3 * max(len(a), len(b))
    if len(grid) <= padlen:
        return poses.copy()
    out = np.empty_like(poses)
    for k in range(3):
        g = np.interp(grid, t, poses[:, k])
        out[:, k] = np.interp(t, grid, filtfilt(b, a, g))
    return out


# --- indexing one recording -------------------------------------------------------------------------

def _vehicle_params(d: dict):
    from parkpilot.types import VehicleParams
    names = {f.name for f in dataclasses.fields(VehicleParams)}
    return VehicleParams(**{k: v for k, v in (d or {}).items() if k in names})


def _scene_of(meta, src: str, notes: list[str]):
    if not meta.scene_text:
        notes.append("no scene in the recording: location, congestion and near_parked unknown")
        return None
    from parkpilot.scene import parse_scene
    try:
        return parse_scene(meta.scene_text, source=f"{src}: scene_text")
    except ParkpilotError as exc:
        notes.append(f"stored scene does not load ({exc}): location, congestion and near_parked unknown")
        return None


def _parked_cars(meta, scene, vehicle, notes: list[str]) -> list[np.ndarray] | None:
    """Corners of the episode's parked cars: re-sampled exactly from the scene, seed and EpisodeConfig
    (parkpilot.episode is not the simulator), else nominal cars in the recorded occupied slots."""
    if scene is None:
        return None
    episode = meta.extra.get("episode") if isinstance(meta.extra, dict) else None
    config = meta.extra.get("episode_config") if isinstance(meta.extra, dict) else None
    occupied = episode.get("occupied") if isinstance(episode, dict) else None
    if config is not None and meta.seed is not None:
        from parkpilot.config import from_dict
        from parkpilot.episode import EpisodeConfig, sample_episode
        try:
            ep = sample_episode(scene, int(meta.seed), from_dict(EpisodeConfig, config), vehicle)
            if occupied is None or list(ep.occupied) == [int(i) for i in occupied]:
                return [c.corners() for c in ep.parked]
            notes.append("re-sampled episode's parked cars differ from the recorded ones: using nominal cars")
        except (ParkpilotError, TypeError, ValueError) as exc:
            notes.append(f"cannot re-sample the episode ({exc}): using nominal cars")
    if occupied is None:
        notes.append("parked cars unknown: congestion and near_parked unknown")
        return None
    from parkpilot.geometry import rect_corners
    slots = [scene.slots[int(i)] for i in occupied if 0 <= int(i) < len(scene.slots)]
    return [rect_corners(s.x, s.y, s.yaw, *_NOMINAL_CAR) for s in slots]


def _ego_row(e) -> list[float]:
    return [e.x, e.y, e.yaw, e.v, e.yaw_rate, e.accel, e.steering_wheel_angle, e.wheel_angle, e.throttle,
            e.brake, float(GEARS.index(e.gear.value))]


def index_recording(path: str | Path, cache_dir: str | Path | None = None,
                    settings: IndexSettings = IndexSettings(), sha256: str | None = None) -> dict:
    """Index one recording into its cache entry; returns the episode info. Raises RecordingError for
    an unreadable file and DatasetError (naming the file) for one that gives no samples."""
    import cv2

    from parkpilot.recording import EpisodeReader
    from parkpilot.recording import codec

    t_start, cpu_start = time.perf_counter(), time.process_time()
    path = Path(path)
    src = str(path)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir(path)
    st = path.stat()
    sha = sha256 or file_sha256(path)
    reader = EpisodeReader(path)            # integrity check first: RecordingError names the file
    meta = reader.metadata
    topics = reader.topics()
    cameras = [c.get("name") for c in meta.cameras]
    if not cameras:
        raise DatasetError("no camera calibrations in the metadata (parkpilot.episode.cameras): "
                           "cannot make image samples", source=src)
    missing = [c for c in cameras if topics.get(codec.CAMERA_PREFIX + str(c), 0) == 0]
    if missing:
        raise DatasetError(f"no camera frames from {', '.join(map(str, missing))} "
                           f"({', '.join(codec.CAMERA_PREFIX + str(c) for c in missing)})", source=src)
    if topics.get(codec.EGO, 0) == 0:
        raise DatasetError(f"no EKF estimate ({codec.EGO}): inputs come from the estimate; replay the "
                           f"recording through the EKF first", source=src)
    if not meta.target_slot or not all(k in meta.target_slot for k in ("x", "y", "yaw", "width", "length")):
        raise DatasetError("no target slot (x, y, yaw, width, length) in the metadata", source=src,
                           field="parkpilot.episode.target_slot")
    vehicle = _vehicle_params(meta.vehicle)

    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"cannot create the dataset cache: {exc.strerror}; pass cache_dir=",
                           source=str(cache_dir)) from None
    key = _entry_key(sha, settings)
    name = _entry_name(path, cache_dir)
    manifest_path, npz_path, blob_path = _entry_paths(cache_dir, name, key)
    blob_tmp = blob_path.with_name(f".{blob_path.name}.{os.getpid()}.tmp")

    cam_topic = {codec.CAMERA_PREFIX + str(c): i for i, c in enumerate(cameras)}
    wanted = [codec.TICK, codec.EGO, codec.GROUND_TRUTH, codec.EXPERT_PLAN, *cam_topic]
    latest: list = [None] * len(cameras)
    fresh = [False] * len(cameras)
    ego = truth = plan = None
    track_t, track_p, gt_t, gt_p = [], [], [], []
    frame_plan: list = []                    # per frame: (P, 2) points or None
    perturbed_t: list[float] = []
    plan_step = None
    frame_t, frame_tick, frame_ego, offsets, lengths = [], [], [], [], []
    skipped_no_ekf = 0
    written = 0
    with open(blob_tmp, "wb") as blob:
        try:
            for msg in reader.messages(wanted, decode_images=False):
                topic = msg.topic
                if topic in cam_topic:
                    k = cam_topic[topic]
                    latest[k] = msg.value
                    fresh[k] = True
                elif topic == codec.EGO:
                    ego = msg.value
                elif topic == codec.GROUND_TRUTH:
                    truth = msg.value
                elif topic == codec.EXPERT_PLAN:
                    plan = msg.value
                elif topic == codec.TICK:           # written last in each tick: commit it
                    if plan is not None and plan.perturbed:
                        perturbed_t.append(float(msg.value.t))
                    ok = ego is not None and math.isfinite(ego.x + ego.y + ego.yaw)
                    if ok and (not track_t or ego.t > track_t[-1]):
                        track_t.append(ego.t)
                        track_p.append((ego.x, ego.y, ego.yaw))
                    if truth is not None and math.isfinite(truth.x + truth.y + truth.yaw) \
                            and (not gt_t or truth.t > gt_t[-1]):
                        gt_t.append(truth.t)
                        gt_p.append((truth.x, truth.y, truth.yaw))
                    if all(fresh):
                        if ok:
                            frame_t.append(ego.t)
                            frame_tick.append(msg.value.index)
                            frame_ego.append(_ego_row(ego))
                            usable = plan is not None and len(plan.points) and np.isfinite(plan.points).all()
                            frame_plan.append((plan.points, bool(plan.perturbed)) if usable else
                                              (None, bool(plan is not None and plan.perturbed)))
                            if usable and plan_step is None:
                                plan_step = float(plan.step_s)
                            offs, lens = [], []
                            for frame in latest:
                                offs.append(written)
                                lens.append(len(frame.data))
                                blob.write(frame.data)
                                written += len(frame.data)
                            offsets.append(offs)
                            lengths.append(lens)
                        else:
                            skipped_no_ekf += 1
                        fresh = [False] * len(cameras)
                    ego = truth = plan = None
        except BaseException:
            blob.close()
            blob_tmp.unlink(missing_ok=True)
            raise
    try:
        if not frame_t:
            raise DatasetError(f"no camera frame with an EKF estimate ({skipped_no_ekf} camera frames "
                               f"before the EKF's first state, {len(track_t)} EKF states)", source=src)
        shapes = []
        with open(blob_tmp, "rb") as blob:
            for k, cal in enumerate(meta.cameras):
                blob.seek(offsets[0][k])
                img = cv2.imdecode(np.frombuffer(blob.read(lengths[0][k]), np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    raise DatasetError("camera image does not decode as JPEG", source=src,
                                       field=codec.CAMERA_PREFIX + str(cameras[k]))
                if (img.shape[1], img.shape[0]) != (cal.get("width"), cal.get("height")):
                    raise DatasetError(f"images are {img.shape[1]}x{img.shape[0]} but the calibration "
                                       f"says {cal.get('width')}x{cal.get('height')}", source=src,
                                       field=codec.CAMERA_PREFIX + str(cameras[k]))
                shapes.append([int(img.shape[0]), int(img.shape[1])])

        t_arr = np.asarray(track_t, float)
        p_arr = np.asarray(track_p, float).reshape(-1, 3)
        p_arr[:, 2] = np.unwrap(p_arr[:, 2])
        smooth = smooth_track(t_arr, p_arr, settings.smooth_cutoff_hz, settings.smooth_order)
        g_t = np.asarray(gt_t, float)
        g_p = np.asarray(gt_p, float).reshape(-1, 3)
        if len(g_p):
            g_p[:, 2] = np.unwrap(g_p[:, 2])
        has_gt = len(g_t) >= 2
        f_t = np.asarray(frame_t, float)

        notes: list[str] = []
        scene = _scene_of(meta, src, notes)
        parked = _parked_cars(meta, scene, vehicle, notes)
        label_t, label_p = (g_t, g_p) if has_gt else (t_arr, smooth)
        target_label = describe.slot_label(meta.target_slot) if {"row", "index"} <= set(meta.target_slot) \
            else None
        fields, near = describe.label_frames(label_t, label_p, f_t, target=meta.target_slot, vehicle=vehicle,
                                             scene=scene, parked=parked, target_label=target_label)
        desc = np.stack([describe.encode_fields(f) for f in fields])

        plan_points, plan_ok, frame_perturbed = _plan_arrays(frame_plan)
        ego_arr = np.asarray(frame_ego, float).reshape(-1, len(EGO_COLUMNS))
        # a null (non-finite) speed, pedal or steering value in a payload would poison every batch it
        # lands in: 0 instead, counted in the info (poses are finite: such frames were skipped above)
        bad_ego = int(np.sum(~np.isfinite(ego_arr)))
        ego_arr = np.nan_to_num(ego_arr, nan=0.0, posinf=0.0, neginf=0.0)
        arrays = {
            "frame_t": f_t, "frame_tick": np.asarray(frame_tick, np.int64),
            "frame_ego": ego_arr,
            "jpeg_offset": np.asarray(offsets, np.int64), "jpeg_length": np.asarray(lengths, np.int64),
            "desc": desc, "near_parked": near,
            "track_t": t_arr, "track_ekf": p_arr, "track_smooth": smooth,
            "gt_t": g_t if has_gt else np.zeros(0), "gt_pose": g_p if has_gt else np.zeros((0, 3)),
            "plan_points": plan_points, "plan_ok": plan_ok, "frame_perturbed": frame_perturbed,
            "perturbed_t": np.asarray(perturbed_t, float),
        }
        outcome = reader.outcome or {}
        info = {
            "index_version": INDEX_VERSION, "settings_key": settings.key(), "key": key,
            "settings": dataclasses.asdict(settings),
            "source": {"path": src, "name": path.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                       "sha256": sha},
            "blob_bytes": written,
            "scene_name": meta.scene_name, "scene_sha256": meta.scene_sha256, "seed": meta.seed,
            "driver": meta.driver, "range": meta.episode_range, "start_time": meta.start_time,
            "vehicle": dataclasses.asdict(vehicle), "cameras": meta.cameras, "camera_names": cameras,
            "image_shapes": shapes, "target_slot": meta.target_slot, "target_label": target_label,
            "outcome": outcome,
            "duration_s": float(track_t[-1] - track_t[0]) if len(track_t) > 1 else 0.0,
            "ticks": reader.ticks, "frames": len(f_t), "ekf_states": len(t_arr),
            "skipped_frames_before_ekf": skipped_no_ekf, "nonfinite_ego_values": bad_ego,
            "has_ground_truth": has_gt, "labels_from": "ground_truth" if has_gt else "estimate",
            "has_expert_plan": bool(plan_ok.any()), "plan_step_s": plan_step,
            "frames_without_plan": int(np.sum(~plan_ok)), "perturbed_frames": int(frame_perturbed.sum()),
            "perturbed_ticks": len(perturbed_t),
            "label_notes": notes, "recovered": reader.recovery is not None,
        }
        np.savez(npz_path.with_name(f".{npz_path.name}.{os.getpid()}.tmp.npz"), **arrays)
        os.replace(npz_path.with_name(f".{npz_path.name}.{os.getpid()}.tmp.npz"), npz_path)
        os.replace(blob_tmp, blob_path)
        info["index_s"] = round(time.perf_counter() - t_start, 4)
        info["index_cpu_s"] = round(time.process_time() - cpu_start, 4)   # what a free core would take
        _write_atomic(manifest_path, json.dumps(info, indent=1).encode())
    finally:
        blob_tmp.unlink(missing_ok=True)
    for old in cache_dir.glob(f"{glob.escape(name)}.*"):      # entries of earlier versions of this file
        if old.name not in (manifest_path.name, npz_path.name, blob_path.name) and not old.name.startswith("."):
            with contextlib.suppress(OSError):
                old.unlink()
    return info


def _plan_arrays(frame_plan: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, P, 2) float32 plan points (a shorter plan padded with its last point, none: zeros), (F,) has a
    plan, (F,) perturbed."""
    n = max((len(p) for p, _ in frame_plan if p is not None), default=0)
    points = np.zeros((len(frame_plan), n, 2), np.float32)
    ok = np.zeros(len(frame_plan), bool)
    for f, (p, _) in enumerate(frame_plan):
        if p is None:
            continue
        points[f, :len(p)] = p
        points[f, len(p):] = p[-1]
        ok[f] = True
    return points, ok, np.array([pert for _, pert in frame_plan], bool)


# --- many recordings ---------------------------------------------------------------------------------

def _index_job(args) -> dict:
    path, cache_dir, settings, sha = args
    try:
        return index_recording(path, cache_dir, settings, sha)
    except ParkpilotError:
        raise
    except Exception as exc:              # a bug, not bad input: keep its type, say which file
        exc.add_note(f"while indexing {path}")
        raise


@dataclass
class IndexStats:
    files: int = 0
    cached: int = 0
    indexed: int = 0
    wall_s: float = 0.0
    index_s_per_file: float = 0.0       # mean wall time of one file's indexing in its worker
    index_cpu_s_per_file: float = 0.0   # mean CPU time of the same (independent of other load)


def index_recordings(paths_or_dirs, *, cache_dir: str | Path | None = None,
                     settings: IndexSettings = IndexSettings(), workers: int | None = None,
                     progress: bool = True, rehash: bool = False) -> tuple[list[EpisodeIndex], IndexStats]:
    """Index every recording not yet current in its cache (in parallel worker processes), load all.
    `cache_dir` None: each recording's own `DIR/.parkpilot-cache/`."""
    t0 = time.perf_counter()
    files = find_recordings(paths_or_dirs)
    if not files:
        named = [paths_or_dirs] if isinstance(paths_or_dirs, (str, os.PathLike)) else list(paths_or_dirs)
        raise DatasetError("no recordings (*.mcap) found", source=", ".join(map(str, named)) or "[]")

    def cache_of(f: Path) -> Path:
        return Path(cache_dir) if cache_dir is not None else default_cache_dir(f)

    # hashing is I/O + hashlib (which releases the GIL): threads are enough
    with ThreadPoolExecutor(max_workers=min(8, len(files))) as pool:
        checks = list(pool.map(lambda f: load_cached(f, cache_of(f), settings, rehash), files))
    done: dict[int, EpisodeIndex] = {k: entry for k, (entry, _) in enumerate(checks) if entry is not None}
    jobs = [(k, (str(files[k]), str(cache_of(files[k])), settings, checks[k][1]))
            for k in range(len(files)) if k not in done]
    infos: dict[int, dict] = {}
    if jobs:
        n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
        bar = progress_bar(len(jobs), progress, unit="file", desc="index recordings")
        try:
            if n_workers == 1:
                for k, job in jobs:
                    infos[k] = _index_job(job)
                    if bar is not None:
                        bar.update(1)
            else:
                ctx = mp.get_context("spawn")     # safe whatever the parent holds (torch threads, CUDA)
                with single_threaded_workers(), ProcessPoolExecutor(n_workers, mp_context=ctx) as pool:
                    futures = {pool.submit(_index_job, job): k for k, job in jobs}
                    try:
                        for fut in as_completed(futures):
                            infos[futures[fut]] = fut.result()
                            if bar is not None:
                                bar.update(1)
                    except BaseException:
                        # one bad file stops the run at once (the files done so far stay cached)
                        pool.shutdown(wait=False, cancel_futures=True)
                        raise
        finally:
            if bar is not None:
                bar.close()
        for k, _ in jobs:
            entry, _ = load_cached(files[k], cache_of(files[k]), settings, rehash=False)
            if entry is None:
                raise DatasetError("the dataset cache entry just written does not read back "
                                   "(another process rewriting it?)", source=str(cache_of(files[k])))
            done[k] = entry
    stats = IndexStats(files=len(files), cached=len(files) - len(jobs), indexed=len(jobs),
                       wall_s=round(time.perf_counter() - t0, 3),
                       index_s_per_file=round(float(np.mean([i["index_s"] for i in infos.values()])), 4)
                       if infos else 0.0,
                       index_cpu_s_per_file=round(float(np.mean([i["index_cpu_s"] for i in infos.values()])), 4)
                       if infos else 0.0)
    return [done[k] for k in range(len(files))], stats


__all__ = ["INDEX_VERSION", "CACHE_DIRNAME", "EGO_COLUMNS", "GEARS", "IndexSettings", "EpisodeIndex",
           "IndexStats", "find_recordings", "index_recording", "index_recordings", "load_cached",
           "smooth_track", "file_sha256", "default_cache_dir"]
