"""Cheap whole-file integrity check of a finished recording, before anything trusts its contents.

Every byte of a parkpilot MCAP file is covered by a check: the magic at both ends, the data-section
CRC (stored in DataEnd, covering everything from the start magic up to DataEnd), the fixed shape of
the DataEnd record, and the summary CRC (stored in the Footer, covering the summary and the footer's
own fields). Computing two CRC32s streams the file once (~1 GB/s), far cheaper than decompressing
every chunk, so a truncated or bit-flipped file is refused on open with a precise reason.
"""
from __future__ import annotations

import os
import stat
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from mcap.opcode import Opcode

from parkpilot.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4        # opcode, length, summary_start, summary_offset_start, crc
DATA_END_SIZE = 1 + 8 + 4              # opcode, length, data_section_crc
_MIN_SIZE = 2 * len(MAGIC) + DATA_END_SIZE + FOOTER_SIZE
_BLOCK = 1 << 20


@dataclass(frozen=True)
class FileLayout:
    size: int
    data_end_offset: int               # where the DataEnd record starts
    summary_start: int                 # 0: no summary section
    data_crc_checked: bool             # False when the writer stored no data CRC (0)


def _crc_range(f: BinaryIO, start: int, end: int) -> int:
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(_BLOCK, left))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def open_recording(path: Path):
    """(size, binary file) of a recording to read, or a RecordingError saying why it cannot be opened."""
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):
            # a FIFO or device would block or never end: refuse it before opening anything
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (FIFO, device or socket)"
            raise RecordingError(f"cannot read a recording from {kind}", source=str(path))
        f = open(path, "rb")
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):     # swapped between stat and open
            f.close()
            raise RecordingError("not a regular file", source=str(path))
        return st.st_size, f
    except FileNotFoundError:
        raise RecordingError("no such file", source=str(path)) from None
    except OSError as exc:
        raise RecordingError(f"cannot open: {exc.strerror}", source=str(path)) from None


def check_finished_file(path: Path) -> FileLayout:
    """Raise RecordingError (naming the file and the defect) unless `path` is a complete, undamaged
    MCAP file. Reads only; never modifies the file."""
    src = str(path)
    unfinished_hint = ("it was not finished (crash or kill while recording?); "
                       "`parkpilot recordings recover` rebuilds a valid file from it")
    size, f = open_recording(path)
    with f:
        head = f.read(len(MAGIC))
        if not MAGIC.startswith(head):          # a short file may still be a cut-off MCAP
            raise RecordingError("not an MCAP recording (bad magic bytes at the start)", source=src)
        if size < _MIN_SIZE:
            raise RecordingError(f"truncated: only {size} bytes; {unfinished_hint}", source=src)
        f.seek(size - len(MAGIC))
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"truncated or damaged: no MCAP end magic ({size} bytes); "
                                 f"{unfinished_hint}", source=src)

        footer_offset = size - len(MAGIC) - FOOTER_SIZE
        f.seek(footer_offset)
        opcode, length, summary_start, _summary_offset_start, summary_crc = struct.unpack(
            "<BQQQI", f.read(FOOTER_SIZE))
        if opcode != Opcode.FOOTER or length != FOOTER_SIZE - 9:
            raise RecordingError("corrupt: the footer record is damaged", source=src)
        if summary_start != 0 and not (len(MAGIC) < summary_start <= footer_offset):
            raise RecordingError(f"corrupt: footer points to summary at byte {summary_start}, outside "
                                 f"the file", source=src)
        crc_start = summary_start or footer_offset
        computed = _crc_range(f, crc_start, footer_offset + FOOTER_SIZE - 4)
        if summary_crc != 0 and computed != summary_crc:
            raise RecordingError(f"corrupt: summary CRC mismatch (stored {summary_crc:#010x}, computed "
                                 f"{computed:#010x}); the index or footer was damaged", source=src)

        data_end_offset = crc_start - DATA_END_SIZE
        if data_end_offset < len(MAGIC):
            raise RecordingError("corrupt: no room for a data section before the summary", source=src)
        f.seek(data_end_offset)
        opcode, length, data_crc = struct.unpack("<BQI", f.read(DATA_END_SIZE))
        if opcode != Opcode.DATA_END or length != 4:
            raise RecordingError("corrupt: the data-end record is damaged", source=src)
        if data_crc != 0:
            computed = _crc_range(f, 0, data_end_offset)
            if computed != data_crc:
                raise RecordingError(f"corrupt: data CRC mismatch (stored {data_crc:#010x}, computed "
                                     f"{computed:#010x}); the file was damaged after it was written",
                                     source=src)
    return FileLayout(size=size, data_end_offset=data_end_offset, summary_start=summary_start,
                      data_crc_checked=data_crc != 0)
