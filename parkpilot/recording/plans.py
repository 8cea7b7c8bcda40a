"""The plans a recording shows on `/planning/trajectory` (the driver's planned or predicted path, written
for Foxglove at most every 0.2 s, in the `car` frame of that tick: the EKF estimate), back in the world
frame, and the model's scene descriptions on `/planning/description` (schema 1.5), for pictures: the
demo's and eval's path plots and `replay --video`. Display only: parkpilot's own readers do not read these
channels, and a damaged message is skipped, not an error."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from parkpilot.recording import codec
from parkpilot.recording.foxglove import DESCRIPTION, PLAN
from parkpilot.recording.reader import EpisodeReader


@dataclass(frozen=True)
class RecordedPlan:
    tick: int
    t: float
    points: np.ndarray               # (N, 2) world frame


def _car_frame_points(payload: bytes) -> np.ndarray | None:
    try:
        poses = json.loads(payload)["poses"]
        pts = np.array([[float(p["position"]["x"]), float(p["position"]["y"])] for p in poses], dtype=float)
    except (ValueError, KeyError, TypeError):
        return None
    return pts if len(pts) and np.isfinite(pts).all() else None


def _description(payload: bytes) -> str | None:
    try:
        text = json.loads(payload)["message"]
    except (ValueError, KeyError, TypeError):
        return None
    return text.strip() if isinstance(text, str) and text.strip() else None


def display_channels(reader: EpisodeReader) -> tuple[dict[int, np.ndarray], dict[int, str]]:
    """One pass over both display channels: the recorded plans by tick index, in the `car` frame of their
    tick, and the scene descriptions by tick index (each written on the tick it changed; files older than
    1.5, and drives without a model, have none)."""
    plans: dict[int, np.ndarray] = {}
    descriptions: dict[int, str] = {}
    for _schema, channel, message in reader.raw_messages([PLAN, DESCRIPTION]):
        if channel.topic == PLAN:
            pts = _car_frame_points(message.data)
            if pts is not None:
                plans[message.sequence] = pts
        else:
            text = _description(message.data)
            if text is not None:
                descriptions[message.sequence] = text
    return plans, descriptions


def car_frame_plans(reader: EpisodeReader) -> dict[int, np.ndarray]:
    """The recorded plans by tick index, in the `car` frame of their tick."""
    return display_channels(reader)[0]


def recorded_descriptions(reader: EpisodeReader) -> dict[int, str]:
    """The scene descriptions by tick index."""
    return display_channels(reader)[1]


def place(ego, pts: np.ndarray) -> np.ndarray | None:
    """A car-frame plan in the world frame, with the tick's EKF estimate; None without a pose estimate."""
    if ego is None or not (math.isfinite(ego.x) and math.isfinite(ego.y) and math.isfinite(ego.yaw)):
        return None
    return ego.pose.transform_points(pts)


def recorded_plans(reader: EpisodeReader, every_s: float = 0.0) -> list[RecordedPlan]:
    """Each recorded plan (with `every_s` > 0: the first one, then one at least every_s later), placed
    with the EKF pose of its tick; ticks without a pose estimate have none."""
    local = car_frame_plans(reader)
    if not local:
        return []
    out: list[RecordedPlan] = []
    next_t = -math.inf
    for msg in reader.messages(codec.EGO):
        pts = local.get(msg.tick)
        world = place(msg.value, pts) if pts is not None and msg.t >= next_t else None
        if world is None:
            continue
        out.append(RecordedPlan(msg.tick, float(msg.t), world))
        if every_s > 0:
            next_t = msg.t + every_s
    return out

