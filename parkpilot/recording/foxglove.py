"""The channels that make Foxglove show a recording as a 3D scene (schema 1.3), in Foxglove's own message
types, JSON-encoded as every other channel is:

- `/tf` (foxglove.FrameTransforms), every tick: world -> `car` from the EKF estimate (when it has a pose),
  world -> `car_truth` from the simulator's ground truth (its own frame, so both can be shown side by side),
  and, with each camera's calibration, `car` -> the camera's optical frame (named as the camera, the
  `frame_id` of its images; OpenCV axes: x right, y down, z forward).
- `/scene/lot` (foxglove.SceneUpdate), once, in the first tick: the lot's walls, slot lines, pillars and
  islands, the parked cars and the target slot (with its label), in the world frame.
- `/calibration/NAME` (foxglove.CameraCalibration): each camera's pinhole model, with its first frame and
  then at most once a second, so the Image panel can overlay the 3D scene.
- `/planning/trajectory` (foxglove.PosesInFrame): a planned or predicted path in the `car` frame, on the
  ticks that have one.
- `/planning/description` (foxglove.Log, schema 1.5): the model's scene description, on the ticks where
  it changed (Foxglove's Log panel lists them; `replay --video` and the demo's video show the latest).

They are derived from what the tick already holds (and from the metadata), so readers of parkpilot's own
records skip them (their schemas are not parkpilot's), and older readers keep working. The JSON schemas
below describe the fields we write, with the names and meaning Foxglove's message definitions give them.
Frames: ego = rear-axle centre on the ground, x forward, y left, z up (see camera_geometry.py).
"""
from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

TF = "/tf"
SCENE = "/scene/lot"
CALIBRATION_PREFIX = "/calibration/"
PLAN = "/planning/trajectory"
DESCRIPTION = "/planning/description"

WORLD, CAR, CAR_TRUTH = "world", "car", "car_truth"
CALIBRATION_PERIOD_S = 1.0
PLAN_PERIOD_S = 0.2          # /planning/trajectory: 5 Hz at most (the policy plans at 10 Hz, the expert's
PLAN_MAX_POSES = 40          # path lives on); a long path is thinned to this many poses

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
CAMERA_CALIBRATION = "foxglove.CameraCalibration"
POSES_IN_FRAME = "foxglove.PosesInFrame"
LOG = "foxglove.Log"
LOG_INFO = 2                 # foxglove.LogLevel: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
DESCRIPTION_SOURCE = "parkpilot.policy"


def calibration_topic(camera: str) -> str:
    return CALIBRATION_PREFIX + camera


# --- small payload pieces ----------------------------------------------------------------------------

def _stamp(t: float) -> dict[str, int]:
    ns = max(round(float(t) * 1e9), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _yaw_quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def _matrix_quat(r: np.ndarray) -> dict[str, float]:
    """Unit quaternion of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(r, float).tolist()        # Python floats, so the quaternion's parts are floats too
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        w, x, y, z = (m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return {"x": x / n, "y": y / n, "z": z / n, "w": w / n}


def _color(bgr_or_rgb: Iterable[float], a: float = 1.0, *, bgr: bool = False) -> dict[str, float]:
    c = [float(v) for v in bgr_or_rgb]
    if bgr:
        c = c[::-1]
    if max(c) > 1.0:
        c = [v / 255.0 for v in c]
    return {"r": c[0], "g": c[1], "b": c[2], "a": float(a)}


def _pose(x: float, y: float, z: float, yaw: float) -> dict:
    return {"position": _vec(x, y, z), "orientation": _yaw_quat(yaw)}


def _finite(*v: float) -> bool:
    return all(math.isfinite(float(x)) for x in v)


# --- messages ------------------------------------------------------------------------------------------

def transform(t: float, parent: str, child: str, translation, rotation: dict) -> dict:
    return {"timestamp": _stamp(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": _vec(*translation), "rotation": rotation}


def pose_transform(t: float, child: str, x: float, y: float, yaw: float) -> dict | None:
    """world -> child for a planar pose; None when the pose is not finite (no estimate yet)."""
    if not _finite(x, y, yaw):
        return None
    return transform(t, WORLD, child, (x, y, 0.0), _yaw_quat(yaw))


def camera_transform(t: float, cal) -> dict:
    """car -> the camera's optical frame (named as the camera), from its calibration."""
    from parkpilot.camera_geometry import camera_rotation
    return transform(t, CAR, cal.name, (cal.x, cal.y, cal.z), _matrix_quat(camera_rotation(cal)))


def frame_transforms(transforms: list[dict]) -> dict:
    return {"transforms": transforms}


def camera_calibration(t: float, cal) -> dict:
    """foxglove.CameraCalibration of a pinhole camera without distortion (what the simulator renders;
    a real car's cameras are rectified before they are recorded)."""
    k = [cal.fx, 0.0, cal.cx, 0.0, cal.fy, cal.cy, 0.0, 0.0, 1.0]
    p = [cal.fx, 0.0, cal.cx, 0.0, 0.0, cal.fy, cal.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return {"timestamp": _stamp(t), "frame_id": cal.name, "width": int(cal.width), "height": int(cal.height),
            "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": [float(v) for v in k],
            "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "P": [float(v) for v in p]}


def poses_in_frame(t: float, points_xy, frame_id: str = CAR) -> dict:
    """A path of (x, y) points in `frame_id`, each pose heading along the path, rounded to 0.1 mm and 1e-6
    (a path of them stays small)."""
    from parkpilot.recording.codec import round_nums      # codec imports this module
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) > PLAN_MAX_POSES:
        # more points than poses: the rounded indices step by more than 1, so none repeats
        pts = pts[np.linspace(0, len(pts) - 1, PLAN_MAX_POSES).round().astype(int)]
    xy = pts.tolist()
    n = len(xy)
    yaws, yaw = [], 0.0
    for i in range(n):
        j = min(i + 1, n - 1)
        k = j - 1 if j == i else i
        dx, dy = (xy[j][0] - xy[k][0], xy[j][1] - xy[k][1]) if j != k else (0.0, 0.0)
        if dx or dy:
            yaw = math.atan2(dy, dx)          # else: the heading of the point before (or 0)
        yaws.append(0.5 * yaw)
    # rounded as round(v, 4) and round(v, 6) would, all at once; quaternion x and y are 0.0
    position = round_nums(pts.T, 4)
    quat = round_nums([math.sin(h) for h in yaws] + [math.cos(h) for h in yaws], 6)
    poses = [{"position": {"x": position[i], "y": position[n + i], "z": 0.05},
              "orientation": {"x": 0.0, "y": 0.0, "z": quat[i], "w": quat[n + i]}} for i in range(n)]
    return {"timestamp": _stamp(t), "frame_id": frame_id, "poses": poses}


def log_message(t: float, text: str, name: str = DESCRIPTION_SOURCE) -> dict:
    """A line of text at time t (foxglove.Log, level INFO); `name`: who said it."""
    return {"timestamp": _stamp(t), "level": LOG_INFO, "message": str(text), "name": name, "file": "",
            "line": 0}


# --- the lot -----------------------------------------------------------------------------------------

_WALL = (0.55, 0.55, 0.6)
_LINE = (0.95, 0.95, 0.95)
_PILLAR = (0.6, 0.6, 0.65)
_ISLAND = (0.35, 0.6, 0.3)
_TARGET = (0.1, 0.9, 0.3)


def _entity(t: float, eid: str, **parts: Any) -> dict:
    e = {"timestamp": _stamp(t), "frame_id": WORLD, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": parts.pop("metadata", []), "arrows": [], "cubes": [],
         "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": [], "models": []}
    e.update(parts)
    return e


def _box(x: float, y: float, yaw: float, length: float, width: float, height: float, color, z0: float = 0.0):
    return {"pose": _pose(x, y, z0 + 0.5 * height, yaw), "size": _vec(length, width, height), "color": color}


def _line(kind: int, pts, color, thickness: float, z: float = 0.02) -> dict:
    return {"type": kind, "pose": _pose(0.0, 0.0, 0.0, 0.0), "thickness": float(thickness),
            "scale_invariant": False, "points": [_vec(p[0], p[1], z) for p in pts], "color": color,
            "colors": [], "indices": []}


LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2


def scene_update(t: float, scene, target=None, parked: Iterable = (), label: str = "") -> dict:
    """The lot as a foxglove.SceneUpdate: one entity per kind of thing, in the world frame, kept until
    replaced (lifetime 0). `parked`: objects with x, y, yaw, length, width, height and a BGR `color`."""
    entities = []
    b = np.asarray(scene.boundary, float)
    walls = []
    for p, q in zip(b, np.roll(b, -1, axis=0)):
        d = q - p
        n = float(np.hypot(*d))
        if n > 1e-6:
            walls.append(_box(*(0.5 * (p + q)), math.atan2(d[1], d[0]), n, 0.2, float(scene.wall_height),
                              _color(_WALL, 0.6)))
    entities.append(_entity(t, "walls", cubes=walls))
    seg = []
    for s in scene.slots:
        c = s.corners()
        for i in range(4):
            seg += [c[i], c[(i + 1) % 4]]
    entities.append(_entity(t, "slot_lines", lines=[_line(LINE_LIST, seg, _color(_LINE), scene.marking_width)]
                            if seg else []))
    entities.append(_entity(t, "pillars", cubes=[_box(p.center[0], p.center[1], p.yaw, p.size[0], p.size[1],
                                                      p.height, _color(_PILLAR)) for p in scene.pillars]))
    entities.append(_entity(t, "islands", lines=[_line(LINE_LOOP, i.polygon, _color(_ISLAND), 0.15)
                                                 for i in scene.islands]))
    entities.append(_entity(t, "parked_cars", cubes=[
        _box(c.x, c.y, c.yaw, c.length, c.width, c.height, _color(c.color, bgr=True)) for c in parked]))
    if target is not None:
        label = label or f"{target.row}{target.index}"
        entities.append(_entity(
            t, "target_slot", metadata=[{"key": "slot", "value": label}, {"key": "id", "value": str(target.id)}],
            cubes=[_box(target.x, target.y, target.yaw, target.length, target.width, 0.02, _color(_TARGET, 0.35))],
            lines=[_line(LINE_LOOP, target.corners(), _color(_TARGET), 0.15, z=0.03)],
            texts=[{"pose": _pose(target.x, target.y, 1.5, 0.0), "billboard": True, "font_size": 24.0,
                    "scale_invariant": True, "color": _color(_TARGET), "text": f"target {label}"}]))
    return {"deletions": [], "entities": entities}


# --- JSON schemas ------------------------------------------------------------------------------------

_D = "http://json-schema.org/draft-07/schema#"
_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                          "nsec": {"type": "integer", "minimum": 0,
                                                                   "maximum": 999_999_999}},
         "required": ["sec", "nsec"]}
_DURATION = {"type": "object", "title": "duration", "properties": {"sec": {"type": "integer"},
                                                                  "nsec": {"type": "integer", "minimum": 0,
                                                                           "maximum": 999_999_999}}}
_NUM = {"type": "number"}
_V3 = {"title": "foxglove.Vector3", "type": "object", "properties": {k: _NUM for k in "xyz"},
       "required": list("xyz")}
_P3 = dict(_V3, title="foxglove.Point3")
_Q = {"title": "foxglove.Quaternion", "type": "object", "properties": {k: _NUM for k in "xyzw"},
      "required": list("xyzw")}
_POSE = {"title": "foxglove.Pose", "type": "object", "properties": {"position": _V3, "orientation": _Q},
         "required": ["position", "orientation"]}
_COLOR = {"title": "foxglove.Color", "type": "object",
          "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"},
          "required": list("rgba")}
_STR = {"type": "string"}


def _o(title: str, description: str, props: dict, required: bool = True) -> dict:
    d = {"title": title, "description": description, "type": "object", "properties": props}
    if required:
        d["required"] = list(props)
    return d


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


_TRANSFORM = _o("foxglove.FrameTransform", "A transform between two reference frames in 3D space",
                {"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
                 "translation": dict(_V3, description="translation of the child frame's origin in the parent"),
                 "rotation": dict(_Q, description="rotation from the child frame into the parent")})
_CUBE = _o("foxglove.CubePrimitive", "A box", {"pose": _POSE, "size": _V3, "color": _COLOR})
_LINE_SCHEMA = _o("foxglove.LinePrimitive", "A line strip, loop or list of segments",
                  {"type": {"type": "integer", "enum": [LINE_STRIP, LINE_LOOP, LINE_LIST],
                            "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
                   "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
                   "points": _arr(_P3), "color": _COLOR, "colors": _arr(_COLOR),
                   "indices": _arr({"type": "integer", "minimum": 0})})
_TEXT = _o("foxglove.TextPrimitive", "A text label",
           {"pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUM,
            "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": _STR})
_ANY_ARRAY = {"type": "array", "description": "unused by parkpilot (always empty)", "maxItems": 0}
_ENTITY = _o("foxglove.SceneEntity", "A visual element of the 3D scene",
             {"timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _DURATION,
              "frame_locked": {"type": "boolean"},
              "metadata": _arr(_o("foxglove.KeyValuePair", "key and value", {"key": _STR, "value": _STR})),
              "arrows": _ANY_ARRAY, "cubes": _arr(_CUBE), "spheres": _ANY_ARRAY, "cylinders": _ANY_ARRAY,
              "lines": _arr(_LINE_SCHEMA), "triangles": _ANY_ARRAY, "texts": _arr(_TEXT), "models": _ANY_ARRAY})
_DELETION = _o("foxglove.SceneEntityDeletion", "Removes entities",
               {"timestamp": _TIME, "type": {"type": "integer", "enum": [0, 1]}, "id": _STR})
_FLOATS = {"type": "array", "items": _NUM}

SCHEMAS: dict[str, dict] = {
    FRAME_TRANSFORMS: dict(_o(FRAME_TRANSFORMS, "Transforms of this tick: world -> car (EKF estimate), world "
                              "-> car_truth (simulator ground truth), car -> each camera (calibration)",
                              {"transforms": _arr(_TRANSFORM)}), **{"$schema": _D}),
    SCENE_UPDATE: dict(_o(SCENE_UPDATE, "The parking lot (walls, slot lines, pillars, islands, parked cars, "
                          "target slot), written once in the first tick",
                          {"deletions": _arr(_DELETION), "entities": _arr(_ENTITY)}), **{"$schema": _D}),
    CAMERA_CALIBRATION: dict(_o(CAMERA_CALIBRATION, "Pinhole calibration of a camera (frame_id: the camera's "
                                "optical frame, x right, y down, z forward)",
                                {"timestamp": _TIME, "frame_id": _STR,
                                 "width": {"type": "integer", "minimum": 0},
                                 "height": {"type": "integer", "minimum": 0}, "distortion_model": _STR,
                                 "D": _FLOATS,
                                 "K": dict(_FLOATS, minItems=9, maxItems=9, description="3x3 row-major"),
                                 "R": dict(_FLOATS, minItems=9, maxItems=9, description="3x3 row-major"),
                                 "P": dict(_FLOATS, minItems=12, maxItems=12, description="3x4 row-major")}),
                             **{"$schema": _D}),
    POSES_IN_FRAME: dict(_o(POSES_IN_FRAME, "A planned or predicted path in the car frame at the time of "
                            "planning", {"timestamp": _TIME, "frame_id": _STR, "poses": _arr(_POSE)}),
                         **{"$schema": _D}),
    LOG: dict(_o(LOG, "A line of text: the model's scene description",
                 {"timestamp": _TIME, "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5],
                                                "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, "
                                                               "5 FATAL"},
                  "message": _STR, "name": dict(_STR, description="who wrote it"), "file": _STR,
                  "line": {"type": "integer", "minimum": 0}}), **{"$schema": _D}),
}


def schema_for_topic(topic: str) -> str | None:
    if topic == TF:
        return FRAME_TRANSFORMS
    if topic == SCENE:
        return SCENE_UPDATE
    if topic == PLAN:
        return POSES_IN_FRAME
    if topic == DESCRIPTION:
        return LOG
    if topic.startswith(CALIBRATION_PREFIX):
        return CAMERA_CALIBRATION
    return None
