"""Slot layouts and lanes the scene format grew for issue 11: angled and parallel rows, one-way aisles,
slot kinds and labels; the route graph and the expert on them (scenes/mixed.toml, scenes/garage.toml);
and the older scenes loading to exactly the slots they always had."""
from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from parkpilot.errors import ConfigError, SceneError
from parkpilot.episode import EpisodeConfig, route_distance, sample_episode
from parkpilot.geometry import Pose2
from parkpilot.scene import load_scene, parse_scene

from conftest import ROOT

MIXED_TEXT = (ROOT / "scenes" / "mixed.toml").read_text()

# sha256 of json.dumps([[id, row, index, x, y, yaw, width, length, both_directions], ...]) for the
# shipped scenes, computed before angled/parallel rows existed: their slots must never move.
SLOTS_BEFORE = {"default": "618c8e8552bf9530c46c89cb842f0bb7a208882d8af637baea5a4fa901fd8bf8",
                "compact": "13550002aa359b384bed7a7dfe52daa3fb3b6e360e88aeef74ded10f178a67a5"}


@pytest.fixture(scope="module")
def mixed():
    return load_scene(ROOT / "scenes" / "mixed.toml")


def _slots_digest(scene) -> str:
    rows = [[s.id, s.row, s.index, s.x, s.y, s.yaw, s.width, s.length, s.both_directions] for s in scene.slots]
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()


@pytest.mark.parametrize("name", ["default", "compact"])
def test_older_scenes_keep_their_slots(name):
    scene = load_scene(ROOT / "scenes" / f"{name}.toml")
    assert _slots_digest(scene) == SLOTS_BEFORE[name]
    assert not scene.graph.one_way and not scene.graph.side_entries
    assert {scene.info(s).layout for s in scene.slots} == {"perpendicular"}
    assert [scene.info(s).label for s in scene.slots] == [f"{s.row}{s.index}" for s in scene.slots]


def test_new_scenes_validate_and_are_drivable():
    from parkpilot.cli import main
    for name in ("mixed", "garage"):
        assert main(["scenes", "validate", str(ROOT / "scenes" / f"{name}.toml")]) == 0
    garage = load_scene(ROOT / "scenes" / "garage.toml")
    assert {s.width for s in garage.slots} == {2.4}
    assert all(5.5 <= a.width <= 6.0 for a in garage.aisles)
    assert len(garage.pillars) >= 10


def test_angled_and_parallel_rows_lay_out_slots(mixed):
    rows = {r.name: r for r in mixed.rows}
    s45 = [s for s in mixed.slots if s.row == "S"]
    # 45 deg, the aisle runs east (along 0), the row lies south (heading -90): slots lean south-east,
    # stepping width / sin(45) along the aisle.
    assert all(math.isclose(s.yaw, math.radians(-45.0)) for s in s45)
    assert math.isclose(s45[1].x - s45[0].x, 2.5 / math.sin(math.radians(45.0)))
    assert rows["M"].layout == "angled" and math.isclose(mixed.slots[rows_first(mixed, "M")].yaw, math.radians(60.0))
    # parallel: the long side on the street, a slot length apart; nose-in heading against along_deg
    p = [s for s in mixed.slots if s.row == "P"]
    assert rows["P"].layout == "parallel"
    assert math.isclose(abs(p[0].yaw), math.pi) and math.isclose(p[1].x - p[0].x, 6.5)
    assert math.isclose(mixed.info(p[0]).entry_yaw, math.radians(-90.0))
    access = mixed.graph.slot_access(p[0])           # beside the slot, on the street
    assert access.name == "street" and math.isclose(access.x, p[0].x, abs_tol=0.01)


def rows_first(scene, row: str) -> int:
    return next(s.id for s in scene.slots if s.row == row)


def test_slot_kinds_and_target_kinds(mixed):
    kinds = {mixed.info(s).label: mixed.info(s).kind for s in mixed.slots}
    assert kinds["S0"] == kinds["S1"] == "disabled" and kinds["S2"] == "regular"
    assert kinds["Q0"] == "narrow" and kinds["Q6"] == "disabled" and kinds["N0"] == "ev"
    for seed in range(5):
        ep = sample_episode(mixed, seed, EpisodeConfig(target_kinds=("ev",)))
        assert mixed.info(ep.target).kind == "ev"
    with pytest.raises(ConfigError, match="target_kinds"):
        EpisodeConfig(target_kinds=("vip",))
    default = load_scene(ROOT / "scenes" / "default.toml")
    with pytest.raises(ConfigError, match="no slot of kind ev"):
        sample_episode(default, 0, EpisodeConfig(target_kinds=("ev",)))


def test_markings_leave_the_entry_side_open(mixed):
    for label in ("S3", "P2"):
        slot = mixed.slot_by_label(label)
        lines = mixed.marking_lines(slot)
        assert len(lines) == 3
        d = np.array([math.cos(mixed.info(slot).entry_yaw), math.sin(mixed.info(slot).entry_yaw)])
        centre = np.array([slot.x, slot.y])
        # every painted edge lies level with the centre or beyond it, seen from the aisle
        assert all(float(np.dot(e.mean(0) - centre, d)) > -1e-6 for e in lines)


# --- validation -------------------------------------------------------------------------------------

def _with(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("old,new,field,expect", [
    ('angle_deg = 45.0\ncount = 12', 'angle_deg = 20.0\ncount = 12', "lot.rows[0].angle_deg",
     "expected 0 (parallel) or 30..90 deg"),
    ('angle_deg = 45.0\ncount = 12', 'angle_deg = 120.0\ncount = 12', "lot.rows[0].angle_deg", "got 120"),
    ('name = "S"', 'name = "S"\nkind = "vip"', "lot.rows[0].kind", "expected one of regular, narrow, disabled, ev"),
    ('"0" = "disabled"', '"0" = "valet"', "lot.rows[0].slot_kinds.0", "got 'valet'"),
    ('"0" = "disabled"', '"12" = "disabled"', "lot.rows[0].slot_kinds.12", "expected a slot index 0..11"),
    ('angle_deg = 45.0\ncount = 12', 'angle_deg = 45.0\nstall_width = 3.0\ncount = 12', "lot.rows[0].stall_width",
     "would overlap"),
    ('park = "forward"', 'park = "sideways"', "lot.rows[0].park", "expected one of reverse, forward, either"),
    ('width = 6.0\none_way = true', 'width = 6.0\none_way = "yes"', "lot.aisles[0].one_way", "expected true or false"),
])
def test_new_fields_are_validated(old, new, field, expect):
    with pytest.raises(SceneError) as err:
        parse_scene(_with(MIXED_TEXT, old, new), "mixed.toml")
    msg = str(err.value)
    assert "mixed.toml" in msg and field in msg and expect in msg and "\n" not in msg


def test_duplicate_labels_name_both_slots():
    # row "S1" slot 0 and row "S" slot 10 would both be "S10"
    text = _with(MIXED_TEXT, 'name = "M"', 'name = "S1"')
    with pytest.raises(SceneError) as err:
        parse_scene(text, "mixed.toml", check_drivable=False)
    msg = str(err.value)
    assert "'S10' is ambiguous" in msg and "row 'S'" in msg and "row 'S1'" in msg and "lot.rows[1].name" in msg


# --- one-way routing ----------------------------------------------------------------------------------

def _west_aisle_start():
    return Pose2(6.0, 33.0, -math.pi / 2)       # on the one-way west aisle, facing its direction (south)


def _allowed_everywhere(scene, pts: np.ndarray) -> bool:
    """Every step of a polyline that runs along a one-way aisle goes its way."""
    for a, b in zip(pts[:-1], pts[1:]):
        mid = 0.5 * (a + b)
        for lane in scene.aisles:
            if lane.one_way and lane.line.distance(_pt(mid)) < 0.05:
                d = lane.points[-1] - lane.points[0]
                if float(np.dot(b - a, d)) < -1e-9:
                    return False
    return True


def _pt(xy):
    from shapely.geometry import Point
    return Point(float(xy[0]), float(xy[1]))


def test_one_way_aisles_force_the_long_way_round(mixed):
    g = mixed.graph
    assert g.one_way
    target = mixed.slot_by_label("N11")             # just north-east of the start, against the flow
    access = g.slot_access(target)
    start = _west_aisle_start()
    loc = g.locate((start.x, start.y), kinds=("aisle",))
    pts, length = g.route(loc, access)
    # south, east along the street, north, west: not 5 m north + 11 m east against the flow
    assert length > 100.0
    assert pts[:, 0].max() > 63.0 and pts[:, 1].min() < 33.0
    assert _allowed_everywhere(mixed, pts)
    # episode sampling measures the same long way, facing the aisle's direction
    d, yaw = route_distance(mixed, loc, target)
    assert d > 100.0 and math.cos(yaw - (-math.pi / 2)) > 0.99


def test_the_expert_routes_with_the_one_way_flow(mixed):
    from parkpilot.drivers.planning.route import directed_route
    from parkpilot.drivers.planning import ParkingPlanner
    target = mixed.slot_by_label("N11")
    access = mixed.graph.slot_access(target)
    pts, _ = directed_route(mixed.graph, _west_aisle_start(), access, 14.0)
    assert pts[:, 0].max() > 63.0 and _allowed_everywhere(mixed, pts)
    # facing against the one-way there is no route (the planner plans from the car's pose alone)
    assert directed_route(mixed.graph, Pose2(6.0, 33.0, math.pi / 2), access, 14.0) is None
    plan = ParkingPlanner(mixed, ()).plan(_west_aisle_start(), target)
    assert plan.xy[:, 0].max() > 60.0 and plan.info["route_m"] > 100.0


# --- the expert parks in them (no cameras) ------------------------------------------------------------

@pytest.mark.parametrize("layout,seed", [("parallel", 25), ("angled", 6)])
def test_the_expert_parks_in_angled_and_parallel_slots(mixed, layout, seed, tmp_path):
    """Seeds with short episodes (~15 s driven) into a parallel slot (P0: past it, reverse in) and a
    60 deg slot (M11, nose-in from the one-way aisle)."""
    from parkpilot.collection import CollectConfig, run_episode
    assert mixed.info(sample_episode(mixed, seed).target).layout == layout    # the episode it was chosen for
    cfg = CollectConfig(scene=str(ROOT / "scenes" / "mixed.toml"), episodes=1, range="short", seed=seed,
                        out=str(tmp_path), cameras=False, record=False)
    r = run_episode(cfg, 0)
    assert r.outcome == "success" and r.accepted, (seed, r.target, r.detail)
    assert r.collision is None and r.reject_reason == ""


@pytest.mark.slow
def test_the_expert_drives_the_long_way_round(mixed, tmp_path):
    """Seed 179 starts on the one-way west aisle, facing south, for slot N11 to its north-east."""
    from parkpilot.collection import CollectConfig, run_episode
    seed = 179
    ep = sample_episode(mixed, seed, EpisodeConfig(distance_class="long"))
    assert mixed.info(ep.target).label == "N11" and ep.start.x < 9.0 and ep.start.y > 28.0
    cfg = CollectConfig(scene=str(ROOT / "scenes" / "mixed.toml"), episodes=1, range="long", seed=seed,
                        out=str(tmp_path), cameras=False, record=False, keep_paths=True)
    r = run_episode(cfg, 0)
    assert r.outcome == "success", r.detail
    path = np.asarray(r.path)
    assert path[:, 0].max() > 60.0                   # it went round by the east aisle


# --- rendering ------------------------------------------------------------------------------------------

def test_angled_and_parallel_markings_render(mixed):
    from parkpilot.viz.topdown import TopDownConfig, TopDownRenderer
    from parkpilot.sim.cameras import MeshConfig, RendererConfig, SurroundRenderer, default_rig
    plain = parse_scene(MIXED_TEXT.replace('slot_width = 2.5\n', 'slot_width = 2.5\nmarkings = "none"\n'),
                        "plain.toml")
    ep = sample_episode(mixed, 3)
    cfg = TopDownConfig(px_per_m=6.0)
    a = TopDownRenderer(mixed, None, config=cfg).render()
    b = TopDownRenderer(plain, None, config=cfg).render()
    assert (a != b).any(axis=2).sum() > 500           # the painted lines of 52 angled and parallel slots
    rc = RendererConfig(mesh=MeshConfig(shadows=False, stains=False), antialias=False)
    pose = Pose2(30.0, 27.0, 0.0)                    # on the street, parallel slots to both sides
    va = SurroundRenderer(mixed, ep, None, default_rig(64, 48), rc).render(pose)
    vb = SurroundRenderer(plain, ep, None, default_rig(64, 48), rc).render(pose)
    assert (va["left"] != vb["left"]).any() and (va["right"] != vb["right"]).any()


# --- rejection reasons (collect) ----------------------------------------------------------------------

def test_rejection_reasons_are_named_and_counted():
    from parkpilot.collection import EpisodeResult, rejection_reason, summarize
    from parkpilot.evaluation.outcome import JudgeConfig
    j = JudgeConfig()
    assert rejection_reason("success", True, True, 0.1, 0.2, j) == ""
    assert rejection_reason("collision", False, False, 2.0, 30.0, j) == "collision"
    assert rejection_reason("success", True, False, 0.4, 0.2, j) == "position_error"
    assert rejection_reason("success", True, False, 0.1, 1.5, j) == "heading_error"
    assert rejection_reason("success", True, False, 0.4, 1.5, j) == "position_and_heading_error"

    def res(i, outcome, ok, acc, why):
        return EpisodeResult(i, i, "short", outcome, ok, acc, 0.1, 0.1, 10.0, 1.0, reject_reason=why)
    s = summarize([res(0, "success", True, True, ""), res(1, "success", True, False, "heading_error"),
                   res(2, "collision", False, False, "collision"), res(3, "success", True, False, "heading_error")],
                  4.0)
    assert s["rejections"] == {"heading_error": 2, "collision": 1}
    assert [f["reason"] for f in s["not_accepted"]] == ["heading_error", "collision", "heading_error"]


def test_collect_target_kinds_option(tmp_path):
    from parkpilot.collection import CollectConfig, resolved_config
    with pytest.raises(ConfigError, match="target_kinds"):
        CollectConfig(target_kinds=("vip",))
    # left out of the resolved configuration unless given, so older run folders still resume
    assert "target_kinds" not in resolved_config(CollectConfig())["collect"]
    assert resolved_config(CollectConfig(target_kinds=("ev",)))["collect"]["target_kinds"] == ["ev"]


def test_a_slot_only_reachable_against_the_flow_is_refused():
    # every lane at the gate one-way towards it: from the gate no slot can be reached with the flow
    text = _with(MIXED_TEXT, 'points = [[6.0, 27.0], [64.0, 27.0]]\nwidth = 7.0',
                 'points = [[64.0, 27.0], [6.0, 27.0]]\nwidth = 7.0\none_way = true')
    text = _with(text, 'name = "west"\npoints = [[6.0, 38.5], [6.0, 9.0]]\nwidth = 6.0\none_way = true',
                 'name = "west"\npoints = [[6.0, 38.5], [6.0, 27.0]]\nwidth = 6.0\none_way = true\n\n'
                 '[[lot.aisles]]\nname = "west_s"\npoints = [[6.0, 9.0], [6.0, 27.0]]\nwidth = 6.0\none_way = true')
    with pytest.raises(SceneError, match="against a one-way"):
        parse_scene(text, "mixed.toml", check_drivable=False)
