"""EpisodeWriter: records one episode, tick by tick, into NAME.mcap.partial and renames it to NAME.mcap
on a clean finish.

Crash safety: MCAP chunks are compressed and CRC-checked as a whole, so a chunk on disk is either
complete or detectably broken. We close the open chunk and fsync at least every FLUSH_INTERVAL_S of
recorded time (and of wall time, in case the loop runs slow), so a SIGKILL or power cut loses at most
that much plus the tick in progress; `recover()` turns the partial file back into a valid recording.
Each tick's messages end with a `/tick` stamp, so recovery can drop a tick that was cut in half.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable, Mapping

from mcap.writer import Writer

from parkpilot import __version__
from parkpilot.errors import RecordingError
from parkpilot.recording import codec
from parkpilot.recording import foxglove as fox
from parkpilot.recording.container import (FLUSH_INTERVAL_S, LIBRARY, MESSAGE_ENCODING, SCHEMA_ENCODING,
                                           CHUNK_SIZE, MessageAppender, finish_open_chunk,
                                           new_mcap_writer)
from parkpilot.recording.durable import move_into_place, sync_dir, sync_file
from parkpilot.recording.metadata import (EPISODE_RECORD, OUTCOME_RECORD, EpisodeMetadata,
                                          outcome_record, sha256_text)
from parkpilot.recording.records import KeyEvent, TickStamp
from parkpilot.recording.versioning import SCHEMA_VERSION
from parkpilot.types import CanFrame, Command, EgoState, ExpertPlan, SensorBundle, VehicleTruth

PARTIAL_SUFFIX = ".partial"


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def partial_path_for(path: Path) -> Path:
    return path.with_name(path.name + PARTIAL_SUFFIX)


class ChannelTable:
    """Registers each schema and channel once, on first use (so the file lists only topics that
    carry data). First use puts them in the open chunk, right before their first message, so a
    recovered prefix never references a channel it does not hold."""

    def __init__(self, writer: Writer):
        self._writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def channel_id(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            schema_name = codec.schema_for_topic(topic)
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._writer.register_schema(schema_name, SCHEMA_ENCODING,
                                                   codec.schema_bytes(schema_name))
                self._schemas[schema_name] = sid
            cid = self._writer.register_channel(topic, MESSAGE_ENCODING, sid)
            self._channels[topic] = cid
        return cid


class EpisodeWriter:
    """Write one episode. Single-threaded: call write_tick from the loop that produces the ticks.

    `with EpisodeWriter(...) as w:` leaves the .partial in place (recoverable) if the block ends
    without finish() or discard(), e.g. on an exception.
    """

    def __init__(self, path: str | Path, metadata: EpisodeMetadata, *, jpeg_quality: int = 90,
                 flush_interval_s: float = FLUSH_INTERVAL_S, chunk_size: int = CHUNK_SIZE):
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise RecordingError("recording file name must end in .mcap", source=str(self.path))
        self.partial_path = partial_path_for(self.path)
        if self.path.exists():
            raise RecordingError("refusing to overwrite an existing recording", source=str(self.path))
        self.jpeg_quality = jpeg_quality
        self.flush_interval_s = flush_interval_s
        self.metadata = dataclasses.replace(
            metadata, schema_version=SCHEMA_VERSION, parkpilot_version=__version__,
            start_time=metadata.start_time or utc_now(),
            scene_sha256=metadata.scene_sha256 or (sha256_text(metadata.scene_text)
                                                   if metadata.scene_text else ""))
        self.ticks = 0
        self._cameras = _calibrations(self.metadata.cameras)     # name -> CameraCalibration, for Foxglove
        self._calibration_due: dict[str, float] = {}             # name -> next time its calibration is due
        self._plan_due = -math.inf
        self._description: str | None = None      # the last one written on /planning/description
        self.first_t: float | None = None
        self.last_t: float | None = None
        self._state = "open"
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # "x": never clobber a partial left by a crashed session; it holds unrecovered data
            self._stream = open(self.partial_path, "xb")
        except FileExistsError:
            raise RecordingError("a partial recording already exists (a crashed session?); run "
                                 "`parkpilot recordings recover` on it or delete it",
                                 source=str(self.partial_path)) from None
        except OSError as exc:
            raise RecordingError(f"cannot create recording: {exc.strerror}",
                                 source=str(self.partial_path)) from None
        try:
            self._writer = new_mcap_writer(self._stream, chunk_size=chunk_size)
            self._channels = ChannelTable(self._writer)
            self._messages = MessageAppender(self._writer)
            self._writer.start(profile="", library=LIBRARY)
            self._writer.add_metadata(EPISODE_RECORD, self.metadata.to_record())
            self._sync()
            sync_dir(self.partial_path.parent)
        except BaseException as exc:
            # nothing worth keeping yet; remove it so the name is free for a retry
            self._stream.close()
            self.partial_path.unlink(missing_ok=True)
            if isinstance(exc, OSError):
                raise RecordingError(f"cannot write recording: {exc}",
                                     source=str(self.partial_path)) from None
            raise

    # --- recording ------------------------------------------------------------------------------

    def write_tick(self, t: float, bundle: SensorBundle | None = None, ego: EgoState | None = None,
                   commands: Mapping[str, Command] | None = None, final: Command | None = None,
                   mode: str | None = None, truth: VehicleTruth | None = None,
                   keys: Iterable[KeyEvent] | None = None,
                   events: Iterable[dict] | None = None,
                   can_frames: Iterable[CanFrame] | None = None, plan=None,
                   expert_plan: ExpertPlan | None = None) -> None:
        """Record one tick at time `t` (monotonic s). Every argument but t may be None/empty.

        `events`: the supervisor's events of this tick (SupervisorEvent.to_dict()), on /supervisor/events.
        `can_frames`: a CAN car's raw frames of this tick (received and sent), on /can/frames.
        `plan`: the autonomous driver's plan of this tick (loop.PlanStatus: `points`, (N, 2) in the current
        ego frame), on /planning/trajectory for Foxglove at most every PLAN_PERIOD_S, and its `description`
        (the model's scene description) on /planning/description when it changed (schema 1.5); parkpilot's
        own readers skip both (recording/plans.py reads them for pictures).
        `expert_plan`: the expert's timed plan and this tick's perturbation (types.ExpertPlan), on
        /planning/expert_plan every tick it is given (schema 1.4; read back as Tick.expert_plan).
        Foxglove's scene channels (/tf, /scene/lot, /calibration/NAME; parkpilot/recording/foxglove.py) are
        derived here from the same arguments and the metadata.
        Everything is encoded before anything is written, so bad input (ValueError) leaves no half
        tick behind; the `/tick` stamp goes last and commits the tick."""
        self._require("open")
        t = float(t)
        tick_ns = codec.to_ns(t)
        out: list[tuple[str, int, bytes]] = []          # (topic, log_time ns, JSON payload)

        def add(topic: str, log_t: float, payload: dict) -> None:
            out.append((topic, codec.to_ns(log_t), codec.dumps(payload)))

        if bundle is not None:
            for name, topic in codec.SENSOR_TOPICS.items():
                encode = _SENSOR_ENCODERS[name]
                for sample in getattr(bundle, name):
                    add(topic, sample.t, encode(sample))
            for name, frame in bundle.cameras.items():
                jpeg = codec.encode_jpeg(frame.image, self.jpeg_quality)
                add(codec.camera_topic(name), frame.t, codec.encode_camera(frame, jpeg))
        if ego is not None:
            add(codec.EGO, ego.t, codec.encode_ego(ego))
        for driver, command in (commands or {}).items():
            add(codec.command_topic(driver), t, codec.encode_command(command, t))
        if final is not None:
            add(codec.FINAL_COMMAND, t, codec.encode_command(final, t))
        if mode is not None:
            add(codec.MODE, t, codec.encode_mode(mode, t))
        for key in keys or ():
            add(codec.KEYS, key.t, codec.encode_key(key))
        for event in events or ():
            add(codec.SUPERVISOR_EVENTS, t, codec.encode_supervisor_event(event))
        for frame in can_frames or ():
            add(codec.CAN_FRAMES, max(frame.t, 0.0), codec.encode_can_frame(frame))
        if truth is not None:
            add(codec.GROUND_TRUTH, truth.t, codec.encode_truth(truth))
        if expert_plan is not None:
            add(codec.EXPERT_PLAN, t, codec.encode_expert_plan(expert_plan))
        self._add_foxglove(add, t, bundle, ego, truth, plan)
        add(codec.TICK, t, codec.encode_tick(TickStamp(t, self.ticks, None if bundle is None
                                                       else float(bundle.t))))
        try:
            # log_time: the record's own time (what Foxglove plays by); publish_time: the tick time;
            # sequence: the tick index (groups a tick's messages back together). A generator, so each
            # channel is registered right before its first message, as ChannelTable promises.
            channel_id = self._channels.channel_id
            self._messages.add(((channel_id(topic), log_ns, data) for topic, log_ns, data in out),
                               publish_time=tick_ns, sequence=self.ticks)
            self.ticks += 1
            if self.first_t is None:
                self.first_t = t
            self.last_t = t
            if self._flush_due(t):
                self._sync()
        except OSError as exc:
            # the mcap writer's state is unknown now; stop, keeping what is on disk recoverable
            self._close_quietly()
            raise RecordingError(f"cannot write recording: {exc}", source=str(self.partial_path)) from None

    def _add_foxglove(self, add, t: float, bundle, ego, truth, plan) -> None:
        """Foxglove's view of this tick: transforms, camera calibrations, the lot (first tick), the plan and
        the scene description."""
        if self.ticks == 0:
            lot = _lot_update(self.metadata, t)
            if lot is not None:
                add(fox.SCENE, t, lot)
        transforms = []
        if ego is not None:
            tf = fox.pose_transform(ego.t, fox.CAR, ego.x, ego.y, ego.yaw)
            if tf is not None:
                transforms.append(tf)
        if truth is not None:
            tf = fox.pose_transform(truth.t, fox.CAR_TRUTH, truth.x, truth.y, truth.yaw)
            if tf is not None:
                transforms.append(tf)
        for name, frame in (bundle.cameras.items() if bundle is not None else ()):
            cal = self._cameras.get(name)
            if cal is None or frame.t < self._calibration_due.get(name, -math.inf):
                continue
            self._calibration_due[name] = frame.t + fox.CALIBRATION_PERIOD_S
            add(fox.calibration_topic(name), frame.t, fox.camera_calibration(frame.t, cal))
            transforms.append(fox.camera_transform(frame.t, cal))
        if transforms:
            add(fox.TF, t, fox.frame_transforms(transforms))
        points = getattr(plan, "points", None)
        if points is not None and len(points) and t >= self._plan_due:
            self._plan_due = t + fox.PLAN_PERIOD_S
            at = ego.t if ego is not None else t
            add(fox.PLAN, t, fox.poses_in_frame(at, points))
        text = getattr(plan, "description", None)
        if text and text != self._description:        # written when it changes, not every tick
            self._description = text
            add(fox.DESCRIPTION, t, fox.log_message(t, text))

    def _flush_due(self, t: float) -> bool:
        return (t - self._synced_t >= self.flush_interval_s or t < self._synced_t
                or time.monotonic() - self._synced_wall >= self.flush_interval_s)

    def _sync(self) -> None:
        finish_open_chunk(self._writer)
        sync_file(self._stream)
        self._synced_t = self.last_t if self.last_t is not None else 0.0
        self._synced_wall = time.monotonic()

    # --- ending ---------------------------------------------------------------------------------

    def finish(self, outcome: dict | None = None) -> Path:
        """Write the outcome record and the index, fsync, rename NAME.mcap.partial -> NAME.mcap."""
        self._require("open")
        try:
            finish_open_chunk(self._writer)
            duration = 0.0 if self.first_t is None else self.last_t - self.first_t
            self._writer.add_metadata(OUTCOME_RECORD, outcome_record(
                outcome, end_time=utc_now(), ticks=self.ticks, duration_s=duration))
            self._writer.finish()
            sync_file(self._stream)
            self._stream.close()
            self._state = "finished"
            move_into_place(self.partial_path, self.path)
        except OSError as exc:
            self._close_quietly()
            self._state = "failed"       # the .partial is all there is now: discard() must refuse it
            raise RecordingError(f"cannot finish recording: {exc}; the data so far is in "
                                 f"{self.partial_path.name}", source=str(self.path)) from None
        return self.path

    def close(self) -> None:
        """Stop recording and keep the .partial as it is (recoverable with `recover`)."""
        if self._state != "open":
            return
        try:
            finish_open_chunk(self._writer)
            sync_file(self._stream)
        except OSError as exc:
            raise RecordingError(f"cannot flush recording: {exc}", source=str(self.partial_path)) from None
        finally:
            self._close_quietly()

    def discard(self) -> None:
        """Throw the episode away: remove the .partial (the user pressed discard)."""
        if self._state == "open":
            self._close_quietly()
        self._require("closed")
        self.partial_path.unlink(missing_ok=True)
        sync_dir(self.partial_path.parent)
        self._state = "discarded"

    def _close_quietly(self) -> None:
        try:
            self._stream.close()
        except OSError:
            pass
        self._state = "closed"

    def _require(self, state: str) -> None:
        if self._state != state:
            raise RuntimeError(f"EpisodeWriter is {self._state}, expected {state}")

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.close()
        except RecordingError:
            if exc_type is None:
                raise      # else the original exception matters more than a failed flush

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_t is None else self.last_t - self.first_t


def _calibrations(cameras: list) -> dict:
    from parkpilot.types import CameraCalibration
    out = {}
    for c in cameras:
        try:
            cal = CameraCalibration.from_dict(c)
        except (TypeError, ValueError):
            continue                       # validated elsewhere; Foxglove just gets no calibration for it
        out[cal.name] = cal
    return out


@functools.lru_cache(maxsize=4)
def _parse_scene(text: str):
    from parkpilot.scene import parse_scene
    return parse_scene(text, "scene_text")


def _lot_update(meta: EpisodeMetadata, t: float) -> dict | None:
    """The lot as a foxglove.SceneUpdate: from the recorder's own scene and episode when it handed them
    over (EpisodeMetadata.lot), else from the recorded scene text, with the parked cars drawn in the slots
    the episode occupied. None without a scene (a real car's recording)."""
    from parkpilot.recording.inspection import slot_label
    if meta.lot is not None:
        scene, episode = meta.lot
        return fox.scene_update(t, scene, episode.target, episode.parked, slot_label(meta))
    if not meta.scene_text:
        return None
    try:
        scene = _parse_scene(meta.scene_text)
    except Exception:                     # noqa: BLE001 - a drawing aid never stops a recording
        return None
    by_id = {s.id: s for s in scene.slots}
    target = by_id.get(meta.target_slot.get("id")) if isinstance(meta.target_slot, dict) else None
    episode = meta.extra.get("episode") if isinstance(meta.extra, dict) else None
    occupied = episode.get("occupied", []) if isinstance(episode, dict) else []
    v = meta.vehicle or {}
    parked = [_SlotCar(by_id[i], float(v.get("length", 4.7)), float(v.get("width", 1.9)),
                       float(v.get("height", 1.5))) for i in occupied if isinstance(i, int) and i in by_id]
    return fox.scene_update(t, scene, target, parked, slot_label(meta))


@dataclasses.dataclass(frozen=True)
class _SlotCar:
    """A parked car drawn in the middle of its slot (where the recording holds no exact pose)."""
    slot: object
    length: float
    width: float
    height: float
    color: tuple = (90, 90, 90)

    @property
    def x(self):
        return self.slot.x

    @property
    def y(self):
        return self.slot.y

    @property
    def yaw(self):
        return self.slot.yaw


_SENSOR_ENCODERS = {"imu": codec.encode_imu, "wheel_speed": codec.encode_wheel_speed,
                    "steering": codec.encode_steering, "pedals": codec.encode_pedals,
                    "gear": codec.encode_gear, "gnss": codec.encode_gnss,
                    "ultrasonic": codec.encode_ultrasonic}
