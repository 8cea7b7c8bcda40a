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
    """Atomically rename src to dst, refusing to replace an existing dst. The exists-check and the
    os.replace are not one atomic step, but both names belong to this recorder, so the window only
    matters against another process racing for the same episode name."""
    if dst.exists():
        raise RecordingError(f"refusing to overwrite existing file; the data is kept in {src.name}",
                             source=str(dst))
    os.replace(src, dst)
    sync_dir(dst.parent)
