"""Cameras of the real car: OpenCV VideoCapture sources (a device index or a file/stream URL) with their
calibration from a TOML file. Each camera is read on its own thread (VideoCapture.read blocks for a
frame period) and `grab()` hands out, without blocking, the newest frame of each camera that arrived
since the last grab: the control tick never waits for a camera.

Calibration file (one [[camera]] table per camera; the ego frame has its origin at the rear-axle centre,
x forward, y left, z up; angles in degrees here, radians in CameraCalibration):

    [[camera]]
    name = "front"            # names the recording's /camera/<name> channel
    source = 0                # device index, or "front.mp4", or an RTSP/GStreamer URL
    width = 640               # the calibrated image size; frames of another size are resized
    height = 480
    fx = 320.0                # pinhole intrinsics, px
    fy = 320.0
    cx = 320.0
    cy = 240.0
    x = 3.7                   # mounting position, m
    y = 0.0
    z = 0.6
    yaw_deg = 0.0             # 0 looks forward, 90 left
    pitch_deg = 10.0          # + looks down
    roll_deg = 0.0
    rate_hz = 10.0            # frames handed out at most this often
"""
from __future__ import annotations

import math
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from parkpilot.errors import ConfigError
from parkpilot.types import CameraCalibration, CameraFrame

_NUM = ("width", "height", "fx", "fy", "cx", "cy", "x", "y", "z")


@dataclass(frozen=True)
class CameraSpec:
    calibration: CameraCalibration
    source: int | str
    rate_hz: float = 10.0


def load_camera_file(path: str | Path) -> list[CameraSpec]:
    path = Path(path)
    try:
        d = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read the camera file ({exc})", source=str(path)) from None
    cams = d.get("camera")
    if not isinstance(cams, list) or not cams:
        raise ConfigError("expected one or more [[camera]] tables", source=str(path), field="camera")
    out, names = [], set()
    for i, c in enumerate(cams):
        where = f"camera[{i}]"
        try:
            vals = {k: float(c[k]) for k in _NUM}
            name = str(c["name"])
            source = c["source"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"missing or non-numeric entry {exc}", source=str(path), field=where) from None
        if not all(math.isfinite(v) for v in vals.values()) or vals["width"] < 1 or vals["height"] < 1 \
                or vals["fx"] <= 0 or vals["fy"] <= 0:
            raise ConfigError("size and focal lengths must be positive and finite", source=str(path), field=where)
        if name in names:
            raise ConfigError(f"duplicate camera name {name!r}", source=str(path), field=where)
        if not isinstance(source, (int, str)) or isinstance(source, bool):
            raise ConfigError("source must be a device index or a path/URL", source=str(path), field=where)
        if isinstance(source, str) and "://" not in source and not source.isdigit():
            p = Path(source)
            source = str(p if p.is_absolute() else (path.parent / p))
        names.add(name)
        cal = CameraCalibration(name=name, width=int(vals["width"]), height=int(vals["height"]),
                                fx=vals["fx"], fy=vals["fy"], cx=vals["cx"], cy=vals["cy"],
                                x=vals["x"], y=vals["y"], z=vals["z"],
                                yaw=math.radians(float(c.get("yaw_deg", 0.0))),
                                pitch=math.radians(float(c.get("pitch_deg", 0.0))),
                                roll=math.radians(float(c.get("roll_deg", 0.0))))
        out.append(CameraSpec(cal, int(source) if isinstance(source, str) and source.isdigit() else source,
                              float(c.get("rate_hz", 10.0))))
    return out


class _Reader(threading.Thread):
    def __init__(self, spec: CameraSpec, clock):
        super().__init__(name=f"camera-{spec.calibration.name}", daemon=True)
        import cv2
        self.spec, self.clock = spec, clock
        self.cap = cv2.VideoCapture(spec.source)
        if not self.cap.isOpened():
            raise ConfigError(f"cannot open camera source {spec.source!r}", field=spec.calibration.name)
        fps = self.cap.get(cv2.CAP_PROP_FPS)
        self.file_period = 1.0 / fps if isinstance(spec.source, str) and fps and fps > 0 else 0.0
        self.lock = threading.Lock()
        self.latest: tuple[float, np.ndarray] | None = None
        self.stop_flag = threading.Event()
        self.failed = False

    def run(self) -> None:
        import cv2
        c = self.spec.calibration
        while not self.stop_flag.is_set():
            ok, img = self.cap.read()
            if not ok:
                self.failed = True
                break
            t = self.clock()
            if img.shape[1] != c.width or img.shape[0] != c.height:
                img = cv2.resize(img, (c.width, c.height), interpolation=cv2.INTER_AREA)
            with self.lock:
                self.latest = (t, img)
            if self.file_period:
                time.sleep(self.file_period)       # a file plays at its own frame rate
        self.cap.release()


class CameraSource:
    def __init__(self, specs: list[CameraSpec], clock=None):
        self.specs = specs
        self.calibrations = [s.calibration for s in specs]
        self._clock = clock or time.monotonic      # clock: times in the vehicle's time base
        self._t0 = 0.0 if clock is not None else self._clock()
        self._readers = [_Reader(s, self._rel) for s in specs]
        self._last: dict[str, float] = {}
        for r in self._readers:
            r.start()

    def _rel(self) -> float:
        return self._clock() - self._t0

    @classmethod
    def from_toml(cls, path: str | Path, clock=None) -> "CameraSource":
        return cls(load_camera_file(path), clock)

    def grab(self, t: float | None = None) -> dict[str, CameraFrame]:
        """Newest frame of each camera not handed out yet (at most rate_hz). Times: seconds since open."""
        out = {}
        for r in self._readers:
            with r.lock:
                latest = r.latest
            if latest is None:
                continue
            name = r.spec.calibration.name
            ts, img = latest
            last = self._last.get(name)
            if last is not None and (ts <= last or ts - last < 1.0 / r.spec.rate_hz - 1e-3):
                continue
            self._last[name] = ts
            out[name] = CameraFrame(ts, name, img)
        return out

    @property
    def failed(self) -> list[str]:
        return [r.spec.calibration.name for r in self._readers if r.failed]

    def close(self) -> None:
        for r in self._readers:
            r.stop_flag.set()
        for r in self._readers:
            r.join(timeout=1.0)
