"""Topics, JSON schemas and the JSON encoding of every message a recording holds.

Messages are JSON (what Foxglove renders without plugins) described by JSON Schema. Every message has
a Foxglove-style `timestamp` {sec, nsec} for the panels and the exact float `t` for our round trip.
JSON has no inf/nan: a non-finite float is written as null (ultrasonic: null = no echo = inf; elsewhere
null reads back as nan). Camera frames use Foxglove's own `foxglove.CompressedImage` schema (JPEG,
base64 `data`), so the Image panel shows them as they are.
"""
from __future__ import annotations

import base64
import binascii
import json
import math
import re
from typing import Any, Callable

import cv2
import numpy as np
import orjson

from parkpilot.recording.records import CompressedFrame, KeyEvent, TickStamp
from parkpilot.types import (CameraFrame, CanFrame, Command, EgoState, ExpertPlan, Gear, GearSample, GnssSample,
                             ImuSample, PedalSample, SteeringSample, UltrasonicSample, VehicleTruth,
                             WheelSpeedSample)

# --- topics -------------------------------------------------------------------------------------

TICK = "/tick"
IMU = "/sensors/imu"
WHEEL_SPEED = "/sensors/wheel_speed"
STEERING = "/sensors/steering"
PEDALS = "/sensors/pedals"
GEAR = "/sensors/gear"
GNSS = "/sensors/gnss"
ULTRASONIC = "/sensors/ultrasonic"
CAMERA_PREFIX = "/camera/"
EGO = "/estimation/ego_state"
COMMAND_PREFIX = "/command/"
FINAL_COMMAND = "/command/final"
MODE = "/supervisor/mode"
SUPERVISOR_EVENTS = "/supervisor/events"   # schema 1.1: mode changes, refusals, takeovers, with reasons
KEYS = "/input/keys"
GROUND_TRUTH = "/ground_truth/vehicle"   # simulator truth: labels/metrics only, never a driver input
CAN_FRAMES = "/can/frames"               # schema 1.2: a CAN car's raw frames, rx and tx (decoded streams too)
EXPERT_PLAN = "/planning/expert_plan"    # schema 1.4: the expert's timed plan + the tick's perturbation

# SensorBundle list field -> topic
SENSOR_TOPICS = {"imu": IMU, "wheel_speed": WHEEL_SPEED, "steering": STEERING, "pedals": PEDALS,
                 "gear": GEAR, "gnss": GNSS, "ultrasonic": ULTRASONIC}

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def camera_topic(name: str) -> str:
    if not _NAME.match(name):
        raise ValueError(f"camera name {name!r} must be letters, digits, '_' or '-'")
    return CAMERA_PREFIX + name


def command_topic(driver: str) -> str:
    if not _NAME.match(driver) or driver == "final":
        raise ValueError(f"driver name {driver!r} must be letters, digits, '_' or '-' and not 'final'")
    return COMMAND_PREFIX + driver


# --- JSON helpers -------------------------------------------------------------------------------

def to_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"recording times must be finite and >= 0 s (monotonic clock), got {t!r}")
    return round(t * 1e9)


def stamp(t: float) -> dict[str, int]:
    ns = to_ns(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(values) -> list[float | None]:
    """`[_num(v) for v in values]` for an array, without a Python call per element (the same floats)."""
    a = np.asarray(values, float).ravel()
    out = a.tolist()
    if np.count_nonzero(np.isfinite(a)) < a.size:
        out = [v if math.isfinite(v) else None for v in out]
    return out


def round_nums(values, digits: int) -> list[float | None]:
    """`[_num(round(v, digits)) for v in values]`, vectorized, bit for bit.

    Python's round(v, d) is the double nearest the decimal rounding (half to even) of v's exact binary
    value. np.rint(v * 10**d) / 10**d is the same wherever the product's own rounding cannot have moved
    it across (or onto) a half: the division is correctly rounded, like round()'s final conversion, and
    rint rounds half to even. The few elements that lie within a few ulps of a half, or are too large for
    the product to be exact enough, are rounded by round() itself."""
    a = np.asarray(values, float).ravel()
    scale = 10.0 ** digits
    with np.errstate(over="ignore", invalid="ignore"):
        y = a * scale
        r = np.rint(y)
        ay = np.abs(y)
        # more than 8 ulps of y from a half (|y| / 2**49 is at least that), and small enough
        sure = (np.abs(np.abs(y - r) - 0.5) > ay * 2.0 ** -49) & (ay < 2.0 ** 50)
    out = (r / scale).tolist()
    if np.count_nonzero(sure) < a.size:          # (several times quicker than sure.all() on short arrays)
        for i in np.flatnonzero(~sure).tolist():
            v = float(a[i])
            out[i] = round(v, digits) if math.isfinite(v) else None
    return out


def _f(v: Any, missing: float = math.nan) -> float:
    return missing if v is None else float(v)


def _vec3(v) -> dict[str, float | None]:
    return {"x": _num(v[0]), "y": _num(v[1]), "z": _num(v[2])}


def _unvec3(d: dict) -> tuple[float, float, float]:
    return (_f(d["x"]), _f(d["y"]), _f(d["z"]))


def _float_subclass(value: Any) -> float:
    # what json.dumps also takes (numpy.float64 is a float); orjson asks about anything else
    if isinstance(value, float):
        return float(value)
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def dumps(payload: dict) -> bytes:
    """Compact JSON, UTF-8. orjson is several times faster than json.dumps (which was the largest part of
    recording a tick) and writes the same document but for the spelling of floats below 1e-4 (0.0000123
    or 1.23e-7 where json writes 1.23e-05; either is the shortest repr that parses back to the same
    float) and of non-ASCII text (UTF-8 instead of \\u escapes)."""
    data = orjson.dumps(payload, default=_float_subclass)
    # orjson writes inf/nan as null where json.dumps(allow_nan=False) refuses them: a stray one must fail
    # here, not read back as a value we never had. Without a null in the output there was none; with one
    # (a real None, or text that contains it), json.dumps decides.
    if b"null" in data:
        json.dumps(payload, allow_nan=False)
    return data


# --- images -------------------------------------------------------------------------------------

def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError("camera image must be a uint8 (H, W, 3) BGR or (H, W) array")
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_image(data: bytes, name: str) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"camera {name!r}: image data does not decode")
    return image


# --- encoders (typed record -> JSON payload) ----------------------------------------------------

def encode_tick(s: TickStamp) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "index": s.index,
            "bundle_t": None if s.bundle_t is None else float(s.bundle_t)}


def encode_imu(s: ImuSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "accel": _vec3(s.accel), "gyro": _vec3(s.gyro)}


def encode_wheel_speed(s: WheelSpeedSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "speed": _num(s.speed)}


def encode_steering(s: SteeringSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "steering_wheel_angle": _num(s.steering_wheel_angle)}


def encode_pedals(s: PedalSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "throttle": _num(s.throttle), "brake": _num(s.brake)}


def encode_gear(s: GearSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "gear": Gear(s.gear).value}


def encode_gnss(s: GnssSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "x": _num(s.x), "y": _num(s.y), "yaw": _num(s.yaw),
            "sigma_xy": _num(s.sigma_xy), "sigma_yaw": _num(s.sigma_yaw)}


def encode_ultrasonic(s: UltrasonicSample) -> dict:
    return {"timestamp": stamp(s.t), "t": s.t, "ranges": [_num(r) for r in s.ranges]}


def encode_camera(frame: CameraFrame, jpeg: bytes) -> dict:
    # the four foxglove.CompressedImage fields, plus our exact `t`
    return {"timestamp": stamp(frame.t), "frame_id": frame.name, "format": "jpeg",
            "data": base64.b64encode(jpeg).decode("ascii"), "t": frame.t}


def encode_ego(e: EgoState) -> dict:
    # flat row-major: Foxglove's JSON-schema support has no arrays of arrays
    cov = np.atleast_2d(np.asarray(e.cov, float)) if e.cov is not None else np.zeros((0, 0))
    return {"timestamp": stamp(e.t), "t": e.t, "x": _num(e.x), "y": _num(e.y), "yaw": _num(e.yaw),
            "v": _num(e.v), "yaw_rate": _num(e.yaw_rate), "accel": _num(e.accel),
            "steering_wheel_angle": _num(e.steering_wheel_angle), "wheel_angle": _num(e.wheel_angle),
            "throttle": _num(e.throttle), "brake": _num(e.brake), "gear": Gear(e.gear).value,
            "cov": _nums(cov), "cov_shape": list(cov.shape) if e.cov is not None
            else [], "cov_labels": [str(s) for s in e.cov_labels]}


def encode_command(c: Command, t: float) -> dict:
    return {"timestamp": stamp(t), "t": t, "steering_wheel_angle": _num(c.steering_wheel_angle),
            "throttle": _num(c.throttle), "brake": _num(c.brake), "gear": Gear(c.gear).value}


def encode_mode(mode: str, t: float) -> dict:
    return {"timestamp": stamp(t), "t": t, "mode": str(mode)}


def encode_supervisor_event(e: dict) -> dict:
    """A SupervisorEvent.to_dict(): {t, kind, from, to, reasons}."""
    t = float(e["t"])
    return {"timestamp": stamp(t), "t": t, "kind": str(e["kind"]), "from": str(e["from"]),
            "to": str(e["to"]), "reasons": [str(r) for r in e.get("reasons", ())]}


def encode_key(k: KeyEvent) -> dict:
    return {"timestamp": stamp(k.t), "t": k.t, "key": str(k.key), "down": bool(k.down)}


def encode_can_frame(f: CanFrame) -> dict:
    # `timestamp` (and the log time) cannot go below 0: a frame queued before the vehicle opened keeps
    # its exact (negative) `t` only
    return {"timestamp": stamp(max(f.t, 0.0)), "t": f.t, "id": f.arbitration_id, "extended": f.is_extended_id,
            "remote": f.is_remote_frame, "error": f.is_error_frame, "dlc": f.dlc, "data": bytes(f.data).hex(),
            "direction": "rx" if f.is_rx else "tx"}


def encode_truth(v: VehicleTruth) -> dict:
    return {"timestamp": stamp(v.t), "t": v.t, "x": _num(v.x), "y": _num(v.y), "yaw": _num(v.yaw),
            "v": _num(v.v), "yaw_rate": _num(v.yaw_rate), "accel": _num(v.accel),
            "wheel_angle": _num(v.wheel_angle), "steering_wheel_angle": _num(v.steering_wheel_angle),
            "throttle": _num(v.throttle), "brake": _num(v.brake), "gear": Gear(v.gear).value}


def encode_expert_plan(p: ExpertPlan) -> dict:
    # flat x and y lists (Foxglove: no arrays of arrays), rounded to the millimetre: 50 Hz x 80 points
    pts = np.asarray(p.points, float).reshape(-1, 2)
    xy = round_nums(pts.T, 3)            # x then y, rounded in one pass
    return {"timestamp": stamp(p.t), "t": p.t, "step_s": float(p.step_s),
            "x": xy[:len(pts)], "y": xy[len(pts):],
            "perturbed": bool(p.perturbed), "steer_offset": _num(p.steer_offset),
            "pedal_offset": _num(p.pedal_offset)}


def _decode_expert_plan(d: dict) -> ExpertPlan:
    x, y = d["x"], d["y"]
    if len(x) != len(y):
        raise ValueError(f"x has {len(x)} points, y {len(y)}")
    pts = np.array([[_f(a), _f(b)] for a, b in zip(x, y)], float).reshape(-1, 2)
    return ExpertPlan(float(d["t"]), float(d["step_s"]), pts, bool(d["perturbed"]), _f(d["steer_offset"]),
                      _f(d["pedal_offset"]))


# --- decoders (JSON payload -> typed record) ----------------------------------------------------

def _decode_camera(d: dict, decode_images: bool):
    data = base64.b64decode(d["data"], validate=True)
    frame = CompressedFrame(float(d["t"]), str(d["frame_id"]), str(d["format"]), data)
    return frame.decode() if decode_images else frame


def _decode_ego(d: dict) -> EgoState:
    shape = d["cov_shape"]
    cov = np.array([_f(v) for v in d["cov"]], float).reshape(shape) if shape else None
    return EgoState(t=float(d["t"]), x=_f(d["x"]), y=_f(d["y"]), yaw=_f(d["yaw"]), v=_f(d["v"]),
                    yaw_rate=_f(d["yaw_rate"]), accel=_f(d["accel"]),
                    steering_wheel_angle=_f(d["steering_wheel_angle"]), wheel_angle=_f(d["wheel_angle"]),
                    throttle=_f(d["throttle"]), brake=_f(d["brake"]), gear=Gear(d["gear"]), cov=cov,
                    cov_labels=tuple(str(s) for s in d["cov_labels"]))


_DECODERS: dict[str, Callable[[dict], Any]] = {
    "parkpilot.Tick": lambda d: TickStamp(float(d["t"]), int(d["index"]),
                                          None if d["bundle_t"] is None else float(d["bundle_t"])),
    "parkpilot.ImuSample": lambda d: ImuSample(float(d["t"]), _unvec3(d["accel"]), _unvec3(d["gyro"])),
    "parkpilot.WheelSpeedSample": lambda d: WheelSpeedSample(float(d["t"]), _f(d["speed"])),
    "parkpilot.SteeringSample": lambda d: SteeringSample(float(d["t"]), _f(d["steering_wheel_angle"])),
    "parkpilot.PedalSample": lambda d: PedalSample(float(d["t"]), _f(d["throttle"]), _f(d["brake"])),
    "parkpilot.GearSample": lambda d: GearSample(float(d["t"]), Gear(d["gear"])),
    "parkpilot.GnssSample": lambda d: GnssSample(float(d["t"]), _f(d["x"]), _f(d["y"]), _f(d["yaw"]),
                                                 _f(d["sigma_xy"]), _f(d["sigma_yaw"])),
    "parkpilot.UltrasonicSample": lambda d: UltrasonicSample(
        float(d["t"]), tuple(_f(r, missing=math.inf) for r in d["ranges"])),
    "parkpilot.EgoState": _decode_ego,
    "parkpilot.Command": lambda d: Command(_f(d["steering_wheel_angle"]), _f(d["throttle"]),
                                           _f(d["brake"]), Gear(d["gear"])),
    "parkpilot.SupervisorMode": lambda d: str(d["mode"]),
    "parkpilot.SupervisorEvent": lambda d: {"t": float(d["t"]), "kind": str(d["kind"]), "from": str(d["from"]),
                                            "to": str(d["to"]), "reasons": [str(r) for r in d["reasons"]]},
    "parkpilot.KeyEvent": lambda d: KeyEvent(float(d["t"]), str(d["key"]), bool(d["down"])),
    "parkpilot.CanFrame": lambda d: CanFrame(float(d["t"]), int(d["id"]), bytes.fromhex(d["data"]), int(d["dlc"]),
                                             {"rx": True, "tx": False}[d["direction"]], bool(d["extended"]),
                                             bool(d["error"]), bool(d["remote"])),
    "parkpilot.VehicleTruth": lambda d: VehicleTruth(
        float(d["t"]), _f(d["x"]), _f(d["y"]), _f(d["yaw"]), _f(d["v"]), _f(d["yaw_rate"]),
        _f(d["accel"]), _f(d["wheel_angle"]), _f(d["steering_wheel_angle"]), _f(d["throttle"]),
        _f(d["brake"]), Gear(d["gear"])),
    "parkpilot.ExpertPlan": _decode_expert_plan,
}
IMAGE_SCHEMA = "foxglove.CompressedImage"


def decode(schema_name: str, data: bytes, *, decode_images: bool = True) -> tuple[float, Any]:
    """(t, typed record) for one message. Raises ValueError/KeyError/TypeError on a malformed payload
    and LookupError on a schema this version does not know (callers turn both into RecordingError)."""
    payload = json.loads(data)
    if not isinstance(payload, dict):
        raise ValueError("message is not a JSON object")
    if schema_name == IMAGE_SCHEMA:
        return float(payload["t"]), _decode_camera(payload, decode_images)
    try:
        decoder = _DECODERS[schema_name]
    except KeyError:
        raise LookupError(schema_name) from None
    return float(payload["t"]), decoder(payload)


def known_schema(name: str) -> bool:
    return name == IMAGE_SCHEMA or name in _DECODERS


# --- JSON Schemas (what Foxglove uses to show fields, and documentation of the payloads) ---------

_TIME = {"type": "object", "title": "time", "description": "Foxglove timestamp of the record",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_T = {"type": "number", "description": "time of validity, monotonic seconds (exact float)"}
# Nullable numbers. Foxglove's JSON-schema reader (mcap-support parseJsonSchema) takes one "type"
# string per field and rejects ["number", "null"]; a JSON-Schema validator must still learn that null
# is allowed. Both are served by draft-07 semantics (declared in "$schema"): a "$ref" overrides its
# sibling keywords, so validators check the referenced definition (number or null, with the meaning
# of null), while Foxglove, which ignores "$ref", reads the sibling "type": "number".
JSON_SCHEMA_DIALECT = "http://json-schema.org/draft-07/schema#"
_NULLABLE_DEFS = {
    "number_or_null": {"type": ["number", "null"],
                       "description": "null: the value was not finite (unknown)"},
    "range_or_null": {"type": ["number", "null"],
                      "description": "null: no echo (nothing within the sensor's range; reads as inf)"},
    "pose_or_null": {"type": ["number", "null"],
                     "description": "null: no estimate yet (before the estimator's first fix; reads as nan)"},
    "time_or_null": {"type": ["number", "null"], "description": "null: this tick had no sensor bundle"},
}


def _nullable(kind: str, description: str) -> dict:
    return {"type": "number", "$ref": f"#/definitions/{kind}", "description": description}


_NUM = _nullable("number_or_null", "null where the value was not finite")
_POSE = _nullable("pose_or_null", "null before the estimator's first fix")
_VEC3 = {"type": "object", "properties": {k: _NUM for k in "xyz"}, "required": list("xyz")}
_GEAR = {"type": "string", "enum": [g.value for g in Gear]}


def _obj(name: str, description: str, **props: Any) -> dict:
    props = {"timestamp": _TIME, "t": _T, **props}
    return {"$schema": JSON_SCHEMA_DIALECT, "title": name, "description": description, "type": "object",
            "properties": props, "required": list(props), "definitions": _NULLABLE_DEFS}


_SCHEMAS: dict[str, dict] = {
    "parkpilot.Tick": _obj("parkpilot.Tick", "Written last in each tick; commits the tick's messages.",
                           index={"type": "integer", "minimum": 0},
                           bundle_t=_nullable("time_or_null", "SensorBundle.t; null: no bundle this tick")),
    "parkpilot.ImuSample": _obj("parkpilot.ImuSample", "IMU: specific force (m/s^2) and angular rate "
                                "(rad/s) in the ego frame", accel=_VEC3, gyro=_VEC3),
    "parkpilot.WheelSpeedSample": _obj("parkpilot.WheelSpeedSample", "Signed wheel speed, m/s",
                                       speed=_NUM),
    "parkpilot.SteeringSample": _obj("parkpilot.SteeringSample", "Steering-wheel angle, rad (+ left)",
                                     steering_wheel_angle=_NUM),
    "parkpilot.PedalSample": _obj("parkpilot.PedalSample", "Pedal positions in [0, 1]",
                                  throttle=_NUM, brake=_NUM),
    "parkpilot.GearSample": _obj("parkpilot.GearSample", "Engaged gear", gear=_GEAR),
    "parkpilot.GnssSample": _obj("parkpilot.GnssSample", "GNSS/INS pose of the rear-axle centre, world "
                                 "frame (m, rad) with 1-sigma accuracy", x=_NUM, y=_NUM, yaw=_NUM,
                                 sigma_xy=_NUM, sigma_yaw=_NUM),
    "parkpilot.UltrasonicSample": _obj("parkpilot.UltrasonicSample", "Ultrasonic ranges, m",
                                       ranges={"type": "array", "description": "one range per sensor, "
                                               "m; null = no echo", "items": _nullable(
                                                   "range_or_null", "m; null = no echo (infinite range)")}),
    "parkpilot.EgoState": _obj("parkpilot.EgoState", "EKF estimate the drivers act on (before the "
                               "first fix the pose x, y, yaw is null: unknown)",
                               x=_POSE, y=_POSE, yaw=_POSE, v=_NUM, yaw_rate=_NUM, accel=_NUM,
                               steering_wheel_angle=_NUM, wheel_angle=_NUM, throttle=_NUM, brake=_NUM,
                               gear=_GEAR,
                               cov={"type": "array", "items": _NUM,
                                    "description": "state covariance, flattened row-major; rows and "
                                                   "columns in cov_labels order"},
                               cov_shape={"type": "array", "items": {"type": "integer"},
                                          "description": "[n, n]; [] when the estimate had no "
                                                         "covariance"},
                               cov_labels={"type": "array", "items": {"type": "string"}}),
    "parkpilot.Command": _obj("parkpilot.Command", "A driver's command; t is the tick time",
                              steering_wheel_angle=_NUM, throttle=_NUM, brake=_NUM, gear=_GEAR),
    "parkpilot.SupervisorMode": _obj("parkpilot.SupervisorMode", "Supervisor mode this tick",
                                     mode={"type": "string"}),
    "parkpilot.SupervisorEvent": _obj(
        "parkpilot.SupervisorEvent", "A supervisor event (schema 1.1): a mode change, a refused engage "
        "request, a takeover, a watchdog or emergency trigger, with its reasons",
        kind={"type": "string", "description": "engage | engage_refused | disengage | takeover | "
              "override_end | soft_stop | soft_stop_done | handback | emergency_stop | emergency_clear | fault"},
        **{"from": {"type": "string", "description": "mode before"},
           "to": {"type": "string", "description": "mode after (the same for a refusal or a fault)"}},
        reasons={"type": "array", "items": {"type": "string"}}),
    "parkpilot.KeyEvent": _obj("parkpilot.KeyEvent", "Key press/release (pygame key name)",
                               key={"type": "string"}, down={"type": "boolean"}),
    "parkpilot.VehicleTruth": _obj("parkpilot.VehicleTruth", "SIMULATOR GROUND TRUTH: for labels, "
                                   "metrics and tests only; no driver sees it",
                                   x=_NUM, y=_NUM, yaw=_NUM, v=_NUM, yaw_rate=_NUM, accel=_NUM,
                                   wheel_angle=_NUM, steering_wheel_angle=_NUM, throttle=_NUM,
                                   brake=_NUM, gear=_GEAR),
    "parkpilot.CanFrame": _obj(
        "parkpilot.CanFrame", "A raw CAN frame a CAN car received (rx) or sent (tx) (schema 1.2); t on the drive's "
        "clock, may be < 0 for a frame queued before the vehicle opened (timestamp then 0)",
        t={"type": "number", "description": "receive or send time, s (exact float)"},
        id={"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF,
            "description": "arbitration ID; for an error frame its error class (SocketCAN CAN_ERR_* bits, "
                           "0x40 bus-off)"},
        extended={"type": "boolean", "description": "29-bit ID"},
        remote={"type": "boolean", "description": "remote transmission request"},
        error={"type": "boolean", "description": "an error frame (a bus error the interface reported)"},
        dlc={"type": "integer", "minimum": 0, "maximum": 64,
             "description": "data length as python-can gives it (classic CAN: 0..8 bytes)"},
        data={"type": "string", "pattern": "^([0-9a-f]{2})*$", "description": "payload bytes, hex"},
        direction={"type": "string", "enum": ["rx", "tx"]}),
    "parkpilot.ExpertPlan": _obj(
        "parkpilot.ExpertPlan", "The scripted expert's plan from this tick's estimate, timed (schema 1.4): the "
        "rear axle at t + k*step_s, k = 1..K, in the ego frame of the estimate (x forward, y left, m); and "
        "whether this tick's command was perturbed (collect --perturb)",
        step_s={"type": "number", "description": "time between points, s"},
        x={"type": "array", "items": _NUM, "description": "ego-frame x of each point, m"},
        y={"type": "array", "items": _NUM, "description": "ego-frame y of each point, m"},
        perturbed={"type": "boolean", "description": "an offset was added to the expert's command this tick"},
        steer_offset=_nullable("number_or_null", "steering-wheel offset added, rad"),
        pedal_offset=_nullable("number_or_null", "throttle-minus-brake offset added")),
    IMAGE_SCHEMA: {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": IMAGE_SCHEMA, "description": "A compressed image", "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string", "description": "camera name"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "JPEG bytes"},
            "format": {"type": "string", "description": "image format: jpeg"},
            "t": _T,
        },
    },
}


from parkpilot.recording import foxglove as _fox  # noqa: E402  (Foxglove's scene channels, schema 1.3)

_SCHEMAS.update(_fox.SCHEMAS)


def schema_bytes(name: str) -> bytes:
    return json.dumps(_SCHEMAS[name], separators=(",", ":")).encode()


def schema_for_topic(topic: str) -> str:
    """Schema name of a topic: fixed topics by name, camera and command topics by prefix."""
    fixed = {TICK: "parkpilot.Tick", IMU: "parkpilot.ImuSample", WHEEL_SPEED: "parkpilot.WheelSpeedSample",
             STEERING: "parkpilot.SteeringSample", PEDALS: "parkpilot.PedalSample",
             GEAR: "parkpilot.GearSample", GNSS: "parkpilot.GnssSample",
             ULTRASONIC: "parkpilot.UltrasonicSample", EGO: "parkpilot.EgoState",
             MODE: "parkpilot.SupervisorMode", SUPERVISOR_EVENTS: "parkpilot.SupervisorEvent", KEYS: "parkpilot.KeyEvent",
             GROUND_TRUTH: "parkpilot.VehicleTruth", CAN_FRAMES: "parkpilot.CanFrame",
             EXPERT_PLAN: "parkpilot.ExpertPlan"}
    if topic in fixed:
        return fixed[topic]
    fox = _fox.schema_for_topic(topic)
    if fox is not None:
        return fox
    if topic.startswith(CAMERA_PREFIX):
        return IMAGE_SCHEMA
    if topic.startswith(COMMAND_PREFIX):
        return "parkpilot.Command"
    raise KeyError(topic)


# binascii.Error is a ValueError; listed so readers know base64 failures land there too. OverflowError:
# int() of an infinite number (JSON 1e999) where an integer (an index, a CAN ID) belongs
PAYLOAD_ERRORS = (ValueError, KeyError, TypeError, LookupError, binascii.Error, RecursionError, OverflowError)
