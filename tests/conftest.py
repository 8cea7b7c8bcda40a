import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def default_scene():
    from parkpilot.scene import load_scene
    return load_scene(ROOT / "scenes" / "default.toml")


@pytest.fixture(scope="session")
def compact_scene():
    from parkpilot.scene import load_scene
    return load_scene(ROOT / "scenes" / "compact.toml")
