"""Scene files are bounded: counts, sizes, coordinates, nesting, file size. Each refusal is quick and one
line, and no library warning reaches the user."""
from __future__ import annotations

import re
import time
import warnings

import pytest

from parkpilot.cli import main
from parkpilot.errors import SceneError
from parkpilot.scene import MAX_FILE_BYTES, parse_scene
from tests.conftest import ROOT

DEFAULT_TEXT = (ROOT / "scenes" / "default.toml").read_text()


def _sub(pattern: str, repl: str, count: int = 1):
    def edit(text: str) -> str:
        new, n = re.subn(pattern, repl, text, count=count, flags=re.M)
        assert n, pattern
        return new
    return edit


CASES = {
    "count 1e9": (_sub(r"^count = 16$", "count = 1000000000"), "count"),
    "total slots": (_sub(r"^count = 16$", "count = 1000", count=4), "count"),
    "slot width 1e-300": (_sub(r"^slot_width = 2.5$", "slot_width = 1e-300"), "slot_width"),
    "wall height 1e308": (_sub(r"^wall_height = 2.5$", "wall_height = 1e308"), "wall_height"),
    "road 0.05 m": (_sub(r"^width = 7.0$", "width = 0.05"), "width"),
    "aisle 0.05 m": (_sub(r"^width = 6.5$", "width = 0.05"), "width"),
    "huge boundary": (_sub(r"^boundary = .*$", "boundary = [[0.0, 0.0], [1e12, 0.0], [1e12, 1e12], [0.0, 1e12]]"),
                      "boundary"),
    "deep nesting": (lambda t: t + "\n[extra]\nx = " + "[" * 3000 + "]" * 3000 + "\n", "nested"),
    "nesting just too deep": (lambda t: t + "\n[extra]\nx = " + "[" * 12 + "1" + "]" * 12 + "\n", "nested"),
    "heading 1e300": (_sub(r"^heading_deg = (.*)$", "heading_deg = 1e300"), "heading_deg"),
    "too many pillars": (lambda t: t.replace("[[roads]]", "".join(
        f'[[lot.pillars]]\ncenter = [{i}.0, 1.0]\nsize = [0.5, 0.5]\n' for i in range(501)) + "[[roads]]", 1),
        "pillars"),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_out_of_bounds_scenes_are_one_line_and_quick(kind, tmp_path, capsys):
    edit, fragment = CASES[kind]
    path = tmp_path / "bad.toml"
    path.write_text(edit(DEFAULT_TEXT))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # a warning escaping parse_scene fails the test
        assert main(["scenes", "validate", str(path)]) == 2
    assert time.perf_counter() - t0 < 5.0
    out, err = capsys.readouterr()
    assert len(err.strip().splitlines()) == 1 and fragment in err, err
    assert "Traceback" not in err and "Warning" not in err


def test_the_shipped_scenes_are_within_the_limits():
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        parse_scene(path.read_text(), str(path))


def test_a_huge_file_is_refused_before_parsing(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(DEFAULT_TEXT + "#" * MAX_FILE_BYTES)
    with pytest.raises(SceneError, match="KiB"):
        from parkpilot.scene import load_scene
        load_scene(path)
