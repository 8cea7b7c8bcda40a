"""The recording schema version and the rule for which versions this parkpilot can read.

Semver-like "MAJOR.MINOR": a MINOR bump only adds (topics, fields, metadata keys) and old readers ignore
what they do not know; a MAJOR bump is incompatible, so a reader refuses a newer major with a clear
message instead of misreading the file.
"""
from __future__ import annotations

from parkpilot.errors import RecordingError

# 1.1: /supervisor/events (parkpilot.SupervisorEvent); /supervisor/mode carries the supervisor's real
#      mode (manual | engaged | overriding | soft_stop | emergency_stop) instead of a fixed label.
# 1.2: /can/frames (parkpilot.CanFrame): the raw frames of drives over CAN, besides the decoded streams.
# 1.3: Foxglove's scene channels (parkpilot/recording/foxglove.py): /tf (foxglove.FrameTransforms),
#      /scene/lot (foxglove.SceneUpdate, once), /calibration/NAME (foxglove.CameraCalibration),
#      /planning/trajectory (foxglove.PosesInFrame); derived data that parkpilot's readers skip.
# 1.4: /planning/expert_plan (parkpilot.ExpertPlan): the expert's plan from each tick's estimate as a timed
#      trajectory (the dataset's `expert_plan` labels) and whether the tick's command was perturbed
#      (collect --perturb). Older files have none: Tick.expert_plan is None, Tick.perturbed False.
# 1.5: /planning/description (foxglove.Log): the policy's scene description, on the ticks where it changed
#      (display only, as /planning/trajectory: recording/plans.py reads it for the video).
SCHEMA_VERSION = "1.5"
READABLE_MAJOR = 1


def parse_version(text: str, *, source: str | None = None) -> tuple[int, int]:
    parts = text.strip().split(".")
    try:
        if len(parts) != 2:
            raise ValueError(text)
        major, minor = int(parts[0]), int(parts[1])
    except ValueError:
        raise RecordingError(f"schema_version {text!r} is not of the form MAJOR.MINOR",
                             source=source, field="parkpilot.episode.schema_version") from None
    return major, minor


def check_readable(text: str, *, source: str | None = None) -> tuple[int, int]:
    """Raise RecordingError unless a file with schema `text` can be read by this parkpilot."""
    major, minor = parse_version(text, source=source)
    if major > READABLE_MAJOR:
        raise RecordingError(f"recording was written by a newer parkpilot (schema {text}), "
                             f"this one reads {READABLE_MAJOR}.x; upgrade parkpilot to read it",
                             source=source)
    if major < READABLE_MAJOR:
        raise RecordingError(f"recording schema {text} is older than any this parkpilot reads "
                             f"({READABLE_MAJOR}.x)", source=source)
    return major, minor
