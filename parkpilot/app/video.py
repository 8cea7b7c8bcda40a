"""`replay --video`: a recording as an H.264 MP4 that plays in a browser — the top-down follow view with the
camera thumbnails, headless (OpenCV draws, PyAV encodes: parkpilot/viz/mp4.py). Simulator recordings draw the
recorded scene and episode (parked cars, target slot) and the ground-truth car; real-car recordings draw the
estimated path on a plain grid (no map needed). Both draw the driver's plan as recorded on
/planning/trajectory (bright while the autonomy is engaged). On the frames: time, speed, gear, the
supervisor's mode (a banner for a few seconds after each change, with its reasons), the model's latest scene
description (recorded on /planning/description where it changed; a strip along the bottom), a collision
(marker at the contact point and a banner from its time on) and, over the last seconds, the recorded
outcome."""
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
from parkpilot.recording.inspection import outcome_line, slot_label
from parkpilot.recording.plans import display_channels, place
from parkpilot.recording.reader import EpisodeReader
from parkpilot.types import Gear, VehicleParams
from parkpilot.viz.mp4 import Mp4Writer, read_back
from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer

BANNER_S = 3.0            # how long a mode change stays on screen
OUTCOME_S = 2.0           # the outcome shows over the video's last seconds
_GREEN, _RED, _AMBER, _BLUE = (60, 200, 60), (40, 40, 230), (0, 170, 255), (200, 120, 40)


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
    """Render `path` to `out` (H.264 MP4). One video frame per 1/fps of recorded time. Returns a summary:
    frames, size, and `bytes`, the size of the file as written (read from disk after closing it)."""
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
    writer = Mp4Writer(out, fps, (frame_w, size[1]))
    outcome = reader.outcome or {}
    collision = _collision(outcome.get("collision"))
    end_t = ticks[-1][0] if ticks else 0.0
    mode = None
    banner: tuple[float, str, tuple] | None = None        # (until t, text, colour)
    latest: dict[str, np.ndarray] = {}
    trail: list[tuple[float, float]] = []
    try:
        # the driver's plan by tick (placed with the tick's estimate below) and the model's scene
        # description where it changed, in one pass
        plans, descriptions = display_channels(reader)
    except RecordingError:
        plans, descriptions = {}, {}      # display only: the rest of the file is checked as it is drawn
    plan = description = None
    next_t = None
    frames = 0
    last_pose = None
    try:
        for i, tick in enumerate(reader.iter_ticks(decode_images=True)):
            if i >= len(poses):
                break
            for e in tick.events:
                if e.get("from") != e.get("to") or e.get("kind") in ("engage_refused", "fault"):
                    why = ", ".join(e.get("reasons", ())[:3])
                    banner = (tick.t + BANNER_S, f"{e['kind']}: {e['from']} -> {e['to']}" + (f" ({why})" if why
                                                                                           else ""),
                              _RED if e["kind"] in ("emergency_stop", "fault") else _AMBER)
            if tick.mode is not None:
                mode = tick.mode
            if tick.index in plans:
                plan = place(tick.ego, plans[tick.index]) if tick.ego is not None else None
            description = descriptions.get(tick.index, description)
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
                           trail=np.asarray(trail), target=target, plan=plan, plan_engaged=mode == "engaged")
            img = view.render(st)
            if collision is not None and tick.t + 1e-9 >= collision["t"]:
                _mark(view, img, pose, collision)
            v = truth.v if truth is not None else (tick.ego.v if tick.ego is not None else 0.0)
            lines = [f"t {tick.t:6.2f} s   {v * 3.6:5.1f} km/h   gear {Gear(gear).value}   mode {mode or '?'}",
                     f"{meta.scene_name or 'no scene'}  seed {meta.seed}  driver {meta.driver or '?'}"]
            if final is not None:
                lines.append(f"steer {math.degrees(final.steering_wheel_angle):+5.0f} deg  "
                             f"thr {final.throttle:.2f}  brk {final.brake:.2f}")
            frame = compose_frame(img, latest, cams_order, thumb, lines)
            row = 0
            if description is not None:      # the lowest strip, under the events: it is there all along
                _banner(frame, f"model: {description}", _BLUE, row=row)
                row += 1
            if banner is not None and tick.t <= banner[0]:
                _banner(frame, banner[1], banner[2], row=row)
            if collision is not None and tick.t + 1e-9 >= collision["t"]:
                _banner(frame, f"COLLISION with {collision['name']} at {collision['t']:.2f} s", _RED,
                        row=row + 1)
            if reader.outcome is not None and tick.t >= end_t - OUTCOME_S:
                _banner(frame, outcome_line(outcome, slot_label(meta)), _GREEN if outcome.get("success") else _RED,
                        row=row + 2, big=True)
            writer.write(frame)
            frames += 1
        writer.close()
    except BaseException as exc:
        writer.abort()
        if isinstance(exc, OSError):
            raise ConfigError(f"cannot write the video: {exc}", source=str(out)) from None
        raise
    _check_written(out, frames)
    return {"video": str(out), "frames": frames, "fps": fps, "size": list(writer.size), "codec": "h264",
            "ground_truth": has_truth, "outcome": outcome.get("outcome"), "bytes": out.stat().st_size}


def _collision(c) -> dict | None:
    if not isinstance(c, dict):
        return None
    try:
        return {"t": float(c["t"]), "name": str(c.get("name") or c.get("kind") or "?"),
                "x": float(c["x"]), "y": float(c["y"])}
    except (KeyError, TypeError, ValueError):
        return None


def _mark(view: FollowView, img: np.ndarray, ego: Pose2, c: dict) -> None:
    """A red ring at the contact point (north-up view centred on the car)."""
    s = view.px_per_m
    h, w = img.shape[:2]
    u = int(round(w * view.anchor[0] + (c["x"] - ego.x) * s))
    v = int(round(h * view.anchor[1] - (c["y"] - ego.y) * s))
    if 0 <= u < w and 0 <= v < h:
        cv2.circle(img, (u, v), max(8, int(0.8 * s)), _RED, 3, cv2.LINE_AA)
        cv2.drawMarker(img, (u, v), _RED, cv2.MARKER_TILTED_CROSS, max(10, int(0.8 * s)), 2, cv2.LINE_AA)


def _banner(frame: np.ndarray, text: str, colour: tuple, *, row: int, big: bool = False) -> None:
    """A filled strip across the bottom of the frame (row 0 lowest) with `text` on it."""
    scale = 0.75 if big else 0.55
    h, w = frame.shape[:2]
    bh = 34 if big else 26
    y1 = h - 6 - row * 32
    y0 = y1 - bh
    while scale > 0.3 and cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)[0][0] > w - 20:
        scale -= 0.05
    cv2.rectangle(frame, (4, y0), (w - 4, y1), colour, -1)
    cv2.putText(frame, text, (12, y1 - 9), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2, cv2.LINE_AA)


def _check_written(out: Path, frames: int) -> None:
    """Read the file back and count its frames (a full disk can leave a broken file behind); a file that
    does not hold them all is removed and reported."""
    try:
        n = read_back(out)["frames"]
    except ConfigError:
        n = -1
    if frames and n != frames:
        out.unlink(missing_ok=True)
        raise ConfigError(f"the video could not be written completely (reads back {max(n, 0)} of {frames} "
                          f"frames; disk full?); removed it", source=str(out))
