"""Deterministic synthetic episodes for tests, benchmarks and format checks (no simulator needed).

`synthetic_tick(i)` returns the write_tick arguments of tick i; it depends on i only, so a crashed
writer process and the test that checks its recovery can regenerate the same tick independently.
Rates mirror the real loop: 100 Hz ticks with IMU, wheel speed, steering, pedals, EKF state, commands
and ground truth; gear and GNSS at 10 Hz; ultrasonic at 20 Hz; cameras at 10 Hz. Camera images are
smooth renders (gradients, lane lines, blurred boxes), as real renders are, not noise.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from parkpilot.recording.metadata import EpisodeMetadata, sha256_text
from parkpilot.recording.records import KeyEvent
from parkpilot.types import (CameraFrame, Command, EgoState, Gear, GearSample, GnssSample, ImuSample,
                             PedalSample, SensorBundle, SteeringSample, UltrasonicSample, VehicleParams,
                             VehicleTruth, WheelSpeedSample)

TICK_DT = 0.01
CAMERAS = ("front", "rear", "left", "right")
COV_LABELS = ("x", "y", "yaw", "v", "yaw_rate", "accel", "wheel_angle", "gyro_bias")
SCENE_TEXT = 'name = "synthetic_lot"\n# synthetic scene used by recording tests\n[[rows]]\nslots = 10\n'


def synthetic_metadata(**overrides) -> EpisodeMetadata:
    cameras = [{"name": n, "width": 160, "height": 120, "fx": 80.0, "fy": 80.0, "cx": 80.0, "cy": 60.0,
                "x": 1.0, "y": 0.0, "z": 1.4, "yaw": k * math.pi / 2, "pitch": 0.2, "roll": 0.0}
               for k, n in enumerate(CAMERAS)]
    values = dict(scene_text=SCENE_TEXT, scene_sha256=sha256_text(SCENE_TEXT), scene_name="synthetic_lot",
                  seed=7, vehicle=VehicleParams().to_dict(), cameras=cameras,
                  target_slot={"id": 3, "row": "A", "index": 3, "x": 12.0, "y": 5.0, "yaw": 1.5708,
                               "width": 2.5, "length": 5.0, "both_directions": True},
                  driver="expert", episode_range="short", extra={"synthetic": True})
    values.update(overrides)
    return EpisodeMetadata(**values)


def synthetic_image(camera: int, t: float, width: int = 160, height: int = 120) -> np.ndarray:
    """A smooth (H, W, 3) BGR frame that changes with t, like a low-poly render of a parking lot."""
    y = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    x = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :]
    horizon = 0.45
    flat = np.zeros((height, width), np.float32)
    sky = np.stack([200 - 60 * y + flat, 170 - 40 * y + 15 * x, 140 - 20 * y + flat], axis=-1)
    ground = np.stack([90 + 40 * y + 10 * x, 90 + 40 * y + flat, 95 + 35 * y + flat], axis=-1)
    img = np.where((y < horizon)[..., None], sky, ground).astype(np.uint8)
    img = np.ascontiguousarray(img)
    shift = (t * 40.0 + camera * 17) % 40
    for k in range(-2, 8):                               # slot lines sliding past
        u = int(k * 40 + shift)
        cv2.line(img, (u, height - 1), (width // 2 + (u - width // 2) // 4, int(horizon * height)),
                 (235, 235, 235), 2, cv2.LINE_AA)
    for k in range(3):                                   # parked cars
        cx = int((k * 55 + shift * 1.5 + camera * 23) % (width + 40)) - 20
        cv2.rectangle(img, (cx, int(0.55 * height)), (cx + 30, int(0.75 * height)),
                      (60 + 50 * k, 40 + 30 * camera, 160 - 40 * k), -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def synthetic_tick(i: int, *, t0: float = 0.0, dt: float = TICK_DT, cameras=CAMERAS,
                   drivers=("keyboard", "expert"), images: bool = True) -> dict:
    """write_tick keyword arguments for tick i (depends on i only)."""
    rng = np.random.default_rng(1000 + i)
    t = t0 + i * dt
    v = 1.5 * math.sin(0.2 * t)
    yaw = 0.3 * math.sin(0.05 * t)
    x, y = 10.0 + 7.5 * (1 - math.cos(0.2 * t)), 2.0 + 0.5 * math.sin(0.1 * t)
    swa = 2.0 * math.sin(0.3 * t)
    gear = Gear.D if v >= 0 else Gear.R
    n = rng.normal
    bundle = SensorBundle(
        t=t,
        imu=[ImuSample(t, (0.3 * math.cos(0.2 * t) + n(0, 0.05), n(0, 0.05), 9.81 + n(0, 0.05)),
                       (n(0, 0.002), n(0, 0.002), 0.015 * math.cos(0.05 * t) + n(0, 0.002)))],
        wheel_speed=[WheelSpeedSample(t, v + n(0, 0.01))],
        steering=[SteeringSample(t, swa + n(0, 0.002))],
        pedals=[PedalSample(t, max(0.0, 0.2 * math.sin(0.2 * t)), max(0.0, -0.2 * math.sin(0.2 * t)))],
        gear=[GearSample(t, gear)] if i % 10 == 0 else [],
        gnss=[GnssSample(t - 0.05, x + n(0, 0.02), y + n(0, 0.02), yaw + n(0, 0.005), 0.02, 0.005)]
        if i % 10 == 0 and t >= 0.05 else [],
        ultrasonic=[UltrasonicSample(t, tuple(math.inf if (k + i // 50) % 4 == 0 else 1.0 + 0.3 * k
                                              + n(0, 0.01) for k in range(12)))] if i % 5 == 0 else [],
        cameras={name: CameraFrame(t, name, synthetic_image(k, t) if images
                                   else np.zeros((120, 160, 3), np.uint8))
                 for k, name in enumerate(cameras)} if i % 10 == 0 else {},
    )
    a = rng.normal(size=(8, 8)) * 0.01
    ego = EgoState(t=t, x=x + n(0, 0.01), y=y + n(0, 0.01), yaw=yaw, v=v, yaw_rate=0.015,
                   accel=0.3 * math.cos(0.2 * t), steering_wheel_angle=swa, wheel_angle=swa / 15.0,
                   throttle=0.1, brake=0.0, gear=gear, cov=a @ a.T + np.eye(8) * 1e-4,
                   cov_labels=COV_LABELS)
    command = Command(steering_wheel_angle=swa, throttle=max(0.0, 0.2 * math.sin(0.2 * t)),
                      brake=max(0.0, -0.2 * math.sin(0.2 * t)), gear=gear)
    truth = VehicleTruth(t, x, y, yaw, v, 0.015, 0.3 * math.cos(0.2 * t), swa / 15.0, swa,
                         command.throttle, command.brake, gear)
    keys = [KeyEvent(t, "up", i % 200 == 0)] if i % 100 == 0 else []
    return {"t": t, "bundle": bundle, "ego": ego, "commands": {d: command for d in drivers},
            "final": command, "mode": "manual" if (i // 500) % 2 == 0 else "autonomous",
            "truth": truth, "keys": keys}


def write_synthetic_episode(path, ticks: int, *, outcome: dict | None = None, finish: bool = True,
                            **tick_kwargs):
    """Record `ticks` synthetic ticks to `path`; returns the final path (or the partial path if
    finish=False, leaving the writer's file as a crash would, minus the kill)."""
    from parkpilot.recording.writer import EpisodeWriter
    writer = EpisodeWriter(path, synthetic_metadata())
    for i in range(ticks):
        writer.write_tick(**synthetic_tick(i, **tick_kwargs))
    if not finish:
        writer.close()
        return writer.partial_path
    return writer.finish(outcome if outcome is not None else {"outcome": "success",
                                                               "position_error_m": 0.12, "errors": []})
