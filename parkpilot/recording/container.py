"""The MCAP container settings every parkpilot recording uses (the writer and recover() share them,
so a recovered file is indistinguishable in format from a cleanly finished one)."""
from __future__ import annotations

from typing import IO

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
