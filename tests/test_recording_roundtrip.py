"""Recording round trip: everything written by EpisodeWriter reads back as the same parkpilot types."""
from __future__ import annotations

import base64
import json
import math
import shutil

import numpy as np
import pytest
from mcap.reader import make_reader

from parkpilot.errors import RecordingError
from parkpilot.recording import (CompressedFrame, EpisodeMetadata, EpisodeReader, EpisodeWriter, KeyEvent,
                                 recover)
from parkpilot.recording.synthetic import synthetic_metadata, synthetic_tick, write_synthetic_episode
from parkpilot.types import (CameraFrame, Command, EgoState, Gear, SensorBundle, UltrasonicSample,
                             VehicleParams)


def assert_same_tick(got, want: dict) -> None:
    assert got.t == want["t"]
    wb, gb = want["bundle"], got.bundle
    if wb is None:
        assert gb is None
    else:
        assert gb.t == wb.t
        for name in ("imu", "wheel_speed", "steering", "pedals", "gear", "gnss", "ultrasonic"):
            assert getattr(gb, name) == getattr(wb, name), name
        assert set(gb.cameras) == set(wb.cameras)
        for name, frame in wb.cameras.items():
            back = gb.cameras[name]
            assert isinstance(back, CameraFrame) and back.t == frame.t and back.name == name
            assert back.image.shape == frame.image.shape and back.image.dtype == np.uint8
            # JPEG is lossy; a smooth image comes back within a few grey levels
            assert np.abs(back.image.astype(int) - frame.image.astype(int)).mean() < 3.0
    we, ge = want["ego"], got.ego
    if we is None:
        assert ge is None
    else:
        for f in ("t", "x", "y", "yaw", "v", "yaw_rate", "accel", "steering_wheel_angle", "wheel_angle",
                  "throttle", "brake", "gear", "cov_labels"):
            a, b = getattr(ge, f), getattr(we, f)
            assert a == b or (isinstance(b, float) and math.isnan(b) and math.isnan(a)), f
        if we.cov is None:
            assert ge.cov is None
        else:
            np.testing.assert_array_equal(ge.cov, we.cov)
    assert got.commands == (want["commands"] or {})
    assert got.final == want["final"]
    assert got.mode == want["mode"]
    assert got.truth == want["truth"]
    assert got.keys == list(want["keys"] or [])


def test_round_trip_every_record_type(tmp_path):
    ticks = [synthetic_tick(i) for i in range(25)]
    # sparse ticks: any argument may be None/empty; inf ranges, no covariance, NaN estimate
    ticks.append({"t": 0.25, "bundle": None, "ego": None, "commands": {}, "final": None, "mode": None,
                  "truth": None, "keys": []})
    ticks.append({"t": 0.26, "bundle": SensorBundle(t=0.255, ultrasonic=[UltrasonicSample(0.255, (
        math.inf, 0.5, math.inf))]), "ego": EgoState(0.26, 1.0, 2.0, 0.1, math.nan), "commands": {
        "policy": Command(0.1, 0.0, 1.0, Gear.P)}, "final": Command(), "mode": "emergency_stop",
        "truth": None, "keys": [KeyEvent(0.259, "space", True), KeyEvent(0.2595, "space", False)]})
    meta = synthetic_metadata()
    w = EpisodeWriter(tmp_path / "ep.mcap", meta)
    assert w.partial_path.exists() and not (tmp_path / "ep.mcap").exists()
    for kw in ticks:
        w.write_tick(**kw)
    outcome = {"outcome": "success", "position_error_m": 0.12, "errors": ["none"], "nested": {"a": [1, 2]}}
    path = w.finish(outcome)
    assert path == tmp_path / "ep.mcap" and path.exists() and not w.partial_path.exists()

    r = EpisodeReader(path)
    got = list(r.iter_ticks())
    assert [g.index for g in got] == list(range(len(ticks)))
    for g, want in zip(got, ticks):
        assert_same_tick(g, want)
    assert r.outcome == outcome
    m = r.metadata
    for f in ("scene_text", "scene_sha256", "scene_name", "seed", "vehicle", "cameras", "target_slot",
              "driver", "episode_range", "extra"):
        assert getattr(m, f) == getattr(meta, f), f
    assert m.vehicle == VehicleParams().to_dict()
    assert m.schema_version == "1.5" and m.start_time and m.end_time and m.parkpilot_version
    assert r.recovery is None
    assert r.ticks == len(ticks)
    assert r.topics()["/command/policy"] == 1 and r.topics()["/ground_truth/vehicle"] == 25


def test_messages_filter_and_undecoded_images(tmp_path):
    path = write_synthetic_episode(tmp_path / "ep.mcap", 30)
    r = EpisodeReader(path)
    msgs = list(r.messages(["/camera/front", "/sensors/imu"], decode_images=False))
    assert {m.topic for m in msgs} == {"/camera/front", "/sensors/imu"}
    frames = [m.value for m in msgs if m.topic == "/camera/front"]
    assert len(frames) == 3 and all(isinstance(f, CompressedFrame) and f.format == "jpeg" for f in frames)
    assert frames[0].decode().image.shape == (120, 160, 3)
    imu = [m for m in msgs if m.topic == "/sensors/imu"]
    assert [m.tick for m in imu] == list(range(30)) and imu[3].t == imu[3].value.t == 0.03
    modes = list(r.messages("/supervisor/mode"))
    assert {m.value for m in modes} == {"manual"}


def test_file_is_standard_mcap_with_json_schemas(tmp_path):
    """What Foxglove relies on: an indexed summary, jsonschema schemas, JSON payloads with
    timestamps, images as foxglove.CompressedImage with base64 JPEG."""
    path = write_synthetic_episode(tmp_path / "ep.mcap", 20)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.chunk_indexes and summary.statistics.message_count > 0
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        names = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
                 for c in summary.channels}
        assert names["/camera/front"] == "foxglove.CompressedImage"
        n = 0
        for schema, channel, message in reader.iter_messages():
            json.loads(schema.data)
            payload = json.loads(message.data)
            if schema.name == "foxglove.FrameTransforms":     # (1.3) Foxglove's: a timestamp per item
                stamps = [tf["timestamp"] for tf in payload["transforms"]]
            elif schema.name == "foxglove.SceneUpdate":
                stamps = [e["timestamp"] for e in payload["entities"]]
            else:
                stamps = [payload["timestamp"]]
            assert stamps and all(set(s) == {"sec", "nsec"} for s in stamps), channel.topic
            if channel.topic.startswith("/camera/"):
                assert payload["format"] == "jpeg"
                assert base64.b64decode(payload["data"])[:2] == b"\xff\xd8"
            n += 1
        assert n == summary.statistics.message_count
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(meta) == {"parkpilot.episode", "parkpilot.outcome"}
    ep = meta["parkpilot.episode"]
    assert ep["schema_version"] == "1.5"
    assert json.loads(ep["vehicle"])["wheelbase"] == VehicleParams().wheelbase
    assert isinstance(json.loads(ep["cameras"]), list) and json.loads(ep["seed"]) == 7
    assert json.loads(meta["parkpilot.outcome"]["outcome"])["outcome"] == "success"


def test_refuses_to_overwrite(tmp_path):
    path = write_synthetic_episode(tmp_path / "ep.mcap", 5)
    before = path.read_bytes()
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        EpisodeWriter(path, synthetic_metadata())
    assert path.read_bytes() == before
    # a partial left by a crash holds unrecovered data: never clobbered either
    crashed = tmp_path / "ep2.mcap"
    w = EpisodeWriter(crashed, synthetic_metadata())
    w.write_tick(**synthetic_tick(0))
    w.close()
    with pytest.raises(RecordingError, match="partial recording already exists"):
        EpisodeWriter(crashed, synthetic_metadata())
    # final name taken while recording: finish refuses and keeps the data in the partial
    w = EpisodeWriter(tmp_path / "ep3.mcap", synthetic_metadata())
    w.write_tick(**synthetic_tick(0))
    (tmp_path / "ep3.mcap").write_bytes(b"someone else's")
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        w.finish({})
    assert (tmp_path / "ep3.mcap").read_bytes() == b"someone else's" and w.partial_path.exists()


def test_discard_removes_partial(tmp_path):
    w = EpisodeWriter(tmp_path / "ep.mcap", synthetic_metadata())
    w.write_tick(**synthetic_tick(0))
    w.discard()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError):
        w.write_tick(**synthetic_tick(1))


def test_exception_in_with_block_keeps_recoverable_partial(tmp_path):
    with pytest.raises(KeyError):
        with EpisodeWriter(tmp_path / "ep.mcap", synthetic_metadata()) as w:
            for i in range(80):
                w.write_tick(**synthetic_tick(i))
            raise KeyError("crash in the loop")
    report = recover(w.partial_path)
    assert report.kept_ticks == 80 and report.out_path == tmp_path / "ep.mcap"
    assert EpisodeReader(report.out_path).outcome is None


def test_bad_tick_input_writes_nothing(tmp_path):
    w = EpisodeWriter(tmp_path / "ep.mcap", synthetic_metadata())
    w.write_tick(**synthetic_tick(0))
    bad_image = synthetic_tick(10)
    bad_image["bundle"].cameras["front"] = CameraFrame(0.1, "front", np.zeros((4, 4), np.float32))
    for kwargs in (dict(t=-1.0), dict(t=0.1, commands={"final": Command()}),
                   dict(t=0.1, commands={"bad/name": Command()}), bad_image):
        with pytest.raises(ValueError):
            w.write_tick(**kwargs)
    w.write_tick(**synthetic_tick(1))
    r = EpisodeReader(w.finish({}))
    ticks = list(r.iter_ticks())
    assert [t.index for t in ticks] == [0, 1]
    assert len(ticks[1].bundle.imu) == 1 and not ticks[1].bundle.cameras


def test_requires_mcap_suffix(tmp_path):
    with pytest.raises(RecordingError, match=r"\.mcap"):
        EpisodeWriter(tmp_path / "ep.bin", EpisodeMetadata())


def test_data_on_disk_lags_by_at_most_the_flush_interval(tmp_path):
    """Copy the partial while the writer is still open (what a kill would leave, as the kernel
    keeps written data): it must hold every tick up to 0.5 s before the last one written."""
    w = EpisodeWriter(tmp_path / "ep.mcap", synthetic_metadata())
    worst = 0.0
    for i in range(300):
        w.write_tick(**synthetic_tick(i))
        if i % 37 == 0:
            snap = tmp_path / f"snap{i}.mcap.partial"
            shutil.copyfile(w.partial_path, snap)
            report = recover(snap)
            lost = w.last_t - (report.last_time if report.last_time is not None else -0.01)
            worst = max(worst, lost)
    assert worst <= 0.5 + 1e-9, worst
    w.discard()


def _check_foxglove_schema(schema: dict, where: str) -> None:
    """The subset of JSON Schema Foxglove's reader accepts (mcap-support parseJsonSchema): one "type"
    string per field, objects recurse, arrays of scalars or objects only, base64 only on strings."""
    assert schema.get("type") == "object", where
    for name, field in schema["properties"].items():
        here = f"{where}.{name}"
        kind = field.get("type")
        assert isinstance(kind, str) and kind in {"boolean", "string", "number", "integer", "object",
                                                  "array"}, here
        if "contentEncoding" in field:
            assert kind == "string" and field["contentEncoding"] == "base64", here
        if kind == "object":
            _check_foxglove_schema(field, here)
        if kind == "array":
            item = field["items"]
            assert item.get("type") in {"boolean", "string", "number", "integer", "object"}, here
            assert "contentEncoding" not in item, here
            if item["type"] == "object":
                _check_foxglove_schema(item, here)


def test_schemas_are_in_the_subset_foxglove_reads(tmp_path):
    path = write_synthetic_episode(tmp_path / "ep.mcap", 12)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.schemas) >= 13
    for schema in summary.schemas.values():
        _check_foxglove_schema(json.loads(schema.data), schema.name)


# --- the vectorized number lists of the codec (expert plans, covariances) --------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from parkpilot.recording import codec  # noqa: E402


def _same_list(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        (x is None and y is None) or (x is not None and y is not None and x == y
                                      and math.copysign(1.0, x) == math.copysign(1.0, y)) for x, y in zip(a, b))


def _python_round(values, digits):
    return [None if not math.isfinite(v) else round(v, digits) for v in map(float, values)]


_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
# halves of the last kept digit and their neighbours, where a product's rounding could cross the half
_near_halves = st.builds(lambda k, step: float(np.nextafter((k + 0.5) / 1000.0, math.copysign(math.inf, step)))
                         if step else (k + 0.5) / 1000.0,
                         st.integers(-10**9, 10**9), st.sampled_from([-1, 0, 1]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(_floats, _near_halves), max_size=40))
def test_round_nums_is_pythons_round_bit_for_bit(values):
    assert _same_list(codec.round_nums(np.array(values, float), 3), _python_round(values, 3))


def test_round_nums_on_every_half_between_two_metres():
    # every millimetre tie (exact or not in binary) of [-2, 2] m, and the values next to each
    k = np.arange(-2000, 2000)
    for v in ((k + 0.5) / 1000.0, np.nextafter((k + 0.5) / 1000.0, np.inf),
              np.nextafter((k + 0.5) / 1000.0, -np.inf), k / 1000.0):
        assert _same_list(codec.round_nums(v, 3), _python_round(v, 3))


@given(st.lists(_floats, max_size=40))
def test_number_lists_keep_every_float_and_null_the_rest(values):
    want = [v if math.isfinite(v) else None for v in values]
    assert _same_list(codec._nums(np.array(values, float)), want)
