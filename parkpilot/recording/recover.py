"""recover(): rebuild a valid recording from a `.partial` left by a crash or kill.

The input is read strictly sequentially, record by record, and never modified. Everything up to the
first record that fails to parse or fails its CRC is the readable prefix; the rest (typically a chunk
cut off mid-write) is dropped. Within that prefix a tick is kept only if its `/tick` stamp was read
(it is written last), so the output holds whole ticks only. The output is written to a temporary name,
fsynced, and renamed into place, and carries a `parkpilot.recovery` record saying what was lost.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from parkpilot.errors import RecordingError
from parkpilot.recording import codec
from parkpilot.recording.container import FLUSH_INTERVAL_S, LIBRARY, new_mcap_writer
from parkpilot.recording.durable import move_into_place, sync_file
from parkpilot.recording.integrity import MAGIC, open_recording
from parkpilot.recording.metadata import (EPISODE_RECORD, RECOVERY_RECORD, EpisodeMetadata, dumps,
                                          with_checksum)
from parkpilot.recording.versioning import check_readable
from parkpilot.recording.writer import PARTIAL_SUFFIX, utc_now


@dataclass(frozen=True)
class RecoveryReport:
    source: Path
    out_path: Path
    kept_messages: int
    kept_ticks: int
    dropped_messages: int        # read, but belonging to a tick whose stamp was lost
    dropped_bytes: int           # unreadable tail of the input
    first_time: float | None     # first and last kept tick time, s: the exact float `t` of the
    last_time: float | None      # /tick payload, equal to Tick.t as EpisodeReader reads it back
    lost_s_estimate: float       # recorded seconds lost at the tail (from the dropped bytes)
    stop_reason: str             # why reading stopped
    complete: bool               # the input was in fact a finished file (died before the rename)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["source"], d["out_path"] = str(self.source), str(self.out_path)
        d["unflushed_s_max"] = FLUSH_INTERVAL_S   # what may never have reached the disk at all
        return d


def recovered_name(source: Path) -> Path:
    """NAME.mcap.partial -> NAME.mcap, or NAME.recovered.mcap if NAME.mcap exists (or is the input)."""
    name = source.name
    if name.endswith(PARTIAL_SUFFIX):
        name = name[: -len(PARTIAL_SUFFIX)]
    stem = name[: -len(".mcap")] if name.endswith(".mcap") else name
    first = source.with_name(stem + ".mcap")
    if not first.exists() and first != source:
        return first
    second = source.with_name(stem + ".recovered.mcap")
    if second.exists():
        raise RecordingError(f"both {first.name} and {second.name} exist (recovered before?); "
                             f"move one away to recover again", source=str(source))
    return second


def _scan(f, size: int):
    """Yield (record, end offset) for each readable record; finally return the reason for stopping.
    The tail of a crashed file is arbitrary bytes, so any failure to parse it (the mcap package
    raises many exception types for that) just ends the readable prefix."""
    reader = StreamReader(f, validate_crcs=True, record_size_limit=size)
    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return "clean end of file"
        except EndOfFile:
            return "file ends in the middle of a record"
        except Exception as exc:        # noqa: BLE001 - see docstring
            return f"{type(exc).__name__}: {exc}"
        yield record, f.tell()


@dataclass
class _Prefix:
    """What the readable prefix of a file holds."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    kept: list[Message] = field(default_factory=list)        # messages of committed ticks
    pending: list[Message] = field(default_factory=list)     # messages of a tick never stamped
    stamps: list[float] = field(default_factory=list)        # committed tick times (exact `t`), s
    good_end: int = 0                                        # end of the last readable record
    complete: bool = False                                   # a Footer was read
    reason: str = ""
    last_stamp_t: float = 0.0


def _read_prefix(f, size: int) -> _Prefix:
    """The readable prefix, checked for content as well as CRCs: a tick's messages carry its index as
    sequence, indices run 0, 1, 2, ... (a hole, repeat or swap of chunks breaks that), every payload
    decodes, and tick times are finite and never go back. The first violation ends the prefix there
    (the tick in progress is dropped) and becomes the stop reason."""
    p = _Prefix()
    tick_channels: set[int] = set()
    scan = _scan(f, size)
    while True:
        try:
            record, end = next(scan)
        except StopIteration as stop:
            p.reason = stop.value
            return p
        if isinstance(record, Schema):
            p.schemas[record.id] = record
        elif isinstance(record, Channel):
            if record.schema_id != 0 and record.schema_id not in p.schemas:
                p.reason = f"channel {record.topic!r} refers to unknown schema {record.schema_id}"
                return p
            p.channels[record.id] = record
            if record.topic == codec.TICK:
                tick_channels.add(record.id)
        elif isinstance(record, Metadata):
            p.metadata.append(record)
        elif isinstance(record, Message):
            if record.channel_id not in p.channels:
                p.reason = f"message on unknown channel {record.channel_id}"
                return p
            problem = _message_problem(p, record, record.channel_id in tick_channels)
            if problem:
                p.reason = f"content check: {problem}"
                return p
            p.pending.append(record)
            if record.channel_id in tick_channels:        # the stamp commits its tick
                p.kept.extend(p.pending)
                p.pending.clear()
                # the exact float `t` the reader gives back (publish_time is rounded to ns)
                p.stamps.append(p.last_stamp_t)
        elif isinstance(record, Footer):
            p.complete = True
        p.good_end = end


def _message_problem(p: _Prefix, msg: Message, is_stamp: bool) -> str | None:
    """Why `msg` cannot belong to the tick in progress (None: it can)."""
    expected = len(p.stamps)
    if msg.sequence != expected:
        what = "repeated or out of order" if msg.sequence < expected else "missing"
        return (f"a message of tick {msg.sequence} where tick {expected} was due ({what} ticks); "
                f"kept ticks 0..{expected - 1}")
    channel = p.channels[msg.channel_id]
    schema = p.schemas.get(channel.schema_id)
    if schema is None or not codec.known_schema(schema.name):
        return None if not is_stamp else f"tick stamp on channel {channel.topic!r} without its schema"
    try:
        _t, value = codec.decode(schema.name, msg.data, decode_images=False)
    except codec.PAYLOAD_ERRORS as exc:
        return f"tick {expected}: bad {channel.topic} message ({type(exc).__name__}: {str(exc)[:80]})"
    if is_stamp:
        last = p.stamps[-1] if p.stamps else 0.0
        if value.index != expected:
            return f"tick stamp says index {value.index}, expected {expected}"
        if not (math.isfinite(value.t) and value.t >= last):
            return f"tick {expected} has time {value.t!r} (previous {last!r})"
        p.last_stamp_t = value.t
    return None


def recover(partial_path: str | Path) -> RecoveryReport:
    """Write a valid recording from the readable prefix of `partial_path`; see the module doc."""
    source = Path(partial_path)
    src = str(source)
    size, f = open_recording(source)
    with f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            why = "the file is shorter than the MCAP magic" if MAGIC.startswith(head) else \
                "not an MCAP file (no MCAP magic at the start)"
            raise RecordingError(f"nothing to recover: {why}", source=src)
        f.seek(0)
        p = _read_prefix(f, size)

    episode = next((m for m in p.metadata if m.name == EPISODE_RECORD), None)
    if episode is None:
        raise RecordingError(f"nothing to recover: no '{EPISODE_RECORD}' metadata in the readable part "
                             f"({p.good_end} of {size} bytes; stopped: {p.reason})", source=src)
    check_readable(episode.metadata.get("schema_version", ""), source=src)
    try:          # metadata records carry no CRC in a .partial: their content is the check
        EpisodeMetadata.from_record(dict(episode.metadata), source=src)
    except RecordingError as exc:
        raise RecordingError(f"nothing to recover: the '{EPISODE_RECORD}' metadata is damaged "
                             f"({exc.field or ''}: {exc.message})", source=src) from None

    first_t = p.stamps[0] if p.stamps else None
    last_t = p.stamps[-1] if p.stamps else None
    dropped_bytes = size - p.good_end
    duration = (last_t - first_t) if p.stamps else 0.0
    # the tail held data at about the average byte rate of what was kept
    lost_s = dropped_bytes * duration / p.good_end if p.good_end and duration > 0 else 0.0
    out = recovered_name(source)
    report = RecoveryReport(source=source, out_path=out, kept_messages=len(p.kept),
                            kept_ticks=len(p.stamps), dropped_messages=len(p.pending),
                            dropped_bytes=dropped_bytes, first_time=first_t, last_time=last_t,
                            lost_s_estimate=lost_s, stop_reason=p.reason, complete=p.complete)
    _write_recovered(out, p, report)
    _verify_recovered(out, report)
    return report


def _verify_recovered(out: Path, report: RecoveryReport) -> None:
    """The recovered file must pass the reader `inspect` uses, read whole (every tick, every payload),
    before recover() reports success; otherwise it is removed again."""
    from parkpilot.recording.inspection import inspect_file
    from parkpilot.recording.reader import EpisodeReader
    try:
        inspect_file(out)
        n = sum(1 for _ in EpisodeReader(out).iter_ticks(decode_images=True))
        if n != report.kept_ticks:
            raise RecordingError(f"holds {n} ticks, expected {report.kept_ticks}", source=str(out))
    except RecordingError as exc:
        out.unlink(missing_ok=True)
        raise RecordingError(f"recovered file failed the reader's check, removed it: {exc.message}"
                             + (f" ({exc.field})" if exc.field else ""), source=str(report.source)) from None


def _write_recovered(out: Path, p: _Prefix, report: RecoveryReport) -> None:
    tmp = out.with_name(out.name + ".recovering")     # not *.partial: a later recover must skip it
    try:
        with open(tmp, "wb") as stream:
            writer = new_mcap_writer(stream)
            writer.start(profile="", library=LIBRARY)
            for m in p.metadata:
                writer.add_metadata(m.name, dict(m.metadata))
            record = {k: v if isinstance(v, str) else dumps(v) for k, v in report.to_dict().items()}
            record.update(source=report.source.name, out_path=report.out_path.name, recovered_at=utc_now())
            writer.add_metadata(RECOVERY_RECORD, with_checksum(record))
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for msg in p.kept:
                cid = channel_ids.get(msg.channel_id)
                if cid is None:       # registered on first use, as the recorder does
                    ch = p.channels[msg.channel_id]
                    sid = 0
                    if ch.schema_id != 0:
                        sid = schema_ids.get(ch.schema_id)
                        if sid is None:
                            s = p.schemas[ch.schema_id]
                            sid = schema_ids[ch.schema_id] = writer.register_schema(s.name, s.encoding,
                                                                                    s.data)
                    cid = channel_ids[msg.channel_id] = writer.register_channel(
                        ch.topic, ch.message_encoding, sid, dict(ch.metadata))
                writer.add_message(cid, log_time=msg.log_time, data=msg.data,
                                   publish_time=msg.publish_time, sequence=msg.sequence)
            writer.finish()
            sync_file(stream)
        move_into_place(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"cannot write recovered file: {exc}", source=str(out)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
