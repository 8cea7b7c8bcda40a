"""Every config the repository ships loads through the loader that reads it: a renamed or misspelt key in
configs/ (which the README's commands and `parkpilot dagger --train-config` name) is caught here, not an
hour into a run."""
from __future__ import annotations

from pathlib import Path

import pytest

from parkpilot.config import ConfigError
from parkpilot.learning.run_config import load_run_config
from parkpilot.pipeline import load_pipeline_config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.toml"))


def test_the_shipped_configs_are_found():
    names = {p.name for p in CONFIGS}
    assert {"cpu.toml", "tiny.toml", "pipeline.toml", "cpu_camera_dagger.toml"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    if path.name == "pipeline.toml":
        load_pipeline_config(path)
    else:
        load_run_config(path)                    # the dataclasses check their ranges as they are built


def test_a_misspelt_key_is_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "configs" / "cpu_camera_dagger.toml").read_text().replace("warmup_steps", "warmup_step"))
    with pytest.raises(ConfigError, match="warmup_step"):
        load_run_config(bad)
