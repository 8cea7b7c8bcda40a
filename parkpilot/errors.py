"""Project exceptions. Each names the source (file), the field and what was expected, so the CLI can
print one line and exit 2 without a traceback."""
from __future__ import annotations


class ParkpilotError(Exception):
    """Base class for bad input the user can fix (scene, recording, config, CAN frame, checkpoint)."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        self.message = message
        parts = [p for p in (source, field) if p]
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class SceneError(ParkpilotError):
    """A scene file is missing, malformed or geometrically invalid."""


class ConfigError(ParkpilotError):
    """A configuration file or value is invalid."""


class RecordingError(ParkpilotError):
    """A recording is corrupt, truncated, of an unsupported version, or otherwise unreadable."""


class PlanningError(ParkpilotError):
    """No collision-free path to the goal exists (or none was found)."""


class CheckpointError(ParkpilotError):
    """A model checkpoint is missing, damaged, of another format version or of another config."""


class DatasetError(ParkpilotError):
    """Recordings cannot be turned into training samples (no EKF estimate, no cameras, a label source
    the file does not have), or a dataset cache is unusable."""


class BackendError(ParkpilotError):
    """Where episodes run cannot run them: Ray is not installed, its cluster cannot be reached, or an
    episode's workers were lost more often than its retries allow."""
