"""`replay --video`: a recording as an MP4 — the top-down follow view with the camera thumbnails, headless
(OpenCV only). Simulator recordings draw the recorded scene and episode (parked cars, target slot) and the
ground-truth car; real-car recordings draw the estimated path on a plain grid (no map needed)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from parkpilot.app.view import FollowView, ViewState, compose_frame
from parkpilot.errors import ConfigError, RecordingError
from parkpilot.geometry import Pose2
from parkpilot.recording import codec
from parkpilot.recording.reader import EpisodeReader
from parkpilot.types import Gear, VehicleParams
from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer


@dataclass
class _Frame:
    x0: float
    y1: float
    s: float


class _GridRenderer:
    """Stands in for TopDownRenderer where there is no scene: a grid over the area the car covered."""

    def __init__(self, xy: np.ndarray, params: VehicleParams, px_per_m: float, margin_m: float = 30.0):
        self.params = params
        xmin, ymin = xy.min(axis=0) - margin_m
        xmax, ymax = xy.max(axis=0) + margin_m
        self.frame = _Frame(float(xmin), float(ymax), px_per_m)
        w, h = int((xmax - xmin) * px_per_m), int((ymax - ymin) * px_per_m)
        img = np.full((h, w, 3), 60, np.uint8)
        step = int(5 * px_per_m)
        img[:, ::step] = 75
        img[::step, :] = 75
        self.background = img


def write_video(path: str | Path, out: str | Path, *, fps: float = 25.0, size: tuple[int, int] = (640, 480),
                px_per_m: float = 16.0, max_ticks: int | None = None, estimator=None) -> dict:
    """Render `path` to `out` (mp4v). One video frame per 1/fps of recorded time. Returns a summary."""
    from parkpilot.recording.replay import iter_replay, sim_setup

    reader = EpisodeReader(path)
    meta = reader.metadata
    params = VehicleParams(**meta.vehicle) if meta.vehicle else VehicleParams()
    has_truth = codec.GROUND_TRUTH in reader.topics()
    renderer = target = None
    if has_truth and meta.scene_text and meta.seed is not None and "episode_config" in meta.extra:
        setup = sim_setup(reader)
        renderer = TopDownRenderer(setup.scene, setup.episode, setup.params, TopDownConfig(px_per_m=px_per_m))
        target = setup.episode.target
        params = setup.params
    ticks = []
    poses: list[Pose2 | None] = []
    # first pass: poses (to size a grid when there is no scene); images are decoded on the second pass
    for tick, ego in iter_replay(reader, estimator):
        if tick.truth is not None:
            poses.append(tick.truth.pose)
        elif ego is not None and math.isfinite(ego.x):
            poses.append(ego.pose)
        else:
            poses.append(None)
        ticks.append((tick.t, ego))
        if max_ticks is not None and len(ticks) >= max_ticks:
            break
    valid = np.array([[p.x, p.y] for p in poses if p is not None]) if any(p is not None for p in poses) else None
    if valid is None:
        raise RecordingError("no pose to draw (no ground truth and the estimator never initialised)",
                             source=str(reader.path))
    if renderer is None:
        renderer = _GridRenderer(valid, params, px_per_m)
    view = FollowView(renderer, size, heading_up=False, zoom=1.0, anchor=(0.5, 0.5))
    cams_order = [c.get("name") for c in meta.cameras] if meta.cameras else []
    h0 = meta.cameras[0].get("height", 120) if meta.cameras else 120
    w0 = meta.cameras[0].get("width", 160) if meta.cameras else 160
    n_cams = max(len(meta.cameras), 1)
    thumb_h = (size[1] - 4 * (n_cams + 1)) // n_cams
    thumb = (int(thumb_h * w0 / max(h0, 1)), thumb_h)
    out = Path(out)
    if not fps > 0:
        raise ConfigError(f"frames per second must be positive, got {fps}", source=str(out), field="fps")
    if out.suffix.lower() not in (".mp4", ".m4v", ".mov"):
        raise ConfigError(f"expected an .mp4 file name, got {out.name!r}", source=str(out))
    if out.exists():
        raise ConfigError("already exists; nothing is overwritten", source=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    frame_w = size[0] + thumb[0] + 8
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frame_w, size[1]))
    if not writer.isOpened():
        raise ConfigError("cannot open a video writer for this file", source=str(out))
    latest: dict[str, np.ndarray] = {}
    trail: list[tuple[float, float]] = []
    next_t = None
    frames = 0
    last_pose = None
    try:
        for i, tick in enumerate(reader.iter_ticks(decode_images=True)):
            if i >= len(poses):
                break
            if tick.bundle is not None:
                for name, f in tick.bundle.cameras.items():
                    latest[name] = f.image
                    if name not in cams_order:
                        cams_order.append(name)
            pose = poses[i] or last_pose
            if pose is None:
                continue
            last_pose = pose
            if not trail or math.hypot(pose.x - trail[-1][0], pose.y - trail[-1][1]) > 0.05:
                trail.append((pose.x, pose.y))
            if next_t is None:
                next_t = tick.t
            if tick.t + 1e-9 < next_t:
                continue
            next_t += 1.0 / fps
            truth = tick.truth
            final = tick.final
            gear = truth.gear if truth is not None else (tick.ego.gear if tick.ego is not None else Gear.P)
            st = ViewState(ego=pose, wheel_angle=truth.wheel_angle if truth is not None else 0.0,
                           brake=final.brake if final is not None else 0.0, reverse=gear is Gear.R,
                           trail=np.asarray(trail), target=target)
            img = view.render(st)
            v = truth.v if truth is not None else (tick.ego.v if tick.ego is not None else 0.0)
            lines = [f"t {tick.t:6.2f} s   {v * 3.6:5.1f} km/h   gear {Gear(gear).value}",
                     f"{meta.scene_name or 'no scene'}  seed {meta.seed}  driver {meta.driver or '?'}"]
            if final is not None:
                lines.append(f"steer {math.degrees(final.steering_wheel_angle):+5.0f} deg  "
                             f"thr {final.throttle:.2f}  brk {final.brake:.2f}")
            writer.write(compose_frame(img, latest, cams_order, thumb, lines))
            frames += 1
    except BaseException:
        writer.release()
        out.unlink(missing_ok=True)
        raise
    writer.release()
    _check_written(out, frames)
    return {"video": str(out), "frames": frames, "fps": fps, "size": [frame_w, size[1]],
            "ground_truth": has_truth, "bytes": out.stat().st_size if out.exists() else 0}


def _check_written(out: Path, frames: int) -> None:
    """OpenCV's writer reports no write errors (a full disk leaves a broken file behind): read the file
    back and count its frames; a file that does not hold them all is removed and reported."""
    cap = cv2.VideoCapture(str(out))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else -1
    finally:
        cap.release()
    if frames and n != frames:
        out.unlink(missing_ok=True)
        raise ConfigError(f"the video could not be written completely (reads back {max(n, 0)} of {frames} "
                          f"frames; disk full?); removed it", source=str(out))
