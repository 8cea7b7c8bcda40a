"""Scene validation refuses lots no car could use (parkpilot/drivability.py): the car's footprint along
every aisle and road edge, into every slot, and from outside through every entrance. Each refusal is one
line naming the file and what is wrong, exit 2 from `parkpilot scenes validate`."""
from __future__ import annotations

import re
import time
import warnings

import pytest

from parkpilot import drivability
from parkpilot.cli import main
from parkpilot.errors import SceneError
from parkpilot.scene import parse_scene
from tests.conftest import ROOT

DEFAULT_TEXT = (ROOT / "scenes" / "default.toml").read_text()
COMPACT_TEXT = (ROOT / "scenes" / "compact.toml").read_text()


def _before_roads(text: str, tables: str) -> str:
    """Insert [[lot.*]] tables before the first [[roads]] (tables after it would belong to the roads)."""
    head, roads = text.split("[[roads]]", 1)
    return head + tables + "\n[[roads]]" + roads


def _sub(text: str, pattern: str, repl: str) -> str:
    new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
    assert n == 1, pattern
    return new


CASES = {
    # a 1 m pillar in the middle of the south aisle
    "pillar blocks an aisle": (
        _before_roads(DEFAULT_TEXT, '[[lot.pillars]]\nname = "P9"\ncenter = [30.0, 8.75]\nsize = [1.0, 1.0]\n'),
        "lot.aisles[0]: aisle 'south' is blocked by pillar 'P9'"),
    # an island across the north aisle, 1 m of asphalt left on either side
    "island blocks an aisle": (
        _before_roads(DEFAULT_TEXT, '[[lot.islands]]\nname = "bed"\n'
                                    'polygon = [[20.0, 23.0], [22.0, 23.0], [22.0, 27.5], [20.0, 27.5]]\n'),
        "aisle 'north' is blocked by island 'bed'"),
    # the south aisle 20 m wide: drawn over rows A and B
    "aisle over two rows of slots": (
        _sub(DEFAULT_TEXT, r"^width = 6.5$", "width = 20.0"),
        "lot.aisles[0]: aisle 'south' (20 m wide) is drawn over slot A0"),
    # compact's access road cut to end 0.05 m outside the gate: no car can arrive on it
    "road 0.05 m outside the lot": (
        _sub(COMPACT_TEXT, r"^points = \[\[2.0, 8.05\], \[-60.0, 8.05\]\]$", "points = [[2.0, 8.05], [-0.05, 8.05]]"),
        "lot.entrances[0].road: entrance 'gate': its road reaches only 0.05 m outside the lot"),
    "road 0.05 m wide": (_sub(DEFAULT_TEXT, r"^width = 7.0$", "width = 0.05"), "width"),
    # a pillar right in front of slot A2's mouth: the aisle is free, the slot cannot be entered
    "slot no entrance can reach (pillar at its mouth)": (
        _before_roads(DEFAULT_TEXT, '[[lot.pillars]]\nname = "P9"\ncenter = [15.25, 6.2]\nsize = [0.8, 0.8]\n'),
        "lot.rows[0]: slot A2 cannot be entered from aisle 'south': pillar 'P9'"),
    # the same pillar row as test_planning's blocked lot: slots east of it cannot be reached
    "slot no entrance can reach (aisle walled off)": (
        _before_roads(COMPACT_TEXT, "".join(f'[[lot.pillars]]\nname = "block{i}"\ncenter = [13.0, {y}]\n'
                                            f'size = [1.3, 1.3]\n' for i, y in enumerate((5.95, 7.25, 8.55, 9.85)))),
        "aisle 'aisle' is blocked by pillar 'block1'"),
    "slot shorter than the car": (
        _sub(COMPACT_TEXT, r"^slot_length = 5.0$", "slot_length = 4.0").replace(
            "first_center = [7.2, 2.8]", "first_center = [7.2, 3.3]"),
        "slot A0 (2.4 x 4 m) cannot hold the car"),
    # a second road leaving the lot through the east wall, not through an entrance
    "road through a wall": (
        DEFAULT_TEXT + '\n[[roads]]\nname = "bypass"\npoints = [[54.0, 12.0], [70.0, 12.0]]\nwidth = 4.0\n',
        "roads[3]: road 'bypass' crosses the lot wall near (58.0"),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_a_scene_no_car_could_use_is_refused_in_one_line(kind, tmp_path, capsys):
    text, expect = CASES[kind]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["scenes", "validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(path) in err and expect in err, err
    assert "Traceback" not in err


def test_the_shipped_scenes_are_drivable():
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        scene = parse_scene(path.read_text(), str(path))
        drivability._PASSED.clear()
        drivability.check_drivable(scene)            # not from the cache


def test_the_check_is_quick_and_cached():
    scene = parse_scene(DEFAULT_TEXT, "default.toml")
    drivability._PASSED.clear()
    t0 = time.perf_counter()
    drivability.check_drivable(scene)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    drivability.check_drivable(scene)
    again = time.perf_counter() - t0
    assert first < 1.0 and again < 0.01, (first, again)      # ~0.03 s and ~0.1 ms on an idle 2-core CPU


def test_a_blocked_lot_loads_only_when_the_check_is_skipped_explicitly():
    text, _ = CASES["pillar blocks an aisle"]
    with pytest.raises(SceneError, match="blocked by pillar"):
        parse_scene(text, "blocked.toml")
    scene = parse_scene(text, "blocked.toml", check_drivable=False)
    assert len(scene.pillars) == 3
    with pytest.raises(SceneError, match="blocked by pillar"):     # the skip is not remembered
        parse_scene(text, "blocked.toml")


def test_a_pillar_beside_the_centre_line_is_fine():
    # at the south aisle's edge west of the rows (the car passes 1.1 m from it), clear of every slot's mouth
    text = _before_roads(DEFAULT_TEXT, '[[lot.pillars]]\nname = "P9"\ncenter = [6.5, 11.2]\nsize = [0.6, 0.6]\n')
    parse_scene(text, "side.toml")


def test_an_aisle_may_reach_a_little_into_its_slots():
    parse_scene(_sub(DEFAULT_TEXT, r"^width = 6.5$", "width = 7.4"), "wider.toml")      # 0.45 m into rows A, B
    with pytest.raises(SceneError, match="drawn over slot"):
        parse_scene(_sub(DEFAULT_TEXT, r"^width = 6.5$", "width = 7.6"), "wider.toml")
