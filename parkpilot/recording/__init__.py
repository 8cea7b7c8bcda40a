"""Episode recordings: one crash-safe MCAP file per episode (opens in Foxglove).

    w = EpisodeWriter("recordings/ep_0001.mcap", EpisodeMetadata(...))   # writes ep_0001.mcap.partial
    w.write_tick(t, bundle=..., ego=..., commands={"keyboard": cmd}, final=cmd, mode="manual")
    w.finish(outcome={...})                                              # -> ep_0001.mcap
    for tick in EpisodeReader(path).iter_ticks(): ...
    recover("recordings/ep_0002.mcap.partial")                           # after a crash

Format, topics and versioning: docs/recording_format.md.
"""
from parkpilot.recording.inspection import inspect_file
from parkpilot.recording.metadata import EpisodeMetadata
from parkpilot.recording.reader import EpisodeReader
from parkpilot.recording.records import CompressedFrame, KeyEvent, RecordedMessage, Tick, TickStamp
from parkpilot.recording.recover import RecoveryReport, recover
from parkpilot.recording.versioning import SCHEMA_VERSION
from parkpilot.recording.writer import EpisodeWriter

__all__ = ["EpisodeWriter", "EpisodeReader", "EpisodeMetadata", "recover", "RecoveryReport",
           "inspect_file", "KeyEvent", "Tick", "TickStamp", "RecordedMessage", "CompressedFrame",
           "SCHEMA_VERSION"]
