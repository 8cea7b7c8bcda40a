"""Typed records a recording holds beyond parkpilot.types: key events, tick stamps, and the shapes the
reader yields (one message, or one whole tick as it was given to EpisodeWriter.write_tick)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from parkpilot.types import CanFrame, Command, EgoState, ExpertPlan, SensorBundle, VehicleTruth


@dataclass(frozen=True, slots=True)
class KeyEvent:
    """A key press or release as the app saw it: pygame key name (pygame.key.name), down/up, time."""

    t: float
    key: str
    down: bool


@dataclass(frozen=True, slots=True)
class TickStamp:
    """The `/tick` message, written last in every tick: it commits the tick (recovery keeps a tick only
    if its stamp made it to disk) and carries the SensorBundle's own read time."""

    t: float
    index: int
    bundle_t: float | None               # None: the tick had no sensor bundle


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One decoded message. `t` is the record's own time (a sample's validity time, the tick time for
    commands and modes); `tick` is the index of the tick it was written in."""

    topic: str
    t: float
    tick: int
    value: Any


@dataclass
class Tick:
    """One tick read back, shaped like the arguments of EpisodeWriter.write_tick."""

    index: int
    t: float
    bundle: SensorBundle | None = None
    ego: EgoState | None = None
    commands: dict[str, Command] = field(default_factory=dict)
    final: Command | None = None
    mode: str | None = None
    truth: VehicleTruth | None = None
    keys: list[KeyEvent] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)     # /supervisor/events (schema 1.1; [] before)
    can_frames: list[CanFrame] = field(default_factory=list)   # /can/frames (1.2; CAN cars only)
    expert_plan: ExpertPlan | None = None    # /planning/expert_plan (1.4; expert drives; None before)

    @property
    def perturbed(self) -> bool:
        """Whether the command of this tick was perturbed (collect --perturb); False in older files."""
        return self.expert_plan is not None and bool(self.expert_plan.perturbed)

    def write_kwargs(self) -> dict[str, Any]:
        """Arguments that re-record this tick: `writer.write_tick(**tick.write_kwargs())`."""
        return {"t": self.t, "bundle": self.bundle, "ego": self.ego, "commands": dict(self.commands),
                "final": self.final, "mode": self.mode, "truth": self.truth, "keys": list(self.keys),
                "events": list(self.events), "can_frames": list(self.can_frames),
                "expert_plan": self.expert_plan}


@dataclass(frozen=True, slots=True)
class CompressedFrame:
    """A camera frame still JPEG-encoded (EpisodeReader.messages(decode_images=False)): cheap to read,
    decode when needed."""

    t: float
    name: str
    format: str
    data: bytes

    def decode(self):
        from parkpilot.recording.codec import decode_image
        from parkpilot.types import CameraFrame
        return CameraFrame(self.t, self.name, decode_image(self.data, self.name))
