"""EpisodeReader: opens a finished recording read-only, checks it whole (magic, CRCs, schema version)
before trusting anything in it, and yields its contents back as parkpilot types."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Iterator

from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Schema

from parkpilot.errors import RecordingError
from parkpilot.recording import codec
from parkpilot.recording.container import mcap_parse_errors
from parkpilot.recording.integrity import FileLayout, check_finished_file
from parkpilot.recording.metadata import (EPISODE_RECORD, OUTCOME_RECORD, RECOVERY_RECORD,
                                          EpisodeMetadata, check_checksum, decode_json_record,
                                          validate_outcome_record)
from parkpilot.recording.records import CompressedFrame, RecordedMessage, Tick, TickStamp
from parkpilot.recording.versioning import check_readable
from parkpilot.types import SensorBundle

_PARSE_ERRORS = mcap_parse_errors()


class EpisodeReader:
    """Read one recording. Never writes to the file. Raises RecordingError (naming the file and the
    defect) for a truncated, damaged, foreign or too-new file."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._src = str(self.path)
        self.layout: FileLayout = check_finished_file(self.path)
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                records: dict[str, dict[str, str]] = {}
                for m in reader.iter_metadata():
                    records.setdefault(m.name, dict(m.metadata))
        except _PARSE_ERRORS as exc:
            raise RecordingError(f"corrupt: cannot read the index: {exc}", source=self._src) from None
        episode = records.get(EPISODE_RECORD)
        if episode is None:
            raise RecordingError(f"not a parkpilot recording (no '{EPISODE_RECORD}' metadata)",
                                 source=self._src)
        self.schema_version = check_readable(episode.get("schema_version", ""), source=self._src)
        outcome = records.get(OUTCOME_RECORD)
        self.outcome: dict | None = None
        end_time = ""
        if outcome is not None:
            self.outcome = validate_outcome_record(
                outcome, decode_json_record(outcome, "outcome", name=OUTCOME_RECORD, source=self._src),
                source=self._src)
            end_time = outcome.get("end_time", "")
        self.metadata = EpisodeMetadata.from_record(episode, source=self._src, end_time=end_time)
        recovery = records.get(RECOVERY_RECORD)
        if recovery is not None:
            check_checksum(recovery, name=RECOVERY_RECORD, source=self._src)
        self.recovery: dict | None = None if recovery is None else {
            k: _maybe_json(v) for k, v in recovery.items()}
        self._counts: dict[str, int] = {}
        if summary is not None and summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                channel = summary.channels.get(cid)
                if channel is not None:
                    self._counts[channel.topic] = n

    def topics(self) -> dict[str, int]:
        """Topic -> message count, from the file's index."""
        return dict(sorted(self._counts.items()))

    @property
    def ticks(self) -> int:
        return self._counts.get(codec.TICK, 0)

    # --- contents -------------------------------------------------------------------------------

    def raw_messages(self, topics: Iterable[str] | str | None = None
                     ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) in file order (tick by tick), payloads still encoded."""
        wanted = [topics] if isinstance(topics, str) else (None if topics is None else list(topics))
        try:
            with open(self.path, "rb") as f:
                # chunk CRCs were already covered by the whole-file data CRC, unless it was absent
                reader = NonSeekingReader(f, validate_crcs=not self.layout.data_crc_checked,
                                          record_size_limit=self.layout.size)
                last_seq = -1
                for schema, channel, message in reader.iter_messages(wanted, log_time_order=False):
                    # a tick's messages share its index as sequence, ticks in order: a swapped or
                    # repeated chunk shows as a sequence going back
                    if message.sequence < last_seq:
                        raise RecordingError(
                            f"corrupt: message of tick {message.sequence} after tick {last_seq} "
                            f"(chunks out of order or repeated)", source=self._src, field=channel.topic)
                    last_seq = message.sequence
                    yield schema, channel, message
        except _PARSE_ERRORS as exc:
            raise RecordingError(f"corrupt: {exc}", source=self._src) from None

    def messages(self, topics: Iterable[str] | str | None = None, *,
                 decode_images: bool = True) -> Iterator[RecordedMessage]:
        """Decoded messages in file order. Camera frames come as CameraFrame (decoded BGR image), or
        CompressedFrame with decode_images=False. Topics of schemas this version does not know
        (added by a newer minor version) are skipped."""
        for schema, channel, message in self.raw_messages(topics):
            if schema is None or not codec.known_schema(schema.name):
                continue
            try:
                t, value = codec.decode(schema.name, message.data, decode_images=decode_images)
            except codec.PAYLOAD_ERRORS as exc:
                raise RecordingError(f"bad message in tick {message.sequence}: {exc}",
                                     source=self._src, field=channel.topic) from None
            yield RecordedMessage(channel.topic, t, message.sequence, value)

    def iter_ticks(self, *, decode_images: bool = True) -> Iterator[Tick]:
        """Ticks as they were given to write_tick (each one complete: its /tick stamp came last).

        The content is checked as it is read: tick indices run 0, 1, 2, ... without a hole, repeat or
        swap, every message belongs to the tick in progress, tick times are finite, >= 0 and never go
        back, and no message is left without its tick stamp at the end. Any violation raises
        RecordingError naming the tick."""
        parts = _TickParts()
        expected = 0
        last_t = 0.0
        for msg in self.messages(decode_images=decode_images):
            if msg.tick != expected:
                raise RecordingError(f"corrupt: a message of tick {msg.tick} where tick {expected} was due "
                                     f"(missing, repeated or swapped ticks)", source=self._src, field=msg.topic)
            if msg.topic == codec.TICK:
                stamp = msg.value
                if stamp.index != expected:
                    raise RecordingError(f"corrupt: tick stamp says index {stamp.index}, expected {expected}",
                                         source=self._src, field=codec.TICK)
                if not (math.isfinite(stamp.t) and stamp.t >= last_t):
                    raise RecordingError(f"corrupt: tick {expected} has time {stamp.t!r} (times must be "
                                         f"finite, >= 0 and never go back; previous {last_t!r})",
                                         source=self._src, field=codec.TICK)
                last_t = stamp.t
                expected += 1
                yield parts.build(stamp)
                parts = _TickParts()
            else:
                parts.add(msg.topic, msg.value)
        if parts.count:
            raise RecordingError(f"corrupt: {parts.count} message(s) of tick {expected} without its tick "
                                 f"stamp at the end of a finished file", source=self._src)

    def __enter__(self) -> "EpisodeReader":
        return self

    def __exit__(self, *exc) -> None:
        pass        # every read opens and closes the file itself


_TOPIC_TO_FIELD = {topic: name for name, topic in codec.SENSOR_TOPICS.items()}


class _TickParts:
    """Collects one tick's messages until its /tick stamp arrives."""

    def __init__(self) -> None:
        self.sensors: dict[str, list] = {name: [] for name in codec.SENSOR_TOPICS}
        self.cameras: dict = {}
        self.has_sensors = False
        self.ego = self.final = self.mode = self.truth = None
        self.commands: dict = {}
        self.keys: list = []
        self.events: list = []
        self.can_frames: list = []
        self.expert_plan = None
        self.count = 0

    def add(self, topic: str, value) -> None:
        self.count += 1
        if topic in _TOPIC_TO_FIELD:
            self.sensors[_TOPIC_TO_FIELD[topic]].append(value)
            self.has_sensors = True
        elif topic.startswith(codec.CAMERA_PREFIX):
            self.cameras[topic[len(codec.CAMERA_PREFIX):]] = value
            self.has_sensors = True
        elif topic == codec.EGO:
            self.ego = value
        elif topic == codec.FINAL_COMMAND:
            self.final = value
        elif topic.startswith(codec.COMMAND_PREFIX):
            self.commands[topic[len(codec.COMMAND_PREFIX):]] = value
        elif topic == codec.MODE:
            self.mode = value
        elif topic == codec.KEYS:
            self.keys.append(value)
        elif topic == codec.GROUND_TRUTH:
            self.truth = value
        elif topic == codec.SUPERVISOR_EVENTS:
            self.events.append(value)
        elif topic == codec.CAN_FRAMES:
            self.can_frames.append(value)
        elif topic == codec.EXPERT_PLAN:
            self.expert_plan = value

    def build(self, stamp: TickStamp) -> Tick:
        bundle = None
        if stamp.bundle_t is not None or self.has_sensors:
            bundle = SensorBundle(t=stamp.t if stamp.bundle_t is None else stamp.bundle_t,
                                  cameras=self.cameras, **self.sensors)
        return Tick(index=stamp.index, t=stamp.t, bundle=bundle, ego=self.ego, commands=self.commands,
                    final=self.final, mode=self.mode, truth=self.truth, keys=self.keys,
                    events=self.events, can_frames=self.can_frames, expert_plan=self.expert_plan)


def _maybe_json(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


__all__ = ["EpisodeReader", "CompressedFrame"]
