import json

import pytest

from parkpilot.cli import main
from parkpilot.errors import SceneError
from parkpilot.scene import parse_scene

from conftest import ROOT

DEFAULT_TEXT = (ROOT / "scenes" / "default.toml").read_text()


def test_shipped_scenes_validate(capsys):
    assert main(["scenes", "validate", str(ROOT / "scenes" / "default.toml"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["slots"] >= 60
    for key in ("slots", "entrances", "road_length_m", "lot_area_m2"):
        assert key in summary
    assert main(["scenes", "validate", str(ROOT / "scenes" / "compact.toml"), "--json"]) == 0
    compact = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert compact["slots"] <= 20


def test_compact_aisles_are_tight(compact_scene):
    assert all(a.width <= 5.5 for a in compact_scene.aisles)


def test_default_scene_allows_300m_starts(default_scene):
    from parkpilot.episode import route_distance
    g = default_scene.graph
    slot = default_scene.slots[0]
    far = max(route_distance(default_scene, loc, slot)[0] for loc in g.samples(5.0))
    assert far >= 300.0


# Each case: (description, text transform, field the error must name)
BROKEN = [
    ("toml syntax", lambda t: t.replace("[scene]", "[scene"), "not valid TOML"),
    ("missing field", lambda t: t.replace('name = "default"\n', "", 1), "scene.name"),
    ("unknown field", lambda t: t.replace("wall_height = 2.5", "wall_height = 2.5\nwal_colour = 3"),
     "lot.wal_colour"),
    ("wrong type", lambda t: t.replace("count = 16", 'count = "sixteen"', 1), "lot.rows[0].count"),
    ("non-positive size", lambda t: t.replace("slot_width = 2.5", "slot_width = -2.5", 1),
     "lot.rows[0].slot_width"),
    ("zero aisle width", lambda t: t.replace("width = 6.5", "width = 0", 1), "lot.aisles[0].width"),
    ("overlapping slots", lambda t: t.replace("first_center = [10.25, 14.5]", "first_center = [10.25, 16.0]"),
     "overlaps"),
    ("slot outside lot", lambda t: t.replace("first_center = [10.25, 3.0]", "first_center = [10.25, 1.0]"),
     "outside the lot"),
    ("entrance not on a road", lambda t: t.replace("position = [0.0, 17.0]", "position = [0.0, 30.0]"),
     "not on road"),
    ("entrance names unknown road", lambda t: t.replace('road = "east_road"', 'road = "nowhere"'),
     "lot.entrances[1].road"),
    # the north aisle cut off from the cross aisles: rows C and D open onto an island of road
    ("unreachable slot", lambda t: t.replace("points = [[4.0, 25.25], [54.0, 25.25]]",
                                             "points = [[9.0, 25.25], [50.0, 25.25]]")
     .replace("points = [[4.0, 8.75], [4.0, 25.25]]", "points = [[4.0, 8.75], [4.0, 20.0]]")
     .replace("points = [[54.0, 8.75], [54.0, 25.25]]", "points = [[54.0, 8.75], [54.0, 20.0]]"),
     "unreachable"),
    ("pillar on a slot", lambda t: t.replace("center = [8.4, 17.0]", "center = [10.0, 17.0]"), "overlaps slot"),
    ("unsupported version", lambda t: t.replace("schema_version = 1", "schema_version = 7"),
     "scene.schema_version"),
    ("too few boundary points", lambda t: t.replace(
        "boundary = [[0.0, 0.0], [58.0, 0.0], [58.0, 34.0], [0.0, 34.0]]", "boundary = [[0.0, 0.0], [58.0, 0.0]]"),
     "lot.boundary"),
]


@pytest.mark.parametrize("desc,transform,expect", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_scene_exits_2_with_one_line(tmp_path, capsys, desc, transform, expect):
    bad = transform(DEFAULT_TEXT)
    assert bad != DEFAULT_TEXT, f"transform for {desc!r} did not apply"
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    assert main(["scenes", "validate", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(path) in err and expect in err, err
    assert "Traceback" not in err


def test_missing_file_is_a_scene_error(tmp_path):
    with pytest.raises(SceneError, match="file not found"):
        from parkpilot.scene import load_scene
        load_scene(tmp_path / "nope.toml")


def test_scene_show_writes_png(tmp_path):
    out = tmp_path / "scene.png"
    assert main(["scenes", "show", str(ROOT / "scenes" / "compact.toml"), "--png", str(out), "--seed", "1"]) == 0
    import cv2
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 100 and img.std() > 10


def test_rows_lay_out_slots(default_scene):
    a0, a1 = default_scene.slots[0], default_scene.slots[1]
    assert (a1.x - a0.x, a1.y - a0.y) == pytest.approx((2.5, 0.0))
    assert len({s.id for s in default_scene.slots}) == 64


def test_parse_scene_is_pure(default_scene):
    again = parse_scene(DEFAULT_TEXT, "again")
    assert [s.pose for s in again.slots] == [s.pose for s in default_scene.slots]
    assert again.sha256 == default_scene.sha256


def test_bad_island_is_a_scene_error(tmp_path, capsys):
    bad = DEFAULT_TEXT.replace("[[lot.entrances]]", "[[lot.islands]]\npolygon = [[20.0, 9.0], [22.0, 11.0], "
                               "[22.0, 9.0], [20.0, 11.0]]\n\n[[lot.entrances]]", 1)
    path = tmp_path / "island.toml"
    path.write_text(bad)
    assert main(["scenes", "validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "lot.islands[0].polygon" in err and len(err.strip().splitlines()) == 1


def test_show_to_a_bad_path_is_one_line(tmp_path, capsys):
    assert main(["scenes", "show", str(ROOT / "scenes" / "compact.toml"), "--png", str(tmp_path / "x.jpgg")]) == 2
    assert "expected a .png" in capsys.readouterr().err
    out = tmp_path / "new" / "dir" / "scene.png"           # missing folders are made
    assert main(["scenes", "show", str(ROOT / "scenes" / "compact.toml"), "--png", str(out)]) == 0
    assert out.exists()


def test_negative_seed_is_one_line(capsys):
    assert main(["scenes", "show", str(ROOT / "scenes" / "compact.toml"), "--png", "/tmp/x.png", "--seed", "-1"]) == 2
    assert "seed" in capsys.readouterr().err
