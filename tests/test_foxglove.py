"""Recordings that Foxglove shows as a 3D scene (schema 1.3): /tf (foxglove.FrameTransforms), /scene/lot
(foxglove.SceneUpdate, once), /calibration/NAME (foxglove.CameraCalibration), /planning/trajectory
(foxglove.PosesInFrame), and the layout in docs/ that opens a recording with them. The numbers must agree
with what the recording holds (the EKF and ground-truth poses, the calibration, the episode's lot), every
message validates against its schema, and parkpilot's own readers read the ticks as before."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from parkpilot.camera_geometry import camera_rotation, project_points
from parkpilot.cli import main
from parkpilot.recording import EpisodeReader
from parkpilot.recording import foxglove as fox
from parkpilot.recording.replay import sim_setup
from parkpilot.types import CameraCalibration
from tests.conftest import ROOT
from tests.test_recording_schemas import validate_every_message

COMPACT = str(ROOT / "scenes" / "compact.toml")
LAYOUT = ROOT / "docs" / "foxglove_layout.json"


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fox")
    assert main(["collect", "--scene", COMPACT, "--episodes", "1", "--range", "short", "--seed", "2",
                 "--keep-all", "--quiet", "--out", str(out)]) == 0          # the expert, with cameras
    (path,) = out.glob("*.mcap")
    return path


def _messages(path: Path, topic: str) -> list[tuple[int, int, dict]]:
    return [(m.sequence, m.log_time, json.loads(m.data)) for _s, c, m in EpisodeReader(path).raw_messages(topic)]


def _quat_matrix(q: dict) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_channels_and_their_foxglove_schemas(rec):
    reader = EpisodeReader(rec)
    assert reader.metadata.schema_version == "1.5"
    schemas = {c.topic: s.name for s, c, _m in reader.raw_messages()}
    assert schemas["/tf"] == "foxglove.FrameTransforms" and schemas["/scene/lot"] == "foxglove.SceneUpdate"
    assert schemas["/planning/trajectory"] == "foxglove.PosesInFrame"
    for cam in ("front", "rear", "left", "right"):
        assert schemas[f"/calibration/{cam}"] == "foxglove.CameraCalibration"
        assert schemas[f"/camera/{cam}"] == "foxglove.CompressedImage"      # the old channels stay
    topics = reader.topics()
    assert topics["/tf"] == topics["/tick"] and topics["/scene/lot"] == 1
    assert topics["/calibration/front"] == pytest.approx(topics["/tick"] / 50, abs=2)    # about 1 Hz
    validate_every_message(rec)                   # every message against its channel's declared schema


def test_transforms_follow_the_estimate_and_the_ground_truth(rec):
    ticks = list(EpisodeReader(rec).iter_ticks(decode_images=False))
    tfs = _messages(rec, "/tf")
    assert [seq for seq, _t, _d in tfs] == [t.index for t in ticks]            # one per tick, in its tick
    checked_ego = 0
    for tick, (_seq, log_ns, d) in zip(ticks, tfs):
        assert log_ns == round(tick.t * 1e9)
        by_child = {tf["child_frame_id"]: tf for tf in d["transforms"]}
        truth = by_child["car_truth"]
        assert truth["parent_frame_id"] == "world"
        assert truth["translation"]["x"] == pytest.approx(tick.truth.x, abs=1e-12)
        assert truth["translation"]["y"] == pytest.approx(tick.truth.y, abs=1e-12)
        assert 2 * math.atan2(truth["rotation"]["z"], truth["rotation"]["w"]) == pytest.approx(
            math.atan2(math.sin(tick.truth.yaw), math.cos(tick.truth.yaw)), abs=1e-9)
        if tick.ego is not None and math.isfinite(tick.ego.x):
            car = by_child["car"]
            assert car["parent_frame_id"] == "world"
            assert (car["translation"]["x"], car["translation"]["y"]) == (tick.ego.x, tick.ego.y)
            assert car["timestamp"] == {"sec": int(tick.ego.t), "nsec": round(tick.ego.t * 1e9) % 10**9}
            checked_ego += 1
        else:
            assert "car" not in by_child              # no estimate yet: no transform (not a made-up pose)
    assert checked_ego > 0.9 * len(ticks)


def test_camera_frames_and_calibrations_match_the_recorded_calibration(rec):
    reader = EpisodeReader(rec)
    cals = {c["name"]: CameraCalibration.from_dict(c) for c in reader.metadata.cameras}
    seen = set()
    for _seq, _t, d in _messages(rec, "/tf"):
        for tf in d["transforms"]:
            if tf["parent_frame_id"] != "car":
                continue
            cal = cals[tf["child_frame_id"]]
            seen.add(cal.name)
            assert np.allclose(_quat_matrix(tf["rotation"]), camera_rotation(cal), atol=1e-9)
            assert (tf["translation"]["x"], tf["translation"]["y"], tf["translation"]["z"]) == (cal.x, cal.y, cal.z)
    assert seen == set(cals)
    for name, cal in cals.items():
        msgs = _messages(rec, f"/calibration/{name}")
        d = msgs[0][2]
        assert msgs[0][0] <= 5 and d["frame_id"] == name                     # with the camera's first frame
        assert (d["width"], d["height"]) == (cal.width, cal.height)
        K = np.array(d["K"]).reshape(3, 3)
        P = np.array(d["P"]).reshape(3, 4)
        # a point in the car frame, through the transform and P, lands where camera_geometry projects it
        p_ego = np.array([[cal.x + 8 * math.cos(cal.yaw), cal.y + 8 * math.sin(cal.yaw), 0.0]])
        uv, ok = project_points(cal, p_ego)
        assert ok[0]
        p_cam = camera_rotation(cal).T @ (p_ego[0] - [cal.x, cal.y, cal.z])
        h = P @ np.append(p_cam, 1.0)
        assert np.allclose(h[:2] / h[2], uv[0], atol=1e-6) and np.allclose(K, cal.K)
        # the images' frame_id is the frame the calibration and the transform name
        img = next(EpisodeReader(rec).raw_messages(f"/camera/{name}"))[2]
        assert json.loads(img.data)["frame_id"] == name


def test_the_lot_is_drawn_once_with_the_episode(rec):
    (msg,) = _messages(rec, "/scene/lot")
    assert msg[0] == 0                                                        # in the first tick
    entities = {e["id"]: e for e in msg[2]["entities"]}
    assert set(entities) == {"walls", "slot_lines", "pillars", "islands", "parked_cars", "target_slot"}
    assert all(e["frame_id"] == "world" and e["lifetime"] == {"sec": 0, "nsec": 0} for e in entities.values())
    setup = sim_setup(EpisodeReader(rec))
    scene, episode = setup.scene, setup.episode
    assert len(entities["walls"]["cubes"]) == len(scene.boundary)
    assert len(entities["slot_lines"]["lines"][0]["points"]) == 8 * len(scene.slots)
    assert len(entities["pillars"]["cubes"]) == len(scene.pillars)
    cars = entities["parked_cars"]["cubes"]
    assert len(cars) == len(episode.parked) > 0
    for cube, car in zip(cars, episode.parked):                              # the exact parked poses
        assert cube["pose"]["position"]["x"] == car.x and cube["pose"]["position"]["y"] == car.y
        assert cube["size"] == {"x": car.length, "y": car.width, "z": car.height}
    target = entities["target_slot"]
    label = f"{episode.target.row}{episode.target.index}"
    assert target["texts"][0]["text"] == f"target {label}" and {"key": "slot", "value": label} in target["metadata"]
    c = target["cubes"][0]["pose"]["position"]
    assert (c["x"], c["y"]) == (episode.target.x, episode.target.y)


def test_the_plan_is_a_path_in_the_car_frame(rec):
    plans = _messages(rec, "/planning/trajectory")
    ticks = EpisodeReader(rec).topics()["/tick"]
    assert 20 <= len(plans) <= ticks / 10 + 1          # at most 5 Hz (not every tick), while there is a plan
    for _seq, _t, d in plans:
        assert d["frame_id"] == "car" and 1 <= len(d["poses"]) <= fox.PLAN_MAX_POSES
    # the expert drives along its plan: the first pose lies near the car (the car frame's origin)
    first = [d["poses"][0]["position"] for _s, _t, d in plans]
    assert np.median([math.hypot(p["x"], p["y"]) for p in first]) < 1.0


def test_readers_skip_the_foxglove_channels(rec):
    reader = EpisodeReader(rec)
    topics = {m.topic for m in reader.messages(decode_images=False)}
    assert not topics & {"/tf", "/scene/lot", "/planning/trajectory"} and not any(
        t.startswith("/calibration/") for t in topics)
    ticks = list(reader.iter_ticks(decode_images=False))
    assert len(ticks) == reader.topics()["/tick"] and all(t.bundle is None or set(t.bundle.cameras) <= {
        "front", "rear", "left", "right"} for t in ticks)


def test_a_recording_without_scene_or_cameras_has_only_the_transforms(tmp_path):
    from parkpilot.recording.synthetic import write_synthetic_episode
    path = write_synthetic_episode(tmp_path / "s.mcap", 10)
    topics = EpisodeReader(path).topics()
    assert "/tf" in topics and "/scene/lot" not in topics
    validate_every_message(path)


def test_the_scene_update_falls_back_to_the_recorded_scene_text(rec, tmp_path):
    """A recording rewritten from its metadata (no scene objects at hand) still draws the lot, the parked
    cars in the middle of their slots."""
    from parkpilot.recording.writer import EpisodeWriter
    src = EpisodeReader(rec)
    out = tmp_path / "copy.mcap"
    w = EpisodeWriter(out, src.metadata)
    for i, tick in enumerate(src.iter_ticks(decode_images=False)):
        if i == 3:
            break
        kw = tick.write_kwargs()
        kw["bundle"] = None
        w.write_tick(**kw)
    w.finish({})
    (msg,) = _messages(out, "/scene/lot")
    entities = {e["id"]: e for e in msg[2]["entities"]}
    occupied = src.metadata.extra["episode"]["occupied"]
    assert len(entities["parked_cars"]["cubes"]) == len(occupied) and "target_slot" in entities


def test_the_description_is_written_where_it_changes_and_read_back_for_pictures(rec, tmp_path):
    """/planning/description (foxglove.Log, 1.5): the policy's scene description on the ticks where it
    changed, valid against its schema, skipped by parkpilot's readers, read back by recording/plans.py."""
    from parkpilot.loop import PlanStatus
    from parkpilot.recording.plans import recorded_descriptions
    from parkpilot.recording.writer import EpisodeWriter
    said = [None, "target: B07; distance: near", "target: B07; distance: near", None,
            "target: B07; distance: near", "target: B07; bearing: left", ""]
    src = EpisodeReader(rec)
    out = tmp_path / "described.mcap"
    w = EpisodeWriter(out, src.metadata)
    for tick, text in zip(src.iter_ticks(decode_images=False), said):
        kw = tick.write_kwargs()
        kw["bundle"] = None
        kw["plan"] = PlanStatus(None, description=text)      # no points: the description alone is written
        w.write_tick(**kw)
    w.finish({})
    logs = _messages(out, fox.DESCRIPTION)
    assert [(seq, d["message"], d["level"], d["name"]) for seq, _t, d in logs] == [
        (1, said[1], fox.LOG_INFO, "parkpilot.policy"), (5, said[5], fox.LOG_INFO, "parkpilot.policy")]
    assert "/planning/trajectory" not in EpisodeReader(out).topics()
    assert recorded_descriptions(EpisodeReader(out)) == {1: said[1], 5: said[5]}
    assert recorded_descriptions(EpisodeReader(rec)) == {}       # the expert says nothing
    assert fox.DESCRIPTION not in {m.topic for m in EpisodeReader(out).messages(decode_images=False)}
    validate_every_message(out)


def test_the_layout_opens_the_scene_the_cameras_and_the_plots(rec):
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    ids = leaves(doc["layout"])
    assert sorted(ids) == sorted(panels)                     # every panel placed, nothing placed twice
    kinds = [i.split("!")[0] for i in ids]
    assert kinds.count("3D") == 1 and kinds.count("Image") == 4 and kinds.count("Plot") >= 2
    three_d = next(panels[i] for i in ids if i.startswith("3D!"))
    assert three_d["cameraState"]["perspective"] is False and three_d["cameraState"]["phi"] == 0  # top-down
    assert three_d["followTf"] == "car" and three_d["topics"]["/scene/lot"]["visible"]
    topics = EpisodeReader(rec).topics()
    images = [panels[i]["imageMode"] for i in ids if i.startswith("Image!")]
    assert {m["imageTopic"] for m in images} == {f"/camera/{c}" for c in ("front", "rear", "left", "right")}
    for m in images:
        assert m["imageTopic"] in topics and m["calibrationTopic"] in topics
        assert m["calibrationTopic"] == "/calibration/" + m["imageTopic"].split("/")[-1]
    logs = [panels[i] for i in ids if i.startswith("RosOut!")]           # Foxglove's Log panel
    assert [p["topicToRender"] for p in logs] == [fox.DESCRIPTION]
    plotted = [p["value"] for i in ids if i.startswith("Plot!") for p in panels[i]["paths"]]
    assert "/estimation/ego_state.v" in plotted and "/command/final.steering_wheel_angle" in plotted
    for path in plotted:                                     # each series names a topic and a field it has
        topic, field = path.split(".", 1)
        assert topic in topics, path
        msg = json.loads(next(EpisodeReader(rec).raw_messages(topic))[2].data)
        assert field in msg, path
