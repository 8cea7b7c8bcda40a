"""Frozen-dataclass configs from TOML: unknown keys and wrong types are errors that name the field."""
from __future__ import annotations

import dataclasses
import enum
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from parkpilot.errors import ConfigError

T = TypeVar("T")


def from_dict(cls: type[T], data: dict[str, Any], *, source: str = "config", prefix: str = "") -> T:
    """Build dataclass `cls` from a dict, recursing into nested dataclasses."""
    if not isinstance(data, dict):
        raise ConfigError(f"expected a table, got {type(data).__name__}", source=source, field=prefix or None)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join(unknown)}; expected some of {', '.join(fields)}",
                          source=source, field=prefix or None)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        path = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(hints[name], value, source, path)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc), source=source, field=prefix or None) from None


def _coerce(tp: Any, value: Any, source: str, path: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source=source, prefix=path)
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {value!r}", source=source, field=path)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {value!r}", source=source, field=path)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true/false, got {value!r}", source=source, field=path)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", source=source, field=path)
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        # enums are stored by value (to_dict); read back as the enum, as the code that made them had it
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"expected one of {', '.join(repr(m.value) for m in tp)}, got {value!r}",
                              source=source, field=path) from None
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {value!r}", source=source, field=path)
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, source, f"{path}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    return value


def to_dict(obj: Any) -> dict[str, Any]:
    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if hasattr(v, "value") and not isinstance(v, (int, float, str)):
            return v.value
        return v
    return clean(dataclasses.asdict(obj))


def load_toml(cls: type[T], path: str | Path) -> T:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML ({exc})", source=str(p)) from None
    return from_dict(cls, data, source=str(p))


def write_resolved(obj: Any, path: str | Path) -> None:
    """Write the full resolved config next to a run's outputs."""
    Path(path).write_text(tomli_w.dumps(to_dict(obj)))
