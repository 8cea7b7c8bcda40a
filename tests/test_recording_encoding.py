"""The recorder's fast paths write what the plain ones did: codec.dumps (orjson) parses back to exactly
json.dumps's values and still refuses inf/nan; MessageAppender writes the bytes Writer.add_message writes;
the Foxglove path rounds as round() does."""
from __future__ import annotations

import io
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parkpilot.recording import codec
from parkpilot.recording import foxglove as fox
from parkpilot.recording.container import LIBRARY, MessageAppender, finish_open_chunk, new_mcap_writer


def _same(a, b) -> bool:
    """Equal JSON values, floats bit for bit (so -0.0 and 0.0 differ)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    return a == b


_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_text = st.text(st.characters(exclude_categories=("Cs",)))       # str that UTF-8 can hold
_json = st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | _finite | _text,
                     lambda inner: st.lists(inner, max_size=5) | st.dictionaries(_text, inner, max_size=5),
                     max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(_text, _json, max_size=6))
def test_dumps_reads_back_as_the_values_json_dumps_wrote(payload):
    data = codec.dumps(payload)
    assert _same(json.loads(data), json.loads(json.dumps(payload, separators=(",", ":"), allow_nan=False)))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan")])
@pytest.mark.parametrize("where", [lambda v: {"x": v}, lambda v: {"a": [1.0, None, v]},
                                   lambda v: {"a": {"b": [{"c": v}]}, "text": "null"}])
def test_dumps_refuses_a_non_finite_float_anywhere(bad, where):
    with pytest.raises(ValueError):
        codec.dumps(where(bad))


def test_dumps_takes_nulls_float_subclasses_and_text_and_refuses_other_types():
    payload = {"v": None, "t": np.float64(0.1), "s": "caf\u00e9 null", "n": [1e-7, 1e16, -0.0, 5e-324]}
    assert _same(json.loads(codec.dumps(payload)), {"v": None, "t": 0.1, "s": "caf\u00e9 null",
                                                    "n": [1e-7, 1e16, -0.0, 5e-324]})
    with pytest.raises(TypeError):
        codec.dumps({"x": np.float32(1.0)})
    with pytest.raises(TypeError):
        codec.dumps({"x": object()})


def _record(chunk_size: int, fast: bool) -> bytes:
    """A small recording: channels registered between messages, chunks closed by size and by hand."""
    stream = io.BytesIO()
    writer = new_mcap_writer(stream, chunk_size=chunk_size)
    writer.start(profile="", library=LIBRARY)
    appender = MessageAppender(writer)
    channels: dict[str, int] = {}

    def channel_id(topic: str) -> int:
        if topic not in channels:
            sid = writer.register_schema(topic + "_schema", "jsonschema", b"{}")
            channels[topic] = writer.register_channel(topic, "json", sid)
        return channels[topic]

    rng = np.random.default_rng(1)
    for tick in range(200):
        # log times out of order within a tick, as a sensor's samples can be
        msgs = [(f"/topic{k}", 10**9 + tick * 20_000_000 + int(rng.integers(-5_000_000, 5_000_000)),
                 bytes(rng.integers(0, 256, int(rng.integers(0, 3000)), dtype=np.uint8)))
                for k in range(int(rng.integers(1, 5)) + tick % 7)]
        publish = 10**9 + tick * 20_000_000
        if fast:
            appender.add(((channel_id(topic), log, data) for topic, log, data in msgs),
                         publish_time=publish, sequence=tick)
        else:
            for topic, log, data in msgs:
                writer.add_message(channel_id(topic), log_time=log, data=data, publish_time=publish,
                                   sequence=tick)
        if tick % 25 == 24:
            finish_open_chunk(writer)
    writer.add_metadata("end", {"k": "v"})
    writer.finish()
    return stream.getvalue()


@pytest.mark.parametrize("chunk_size", [1, 4096, 256 * 1024])
def test_message_appender_writes_the_bytes_add_message_writes(chunk_size):
    assert _record(chunk_size, fast=True) == _record(chunk_size, fast=False)


def _poses_by_round(points) -> list[dict]:
    """poses_in_frame's poses, one round() at a time (what it computes in bulk)."""
    pts = [p for p in np.asarray(points, float).reshape(-1, 2).tolist() if all(map(math.isfinite, p))]
    if len(pts) > fox.PLAN_MAX_POSES:
        pts = [pts[i] for i in np.linspace(0, len(pts) - 1, fox.PLAN_MAX_POSES).round().astype(int)]
    out, yaw = [], 0.0
    for i, (x, y) in enumerate(pts):
        j = min(i + 1, len(pts) - 1)
        k = j - 1 if j == i else i
        dx, dy = (pts[j][0] - pts[k][0], pts[j][1] - pts[k][1]) if j != k else (0.0, 0.0)
        if dx or dy:
            yaw = math.atan2(dy, dx)
        out.append({"position": {"x": round(x, 4), "y": round(y, 4), "z": 0.05},
                    "orientation": {"x": 0.0, "y": 0.0, "z": round(math.sin(0.5 * yaw), 6),
                                    "w": round(math.cos(0.5 * yaw), 6)}})
    return out


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-100, 100) | st.just(math.nan), st.floats(-100, 100)), max_size=90))
def test_plan_poses_round_as_round_does(points):
    pts = np.array(points, float).reshape(-1, 2)
    assert _same(fox.poses_in_frame(1.0, pts)["poses"], _poses_by_round(pts))
