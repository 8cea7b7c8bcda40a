"""The MCAP container settings every parkpilot recording uses (the writer and recover() share them,
so a recovered file is indistinguishable in format from a cleanly finished one)."""
from __future__ import annotations

import itertools
import struct
from typing import IO, Iterable

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from parkpilot import __version__

# Small chunks bound what a crash can cost (a chunk is written whole or not at all); the writer also
# closes the open chunk every FLUSH_INTERVAL_S, so chunks are usually smaller than this.
CHUNK_SIZE = 256 * 1024
FLUSH_INTERVAL_S = 0.5
LIBRARY = f"parkpilot/{__version__}; {LIBRARY_IDENTIFIER}"
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


def new_mcap_writer(stream: IO[bytes], *, chunk_size: int = CHUNK_SIZE) -> Writer:
    # zstd: a synthetic 1-minute episode is 14.1 MB with it, 19.5 MB with lz4 (budget 20 MB);
    # Foxglove reads both.
    # enable_data_crcs: a CRC over the whole data section lets the reader detect any flipped bit
    # on open without decompressing every chunk.
    return Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                  index_types=IndexType.ALL, enable_crcs=True, enable_data_crcs=True)


# A Message record up to its payload: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS_SIZE = _MESSAGE_HEAD.size - 9      # what the record length counts besides the payload


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex record, serialized in one struct.pack (mcap's own write() makes two small
    writes per message of the chunk, when the chunk closes); the same bytes."""

    def write(self, stream) -> None:
        n = len(self.records)
        stream.write(struct.pack(f"<BQHI{2 * n}Q", Opcode.MESSAGE_INDEX, 6 + 16 * n, self.channel_id, 16 * n,
                                 *itertools.chain.from_iterable(self.records)))


class MessageAppender:
    """Writer.add_message for a tick's messages: the same bytes, statistics and indexes at a fraction
    of its cost (per message, mcap's writer builds a record object and makes seven small writes and two
    seeks; here it is one struct.pack and one write). It fills the writer's own open chunk and
    statistics, which mcap keeps private, and closes the chunk where add_message would (as soon as it
    exceeds the chunk size), so the file is byte-identical to one written message by message."""

    def __init__(self, writer: Writer):
        # AttributeError here, when the recording starts, if an mcap release renames these
        self._statistics = writer._Writer__statistics
        self._chunk = writer._Writer__chunk_builder
        self._chunk_size = writer._Writer__chunk_size
        self._finalize_chunk = writer._Writer__finalize_chunk

    def add(self, messages: Iterable[tuple[int, int, bytes]], publish_time: int, sequence: int) -> None:
        """Append (channel id, log time ns, payload) messages, in order, all with this publish time
        and sequence."""
        stats, chunk = self._statistics, self._chunk
        counts = stats.channel_message_counts
        for channel_id, log_time, data in messages:
            head = _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIELDS_SIZE + len(data), channel_id,
                                      sequence, log_time, publish_time)
            _widen(stats, log_time, stats.message_count == 0)
            counts[channel_id] += 1
            stats.message_count += 1
            _widen(chunk, log_time, chunk.num_messages == 0)
            records = chunk.record_writer
            offset = records.count
            index = chunk.message_indices.get(channel_id)
            if index is None:
                index = chunk.message_indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, offset))
            chunk.num_messages += 1
            record = head + data
            records.write(record)
            if offset + len(record) > self._chunk_size:
                self._finalize_chunk()


def _widen(span, log_time: int, first: bool) -> None:
    """Stretch the message time span of the file's statistics or of a chunk to cover log_time, as mcap's
    writer does."""
    if first or log_time < span.message_start_time:
        span.message_start_time = log_time
    if log_time > span.message_end_time:
        span.message_end_time = log_time


def finish_open_chunk(writer: Writer) -> None:
    """Write the chunk in progress to the stream now (mcap>=1.6's public Writer.flush; it also flushes
    the stream). Without this a chunk waits in memory until it reaches chunk_size."""
    writer.flush()


def mcap_parse_errors() -> tuple[type[BaseException], ...]:
    """What the mcap package (and the decompressors under it) raise on bytes that are not valid MCAP.
    Readers turn these into RecordingError; nothing else is caught, so our own bugs still surface."""
    import struct

    import zstandard
    from mcap.exceptions import McapError
    return (McapError, ValueError, struct.error, KeyError, IndexError, EOFError, RuntimeError,
            OverflowError, zstandard.ZstdError)
