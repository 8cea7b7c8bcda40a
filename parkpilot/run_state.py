"""The state file of a resumable multi-step run (`parkpilot pipeline`, `parkpilot dagger`): the options it was
started with and what is done, rewritten atomically after every step, so a kill at any point re-enters the
unfinished step and a second start with other options is refused instead of mixing two runs."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from parkpilot.errors import ConfigError


class RunState:
    def __init__(self, path: Path, config: dict, *, empty: dict, owns: Callable[[str], bool], hint: str):
        """`config`: the options as a dict; `empty`: the state of a run not yet started (besides its config);
        `owns(name)`: whether a file or folder in the run folder is the run's own (a folder holding anything
        else is refused before the first start); `hint`: what to do when the options differ."""
        self.path, self.config, self.empty, self.owns, self.hint = Path(path), config, empty, owns, hint

    def load(self) -> dict:
        folder = self.path.parent
        if not self.path.exists():
            foreign = sorted(p.name for p in folder.iterdir() if not self.owns(p.name)) if folder.is_dir() else []
            if foreign:
                raise ConfigError(f"the folder holds {foreign[0]!r}, which this run would not write; choose another "
                                  f"--out", source=str(folder), field="--out")
            return {"config": self.config, **json.loads(json.dumps(self.empty))}
        try:
            state = json.loads(self.path.read_text())
            if any(not isinstance(state.get(k), type(v)) for k, v in self.empty.items()):
                raise ValueError(f"no {', '.join(self.empty)}")
        except (OSError, ValueError, AttributeError) as exc:
            raise ConfigError(f"cannot read it ({exc})", source=str(self.path)) from None
        old = state.get("config") or {}
        if old != self.config:
            diff = sorted(k for k in set(self.config) | set(old) if self.config.get(k) != old.get(k))
            raise ConfigError(f"this run was started with other options (differs in {', '.join(diff)}); {self.hint}",
                              source=str(self.path))
        return state

    def save(self, state: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(state, indent=2, sort_keys=True) + "\n")
        tmp.replace(self.path)
