"""Scene-description labels for the language branch (the paper's prompts): six fields, each from a
fixed vocabulary, written in one fixed, parseable answer format:

    location: lot; congestion: medium; manoeuvre: reverse; target: B07; bearing: rear_left; distance: near

`PROMPT` asks for all of them; `format_answer` / `parse_answer` convert between dicts and that text
(parsing is tolerant: any order, case, spacing, `;`/`,`/newline separators, `maneuver` spelling; a
missing or unknown value is None); `encode_fields` gives the class indices (-1 = unknown) the dataset
stores as `desc`; `field_accuracy` scores generated answers per field.

How the labels are made (`label_frames`), from the vehicle centre pose — ground truth in simulator
recordings (a label maker's privilege), else the smoothed EKF estimate (the episode is then flagged
`labels_from = "estimate"`):

- location: `entrance` within ENTRANCE_MARGIN_M of an entrance's opening (its half width + margin
  around its position), else `lot` inside the lot boundary, else `road`.
- congestion: parked cars whose centre lies within CONGESTION_RADIUS_M (10 m) of the car's centre:
  `low` <= 3, `medium` 4-7, `high` >= 8 (on the default lot at 60 % occupancy a car in an aisle has
  about 3-12 of them).
- manoeuvre: the motion over the next MANOEUVRE_HORIZON_S (2 s), rules in this order:
  `stop` if the path is shorter than STOP_PATH_M (0.3 m: below ~0.15 m/s on average);
  `reverse` if more of the path is driven backwards than forwards;
  `turn_left` / `turn_right` if the heading changes by at least TURN_DEG (15 deg);
  `change_lane_left` / `_right` if the end point lies at least LANE_CHANGE_M (0.8 m) to the side of the
  arc that the heading change alone explains (a constant-curvature arc with heading change d ends at
  lateral offset chord * sin(d / 2); a lane change is the residual beyond it);
  otherwise `forward`.
- target: the target slot's label, row name + two-digit index from 0 (`B07`); unambiguous while row
  names are letters (every shipped scene). parse_answer reads `b7`, `B 07` or `B-07` as `B07`.
- bearing: direction of the target slot's centre seen from the car (centre, heading), in eight 45-deg
  sectors centred on front, front_left, left, ... front_right.
- distance: car centre to slot centre: `near` < 10 m, `mid` < 30 m, else `far`.
"""
from __future__ import annotations

import math
import re
from typing import Iterable, Mapping, Sequence

import numpy as np

FIELDS = ("location", "congestion", "manoeuvre", "target", "bearing", "distance")

LOCATIONS = ("road", "entrance", "lot")
CONGESTION = ("low", "medium", "high")
MANOEUVRES = ("forward", "turn_left", "turn_right", "change_lane_left", "change_lane_right", "reverse",
              "stop")
BEARINGS = ("front", "front_left", "left", "rear_left", "rear", "rear_right", "right", "front_right")
DISTANCES = ("near", "mid", "far")
# Target: a fixed vocabulary too, so a class index means the same slot name in every scene: rows A-Z,
# indices 00-99 ("A00" = 0 ... "Z99" = 2599). Labels outside it (other row names) encode as -1.
TARGETS = tuple(f"{chr(65 + r)}{i:02d}" for r in range(26) for i in range(100))

VOCAB: dict[str, tuple[str, ...]] = {"location": LOCATIONS, "congestion": CONGESTION,
                                     "manoeuvre": MANOEUVRES, "target": TARGETS, "bearing": BEARINGS,
                                     "distance": DISTANCES}
_INDEX = {f: {v: i for i, v in enumerate(vocab)} for f, vocab in VOCAB.items()}
UNKNOWN = "unknown"          # written for a None value so every answer has all six fields

# The one prompt (the language model's default, LanguageConfig.prompt): short, since every planning step
# runs it through the language model; the answer format is fixed by format_answer, not by the prompt.
PROMPT = ("Describe the parking scene: location, congestion, manoeuvre, target slot, its bearing and "
          "distance.")

# --- thresholds (documented in the module docstring; part of the index cache key) -----------------
ENTRANCE_MARGIN_M = 3.0
CONGESTION_RADIUS_M = 10.0
CONGESTION_MEDIUM_MIN = 4
CONGESTION_HIGH_MIN = 8
MANOEUVRE_HORIZON_S = 2.0
MANOEUVRE_STEP_S = 0.1
STOP_PATH_M = 0.3
TURN_DEG = 15.0
LANE_CHANGE_M = 0.8
NEAR_M = 10.0
MID_M = 30.0
NEAR_PARKED_M = 1.5          # contract: ego footprint within 1.5 m of a parked car

SETTINGS = {k: v for k, v in globals().items() if k.isupper() and isinstance(v, (int, float))}


# --- text ----------------------------------------------------------------------------------------

def format_answer(fields: Mapping[str, str | None]) -> str:
    """The answer text: all six fields in FIELDS order; None/missing -> `unknown`. A value outside a
    field's vocabulary is a ValueError (target: any label without spaces or separators)."""
    parts = []
    for name in FIELDS:
        value = fields.get(name)
        if value is None:
            value = UNKNOWN
        elif name == "target":
            if not _TARGET_OK.match(value) or value.lower() == UNKNOWN:
                raise ValueError(f"target label {value!r} must be letters, digits, '-' or '_'")
        elif value not in _INDEX[name]:
            raise ValueError(f"{name}: {value!r} is not one of {', '.join(VOCAB[name])}")
        parts.append(f"{name}: {value}")
    return "; ".join(parts)


_TARGET_OK = re.compile(r"^[A-Za-z0-9_\-]+$")
_ALIASES = {"maneuver": "manoeuvre", "manoeuver": "manoeuvre", "maneuvre": "manoeuvre",
            "manouvre": "manoeuvre", "action": "manoeuvre", "slot": "target", "direction": "bearing",
            "congestion_level": "congestion", "traffic": "congestion", "place": "location"}
_PAIR = re.compile(r"([A-Za-z_][A-Za-z_ ]*?)\s*[:=]\s*([^;,\n]*)")
_TARGET_CANON = re.compile(r"^([A-Za-z]+)[\s_\-]*0*(\d+)$")


def _norm_value(name: str, raw: str) -> str | None:
    raw = raw.strip().strip(".\"'`").strip()
    if name == "target":
        token = raw.replace(" ", "")
        m = _TARGET_CANON.match(token)
        if m:
            return f"{m.group(1).upper()}{int(m.group(2)):02d}"
        return token if token and _TARGET_OK.match(token) and token.lower() != UNKNOWN else None
    value = re.sub(r"[\s\-]+", "_", raw.lower())
    return value if value in _INDEX[name] else None


def parse_answer(text: str) -> dict[str, str | None]:
    """Fields from an answer text; a missing, `unknown` or out-of-vocabulary value is None. The first
    occurrence of a field wins."""
    out: dict[str, str | None] = {name: None for name in FIELDS}
    seen: set[str] = set()
    for key, value in _PAIR.findall(text or ""):
        name = re.sub(r"\s+", "_", key.strip().lower())
        name = _ALIASES.get(name, name)
        if name in out and name not in seen:
            seen.add(name)
            out[name] = _norm_value(name, value)
    return out


def example_answers() -> list[str]:
    """Answers that together use every value of every field (each TARGETS label once), e.g. to train
    a tokenizer before any recording is at hand."""
    others = [f for f in FIELDS if f != "target"]
    return [format_answer({"target": target, **{f: VOCAB[f][(k + j) % len(VOCAB[f])]
                                                for j, f in enumerate(others)}})
            for k, target in enumerate(TARGETS)]


def encode_fields(fields: Mapping[str, str | None]) -> np.ndarray:
    """(len(FIELDS),) int64 class indices into VOCAB[field]; -1 for None or a label outside it."""
    return np.array([_INDEX[name].get(fields.get(name), -1) if fields.get(name) is not None else -1
                     for name in FIELDS], np.int64)


def decode_fields(codes: Sequence[int], target: str | None = None) -> dict[str, str | None]:
    """Inverse of encode_fields; `target` overrides the target field (labels outside TARGETS)."""
    out = {name: (VOCAB[name][int(c)] if 0 <= int(c) < len(VOCAB[name]) else None)
           for name, c in zip(FIELDS, codes)}
    if target is not None:
        out["target"] = target
    return out


def field_accuracy(pred_texts: Iterable[str], true_dicts: Iterable[Mapping[str, str | None]]
                   ) -> dict[str, float]:
    """Per-field accuracy of generated answers (parsed with parse_answer) against the true fields,
    counting only samples whose true value is known (nan if none is); `all`: share of samples with
    every known field right; `n`: the number of samples."""
    preds = [parse_answer(t) for t in pred_texts]
    trues = list(true_dicts)
    if len(preds) != len(trues):
        raise ValueError(f"{len(preds)} predictions for {len(trues)} labels")
    result: dict[str, float] = {}
    for name in FIELDS:
        pairs = [(p[name], t.get(name)) for p, t in zip(preds, trues) if t.get(name) is not None]
        result[name] = float(np.mean([p == t for p, t in pairs])) if pairs else math.nan
    alls = [all(p[n] == t.get(n) for n in FIELDS if t.get(n) is not None) for p, t in zip(preds, trues)]
    result["all"] = float(np.mean(alls)) if alls else math.nan
    result["n"] = float(len(trues))
    return result


# --- labels from poses -------------------------------------------------------------------------------

def slot_label(slot: Mapping) -> str:
    """`B07`: the slot's row name + its index (from 0) in two digits."""
    return f"{slot['row']}{int(slot['index']):02d}"


def _interp_poses(times: np.ndarray, poses: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Poses (yaw unwrapped in `poses`) at query times q (any shape): (*q.shape, 3)."""
    return np.stack([np.interp(q, times, poses[:, k]) for k in range(3)], axis=-1)


def manoeuvres(times: np.ndarray, poses: np.ndarray, frame_t: np.ndarray) -> list[str]:
    """Manoeuvre label of each frame time from the track's next MANOEUVRE_HORIZON_S (rules: module
    docstring). `poses` are rear-axle x, y, unwrapped yaw."""
    steps = np.arange(0.0, MANOEUVRE_HORIZON_S + 1e-9, MANOEUVRE_STEP_S)
    p = _interp_poses(times, poses, frame_t[:, None] + steps[None, :])       # (F, S, 3)
    d = np.diff(p[:, :, :2], axis=1)                                          # (F, S-1, 2)
    heading = np.stack([np.cos(p[:, :-1, 2]), np.sin(p[:, :-1, 2])], axis=-1)
    along = np.sum(d * heading, axis=-1)
    fwd = np.clip(along, 0, None).sum(1)
    back = np.clip(-along, 0, None).sum(1)
    path = np.linalg.norm(d, axis=-1).sum(1)
    dyaw = p[:, -1, 2] - p[:, 0, 2]
    c, s = np.cos(p[:, 0, 2]), np.sin(p[:, 0, 2])
    rel = p[:, -1, :2] - p[:, 0, :2]
    dx, dy = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    residual = dy - np.hypot(dx, dy) * np.sin(0.5 * dyaw)
    out = []
    for k in range(len(frame_t)):
        if path[k] < STOP_PATH_M:
            out.append("stop")
        elif back[k] > fwd[k]:
            out.append("reverse")
        elif abs(dyaw[k]) >= math.radians(TURN_DEG):
            out.append("turn_left" if dyaw[k] > 0 else "turn_right")
        elif abs(residual[k]) >= LANE_CHANGE_M:
            out.append("change_lane_left" if residual[k] > 0 else "change_lane_right")
        else:
            out.append("forward")
    return out


def bearing_of(dx_ego: float, dy_ego: float) -> str:
    """Sector of a direction given in the ego frame (x forward, y left)."""
    k = int(round(math.atan2(dy_ego, dx_ego) / (math.pi / 4))) % 8
    return BEARINGS[k]


def label_frames(times: np.ndarray, poses: np.ndarray, frame_t: np.ndarray, *, target: Mapping,
                 vehicle, scene=None, parked: Sequence[np.ndarray] | None = None,
                 target_label: str | None = None) -> tuple[list[dict], np.ndarray]:
    """Description fields of every frame and its near_parked flag.

    times, poses: a rear-axle pose track (x, y, unwrapped yaw) — ground truth or the smoothed estimate;
    frame_t: frame times; target: the target slot (dict with x, y, row, index); vehicle: VehicleParams;
    scene: a parsed Scene (None: location and congestion unknown); parked: (4, 2) corner arrays of the
    parked cars (None: unknown, so congestion is unknown and near_parked False)."""
    import shapely
    from shapely.geometry import Point, Polygon

    from parkpilot.geometry import footprint
    from parkpilot.geometry import Pose2

    frame_t = np.asarray(frame_t, float)
    p = _interp_poses(times, poses, frame_t)
    off = vehicle.center_offset
    centres = p[:, :2] + off * np.stack([np.cos(p[:, 2]), np.sin(p[:, 2])], axis=-1)
    labels = target_label or slot_label(target)
    moves = manoeuvres(times, poses, frame_t)
    parked_centres = (np.array([c.mean(axis=0) for c in parked]).reshape(-1, 2)
                      if parked is not None else None)
    parked_polys = np.array([Polygon(c) for c in parked]) if parked else None
    lot = scene.lot_polygon if scene is not None else None
    entrances = [(np.array(e.position), 0.5 * e.width + ENTRANCE_MARGIN_M) for e in scene.entrances] \
        if scene is not None else []
    out: list[dict] = []
    near = np.zeros(len(frame_t), bool)
    for k in range(len(frame_t)):
        cx, cy = centres[k]
        yaw = p[k, 2]
        location = None
        if scene is not None:
            if any(np.hypot(cx - e[0], cy - e[1]) <= r for e, r in entrances):
                location = "entrance"
            elif lot.contains(Point(cx, cy)):
                location = "lot"
            else:
                location = "road"
        congestion = None
        if parked_centres is not None:
            n = int(np.sum(np.hypot(parked_centres[:, 0] - cx, parked_centres[:, 1] - cy)
                           <= CONGESTION_RADIUS_M)) if len(parked_centres) else 0
            congestion = ("high" if n >= CONGESTION_HIGH_MIN else
                          "medium" if n >= CONGESTION_MEDIUM_MIN else "low")
            if parked_polys is not None and len(parked_polys):
                body = Polygon(footprint(Pose2(p[k, 0], p[k, 1], yaw), vehicle.length, vehicle.width,
                                         vehicle.rear_overhang))
                near[k] = bool(np.min(shapely.distance(body, parked_polys)) <= NEAR_PARKED_M)
        tx, ty = float(target["x"]) - cx, float(target["y"]) - cy
        c, s = math.cos(yaw), math.sin(yaw)
        dist = math.hypot(tx, ty)
        out.append({"location": location, "congestion": congestion, "manoeuvre": moves[k],
                    "target": labels, "bearing": bearing_of(c * tx + s * ty, -s * tx + c * ty),
                    "distance": "near" if dist < NEAR_M else "mid" if dist < MID_M else "far"})
    return out, near
