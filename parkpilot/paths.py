"""Names that become file names, and output locations: one place that checks both.

- `check_name(name)`: a name that ends up in a file name (scene name, driver, camera) must be
  `[A-Za-z0-9._-]+` without a leading dot, so it can neither leave its folder (`/`, `..`) nor hide
  (`.name`) nor carry control characters.
- `inside(folder, name)`: the path `folder/name`, resolved, refused unless it stays inside `folder`.
- `output_dir(path)` / `output_file(path)`: checked when a command starts, before any work: the folder
  exists or can be created, is a folder, and a file can be created in it. Each failure is one
  ConfigError line (exit 2 from the CLI).
"""
from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from parkpilot.errors import ConfigError, ParkpilotError

NAME_PATTERN = re.compile(r"[A-Za-z0-9._-]+")
# the checkpoint that ships with the repository (learning/ship.py): what eval and drive use without --model
SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "models" / "parkpilot-cpu"


def shipped_model() -> str | None:
    """The shipped checkpoint folder, or None when this checkout has none."""
    return str(SHIPPED_MODEL) if (SHIPPED_MODEL / "provenance.json").is_file() else None

MAX_NAME_LENGTH = 100


def name_problem(name: object) -> str | None:
    """Why `name` cannot be used in a file name, or None if it can."""
    if not isinstance(name, str):
        return f"expected a string, got {type(name).__name__}"
    if not name:
        return "must not be empty"
    if len(name) > MAX_NAME_LENGTH:
        return f"at most {MAX_NAME_LENGTH} characters, got {len(name)}"
    if not NAME_PATTERN.fullmatch(name):
        bad = next(c for c in name if not NAME_PATTERN.fullmatch(c))
        return f"{name[:40]!r} may hold only letters, digits, '.', '_' and '-' (not {bad!r})"
    if name.startswith("."):
        return f"{name!r} must not start with a dot"
    return None


def check_name(name: object, *, error: type[ParkpilotError] = ConfigError, source: str | None = None,
               field: str | None = None) -> str:
    """`name` itself if it is safe in a file name; else raise `error` naming the source and field."""
    why = name_problem(name)
    if why is not None:
        raise error(why, source=source, field=field)
    return name  # type: ignore[return-value]


def inside(folder: str | Path, name: str, *, field: str | None = None) -> Path:
    """`folder/name` resolved; ConfigError unless it lies inside `folder` (resolved too)."""
    base = Path(folder).resolve()
    path = (base / name).resolve()
    if path == base or base not in path.parents:
        raise ConfigError(f"{name!r} would be written outside the output folder {base}",
                          source=str(folder), field=field)
    return path


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def output_dir(path: str | Path, *, field: str = "--out") -> Path:
    """Make sure `path` is a folder we can write into (creating it if needed); return it resolved."""
    p = Path(path)
    src = str(path)
    if not src or "\0" in src:
        raise ConfigError("empty or invalid folder name", source=repr(src), field=field)
    if p.exists() and not p.is_dir():
        kind = "a file" if p.is_file() else "not a regular folder (a device, FIFO or socket)"
        raise ConfigError(f"is {kind}, expected a folder", source=src, field=field)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ConfigError("exists and is not a folder", source=src, field=field) from None
    except NotADirectoryError:
        raise ConfigError("a part of this path is a file, not a folder", source=src, field=field) from None
    except OSError as exc:
        raise ConfigError(f"cannot create the folder: {_why(exc)}", source=src, field=field) from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".parkpilot-probe-", dir=p)
    except OSError as exc:
        raise ConfigError(f"cannot write into the folder: {_why(exc)}", source=src, field=field) from None
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError:
        pass
    return p.resolve()


def output_file(path: str | Path, *, field: str, suffixes: tuple[str, ...] = ()) -> Path:
    """A file to be written: its folder checked as in output_dir, the file itself must not be a folder
    (or exist at all: nothing is overwritten) and must end in one of `suffixes` if given."""
    p = Path(path)
    src = str(path)
    if not p.name or "\0" in src:
        raise ConfigError("expected a file name", source=repr(src), field=field)
    if suffixes and p.suffix.lower() not in suffixes:
        raise ConfigError(f"expected a {' or '.join(suffixes)} file name, got {p.name!r}",
                          source=src, field=field)
    if p.is_dir():
        raise ConfigError("is a folder, expected a file name", source=src, field=field)
    if p.exists() or p.is_symlink():
        raise ConfigError("already exists; nothing is overwritten", source=src, field=field)
    folder = output_dir(p.parent if str(p.parent) else ".", field=field)
    return inside(folder, p.name, field=field)
