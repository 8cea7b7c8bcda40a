"""Episode metadata: what was driven, where, by whom, and how it ended.

Stored as MCAP Metadata records (string -> string maps, as MCAP requires). Plain strings stay plain so
they read well in `mcap info` and Foxglove; structured values (seed, vehicle, cameras, slot, extra,
outcome) are JSON text.
"""
from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import re
import zlib
from datetime import datetime
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any

import numpy as np

from parkpilot.errors import RecordingError
from parkpilot.recording.versioning import SCHEMA_VERSION

EPISODE_RECORD = "parkpilot.episode"     # written when recording starts
OUTCOME_RECORD = "parkpilot.outcome"     # written by finish(); absent in a crashed/recovered episode
RECOVERY_RECORD = "parkpilot.recovery"   # written by recover(): what was kept and lost

_TEXT_KEYS = ("schema_version", "scene_name", "scene_text", "scene_sha256", "driver", "episode_range",
              "start_time", "parkpilot_version")
_JSON_KEYS = ("seed", "vehicle", "cameras", "target_slot", "extra")


def jsonable(value: Any) -> Any:
    """Plain JSON data from what callers typically hand us (numpy, enums, dataclasses, tuples).
    Non-finite floats become null: JSON has no inf/nan and Foxglove's parser rejects them."""
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, PurePath):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    raise TypeError(f"cannot store {type(value).__name__} in a recording: {value!r}")


def dumps(value: Any) -> str:
    return json.dumps(jsonable(value), separators=(",", ":"), allow_nan=False, sort_keys=True)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class EpisodeMetadata:
    """Everything needed to reproduce or judge an episode, besides the messages themselves."""

    scene_text: str = ""                 # the scene file's full text, so the recording stands alone
    scene_sha256: str = ""               # sha256 of the scene file; computed from scene_text if empty
    scene_name: str = ""
    seed: int | None = None
    vehicle: dict = field(default_factory=dict)          # VehicleParams.to_dict()
    cameras: list = field(default_factory=list)          # [CameraCalibration.to_dict(), ...]
    target_slot: dict = field(default_factory=dict)
    driver: str = ""                     # who drove: "keyboard", "expert", "policy", ...
    episode_range: str = ""              # episode sampling range, e.g. "short"
    extra: dict = field(default_factory=dict)            # free-form, JSON-serialisable
    schema_version: str = SCHEMA_VERSION
    start_time: str = ""                 # ISO 8601 UTC wall clock; set by the writer
    end_time: str = ""                   # ISO 8601 UTC; from the outcome record (empty if none)
    parkpilot_version: str = ""          # set by the writer
    # Not stored as such: the (scene, episode) a simulator recorder had at hand, from which the writer draws
    # the lot for Foxglove (/scene/lot) without parsing the scene text again. None: drawn from scene_text.
    lot: Any = field(default=None, compare=False, repr=False)

    def to_record(self) -> dict[str, str]:
        """The `parkpilot.episode` metadata record (end_time lives in the outcome record)."""
        record = {key: str(getattr(self, key)) for key in _TEXT_KEYS}
        record.update({key: dumps(getattr(self, key)) for key in _JSON_KEYS})
        return with_checksum(record)

    @staticmethod
    def from_record(record: dict[str, str], *, source: str | None = None,
                    end_time: str = "") -> "EpisodeMetadata":
        values: dict[str, Any] = {key: record.get(key, "") for key in _TEXT_KEYS}
        for key in _JSON_KEYS:
            if key not in record:
                continue                 # absent -> dataclass default (keys only ever get added)
            try:
                values[key] = json.loads(record[key])
            except (json.JSONDecodeError, TypeError, RecursionError):
                raise RecordingError(f"metadata value is not valid JSON: {record[key][:60]!r}",
                                     source=source, field=f"{EPISODE_RECORD}.{key}") from None
        defaults = EpisodeMetadata()
        for key in _JSON_KEYS:
            if key in values and key != "seed":
                expected = type(getattr(defaults, key))
                if not isinstance(values[key], expected):
                    raise RecordingError(f"expected a JSON {expected.__name__}, got "
                                         f"{type(values[key]).__name__}", source=source,
                                         field=f"{EPISODE_RECORD}.{key}")
        if not values["schema_version"]:
            raise RecordingError("missing schema_version", source=source,
                                 field=f"{EPISODE_RECORD}.schema_version")
        check_checksum(record, name=EPISODE_RECORD, source=source)
        meta = EpisodeMetadata(**values, end_time=end_time)
        validate_episode(meta, source=source)
        return meta

    def scene(self, source: str | None = None):
        """The scene the recording was made on, parsed from its stored text (the map a route is planned
        on); a one-line RecordingError when it holds none or the text does not load."""
        from parkpilot.errors import SceneError
        from parkpilot.scene import parse_scene
        if not self.scene_text:
            raise RecordingError("the recording holds no scene", source=source, field=f"{EPISODE_RECORD}.scene_text")
        try:
            return parse_scene(self.scene_text, source=f"{source}: scene_text")
        except SceneError as exc:
            raise RecordingError(f"its scene does not load: {exc.message}", source=source,
                                 field=f"{EPISODE_RECORD}.scene_text") from None


def outcome_record(outcome: dict | None, *, end_time: str, ticks: int, duration_s: float) -> dict[str, str]:
    return with_checksum({"outcome": dumps(outcome if outcome is not None else {}), "end_time": end_time,
                          "ticks": str(ticks), "duration_s": repr(float(duration_s))})


# --- checks: what a metadata record must hold (a wrong type or range is a RecordingError) -------------

CHECKSUM_KEY = "record_crc32"     # CRC32 of the record's other keys: metadata records have no CRC of
#                                  # their own in MCAP, and a .partial has no data-section CRC either
# dagger: the policy drives, the expert labels; oracle: the expert's plan through the policy's loop
KNOWN_DRIVERS = ("keyboard", "expert", "policy", "dagger", "oracle")
EPISODE_RANGES = ("short", "long")
MAX_SEED = 2**64 - 1
_SAFE_NAME = re.compile(r"[A-Za-z0-9_-]+")     # camera and driver names: they become topic names


def _record_crc(record: dict[str, str]) -> str:
    body = json.dumps({k: v for k, v in record.items() if k != CHECKSUM_KEY}, sort_keys=True,
                      separators=(",", ":"), ensure_ascii=True)
    return f"{zlib.crc32(body.encode()):08x}"


def with_checksum(record: dict[str, str]) -> dict[str, str]:
    out = {k: v for k, v in record.items() if k != CHECKSUM_KEY}
    out[CHECKSUM_KEY] = _record_crc(out)
    return out


def check_checksum(record: dict[str, str], *, name: str, source: str | None) -> None:
    """Refuse a record whose stored checksum does not match (files written before it existed have none)."""
    stored = record.get(CHECKSUM_KEY)
    if stored is not None and stored != _record_crc(record):
        raise RecordingError(f"corrupt: the metadata record's checksum does not match (stored {stored!r}, "
                             f"computed {_record_crc(record)!r}); a value in it was damaged",
                             source=source, field=name)


def _bad(field_name: str, what: str, source: str | None) -> RecordingError:
    return RecordingError(what, source=source, field=f"{EPISODE_RECORD}.{field_name}")


def _finite_everywhere(value: Any, path: str, source: str | None, depth: int = 0) -> None:
    """JSON reads 1e400 as inf: no metadata value may be non-finite, nor nested absurdly deep."""
    if depth > 32:
        raise _bad(path, "nested deeper than 32 levels", source)
    if isinstance(value, float) and not math.isfinite(value):
        raise _bad(path, f"expected a finite number, got {value!r}", source)
    if isinstance(value, dict):
        for k, v in value.items():
            _finite_everywhere(v, f"{path}.{k}", source, depth + 1)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _finite_everywhere(v, f"{path}[{i}]", source, depth + 1)


def _is_num(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    return abs(v) <= 1e300 if isinstance(v, int) else math.isfinite(v)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def validate_episode(meta: "EpisodeMetadata", *, source: str | None) -> None:
    """Types and ranges of the `parkpilot.episode` record (a flipped bit or a hand-made file must not
    reach the code that trusts it)."""
    if meta.seed is not None and not (_is_int(meta.seed) and 0 <= meta.seed <= MAX_SEED):
        raise _bad("seed", f"expected null or an integer 0..2**64-1, got {meta.seed!r}", source)
    if meta.driver and meta.driver not in KNOWN_DRIVERS:
        raise _bad("driver", f"unknown driver {meta.driver[:40]!r} (known: {', '.join(KNOWN_DRIVERS)})", source)
    if meta.episode_range and meta.episode_range not in EPISODE_RANGES:
        raise _bad("episode_range", f"expected one of {', '.join(EPISODE_RANGES)}, got "
                                    f"{meta.episode_range[:40]!r}", source)
    if meta.scene_name:
        from parkpilot.paths import name_problem
        why = name_problem(meta.scene_name)       # scene names become file names
        if why:
            raise _bad("scene_name", why, source)
    if meta.scene_sha256 and not re.fullmatch(r"[0-9a-f]{64}", meta.scene_sha256):
        raise _bad("scene_sha256", "expected 64 hex digits", source)
    for key in ("start_time",):
        text = getattr(meta, key)
        if text:
            try:
                datetime.fromisoformat(text)
            except ValueError:
                raise _bad(key, f"expected an ISO 8601 time, got {text[:40]!r}", source) from None
    for key in ("vehicle", "cameras", "target_slot", "extra"):
        _finite_everywhere(getattr(meta, key), key, source)
    for k, v in meta.vehicle.items():
        if not _is_num(v):
            raise _bad(f"vehicle.{k}", f"expected a number, got {v!r}"[:80], source)
        if v < 0 or (v == 0 and k in _VEHICLE_SIZES):
            raise _bad(f"vehicle.{k}", f"must be {'positive' if k in _VEHICLE_SIZES else '>= 0'}, got {v!r}",
                       source)
    for i, cam in enumerate(meta.cameras):
        f = f"cameras[{i}]"
        if not isinstance(cam, dict):
            raise _bad(f, f"expected a camera calibration object, got {type(cam).__name__}", source)
        name = cam.get("name")
        if not (isinstance(name, str) and _SAFE_NAME.fullmatch(name)):
            raise _bad(f"{f}.name", f"expected a camera name (letters, digits, '_', '-'), got {name!r}"[:100],
                       source)
        for k, v in cam.items():
            if k == "name":
                continue
            if k in ("width", "height"):
                if not (_is_int(v) and 0 < v <= 100_000):
                    raise _bad(f"{f}.{k}", f"expected a pixel count 1..100000, got {v!r}"[:80], source)
            elif not _is_num(v):
                raise _bad(f"{f}.{k}", f"expected a number, got {v!r}"[:80], source)
    names = [c.get("name") for c in meta.cameras]
    if len(set(names)) != len(names):
        raise _bad("cameras", "duplicate camera names", source)
    slot = meta.target_slot
    if slot:
        if "id" in slot and not (_is_int(slot["id"]) and slot["id"] >= 0):
            raise _bad("target_slot.id", f"expected a slot number >= 0, got {slot['id']!r}"[:80], source)
        for k in ("x", "y", "yaw", "width", "length"):
            if k in slot and not _is_num(slot[k]):
                raise _bad(f"target_slot.{k}", f"expected a number, got {slot[k]!r}"[:80], source)
        for k in ("width", "length"):
            if k in slot and slot[k] <= 0:
                raise _bad(f"target_slot.{k}", f"must be positive, got {slot[k]!r}", source)


_VEHICLE_SIZES = ("length", "width", "height", "wheelbase", "track", "steering_ratio", "max_wheel_angle")
_OUTCOME_NUMBERS = ("position_error_m", "heading_error_deg", "t", "episode_s", "distance_driven_m")
_OUTCOME_BOOLS = ("accepted", "success")


def validate_outcome_record(record: dict[str, str], outcome: Any, *, source: str | None) -> dict:
    """The `parkpilot.outcome` record: checksum, `outcome` a JSON object with sane types, `ticks` a
    count, `duration_s` a finite time."""
    check_checksum(record, name=OUTCOME_RECORD, source=source)
    f = OUTCOME_RECORD

    def bad(key: str, what: str) -> RecordingError:
        return RecordingError(what, source=source, field=f"{f}.{key}")

    if not isinstance(outcome, dict):
        raise bad("outcome", f"expected a JSON object, got {type(outcome).__name__}")
    _finite_outcome(outcome, bad)
    if "outcome" in outcome and not isinstance(outcome["outcome"], str):
        raise bad("outcome.outcome", f"expected a string, got {type(outcome['outcome']).__name__}")
    for k in _OUTCOME_NUMBERS:
        if outcome.get(k) is not None and not _is_num(outcome[k]):
            raise bad(f"outcome.{k}", f"expected a number, got {outcome[k]!r}"[:80])
    for k in _OUTCOME_BOOLS:
        if outcome.get(k) is not None and not isinstance(outcome[k], bool):
            raise bad(f"outcome.{k}", f"expected true or false, got {outcome[k]!r}"[:80])
    if "ticks" in record:
        if not re.fullmatch(r"[0-9]{1,12}", record["ticks"]):
            raise bad("ticks", f"expected a tick count, got {record['ticks'][:40]!r}")
    if "duration_s" in record:
        try:
            d = float(record["duration_s"])
        except ValueError:
            d = math.nan
        if not (math.isfinite(d) and d >= 0):
            raise bad("duration_s", f"expected a duration >= 0 s, got {record['duration_s'][:40]!r}")
    return outcome


def _finite_outcome(value: Any, bad, path: str = "outcome", depth: int = 0) -> None:
    if depth > 32:
        raise bad(path, "nested deeper than 32 levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise bad(path, f"expected a finite number, got {value!r}")
    if isinstance(value, dict):
        for k, v in value.items():
            _finite_outcome(v, bad, f"{path}.{k}", depth + 1)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _finite_outcome(v, bad, f"{path}[{i}]", depth + 1)


def decode_json_record(record: dict[str, str], key: str, *, name: str, source: str | None) -> Any:
    try:
        return json.loads(record[key])
    except KeyError:
        raise RecordingError(f"missing key {key!r}", source=source, field=name) from None
    except (json.JSONDecodeError, RecursionError):
        raise RecordingError("value is not valid JSON", source=source, field=f"{name}.{key}") from None


def sim_episode_metadata(scene, episode, *, driver: str, params, cameras, sim_vehicle_config=None,
                         extra: dict | None = None) -> EpisodeMetadata:
    """Metadata of a simulated episode, with everything `parkpilot replay --check` needs to re-simulate it
    (scene text, seed, EpisodeConfig, SimVehicleConfig). Shared by every recorder of sim episodes."""
    from parkpilot.config import to_dict

    more = {"episode_config": to_dict(episode.config), "episode": episode.to_dict()}
    if sim_vehicle_config is not None and dataclasses.is_dataclass(sim_vehicle_config):
        more["sim_vehicle_config"] = to_dict(sim_vehicle_config)
    more.update(extra or {})
    return EpisodeMetadata(scene_text=scene.text, scene_sha256=scene.sha256, scene_name=scene.name,
                           seed=episode.seed, vehicle=params.to_dict(), cameras=[c.to_dict() for c in cameras],
                           target_slot=dataclasses.asdict(episode.target), driver=driver,
                           episode_range=episode.distance_class, extra=more, lot=(scene, episode))
