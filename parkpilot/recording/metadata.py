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

    def to_record(self) -> dict[str, str]:
        """The `parkpilot.episode` metadata record (end_time lives in the outcome record)."""
        record = {key: str(getattr(self, key)) for key in _TEXT_KEYS}
        record.update({key: dumps(getattr(self, key)) for key in _JSON_KEYS})
        return record

    @staticmethod
    def from_record(record: dict[str, str], *, source: str | None = None,
                    end_time: str = "") -> "EpisodeMetadata":
        values: dict[str, Any] = {key: record.get(key, "") for key in _TEXT_KEYS}
        for key in _JSON_KEYS:
            if key not in record:
                continue                 # absent -> dataclass default (keys only ever get added)
            try:
                values[key] = json.loads(record[key])
            except (json.JSONDecodeError, TypeError):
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
        return EpisodeMetadata(**values, end_time=end_time)


def outcome_record(outcome: dict | None, *, end_time: str, ticks: int, duration_s: float) -> dict[str, str]:
    return {"outcome": dumps(outcome if outcome is not None else {}), "end_time": end_time,
            "ticks": str(ticks), "duration_s": repr(float(duration_s))}


def decode_json_record(record: dict[str, str], key: str, *, name: str, source: str | None) -> Any:
    try:
        return json.loads(record[key])
    except KeyError:
        raise RecordingError(f"missing key {key!r}", source=source, field=name) from None
    except json.JSONDecodeError:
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
                           episode_range=episode.distance_class, extra=more)
