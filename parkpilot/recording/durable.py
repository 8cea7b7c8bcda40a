"""Small file-system steps that make a recording survive a crash or power cut: fsync the file, fsync
the directory after creating/renaming (else the new name itself may be lost), and rename into place
without overwriting."""
from __future__ import annotations

import os
from pathlib import Path
from typing import IO

from parkpilot.errors import RecordingError


def sync_file(stream: IO[bytes]) -> None:
    """Python buffer -> kernel (survives SIGKILL) -> disk (survives power loss)."""
    stream.flush()
    os.fsync(stream.fileno())


def sync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return   # platforms that cannot open directories (Windows) persist renames without this
    try:
        os.fsync(fd)
    except OSError:
        pass     # some file systems refuse fsync on directories; nothing more we can do there
    finally:
        os.close(fd)


def move_into_place(src: Path, dst: Path) -> None:
    """Rename src to dst, refusing to replace an existing dst. A hard link fails atomically when dst
    exists, so no other process can slip a file in between check and rename; on file systems without
    hard links fall back to check-then-replace."""
    try:
        os.link(src, dst)
    except FileExistsError:
        raise RecordingError(f"refusing to overwrite existing file; the data is kept in {src.name}",
                             source=str(dst)) from None
    except OSError:
        if dst.exists():
            raise RecordingError(f"refusing to overwrite existing file; the data is kept in {src.name}",
                                 source=str(dst)) from None
        os.replace(src, dst)
    else:
        os.unlink(src)
    sync_dir(dst.parent)
