"""Fuzzing, briefly (in `make test`); `make fuzz` runs the same with many more cases
(FUZZ_CASES, HYPOTHESIS_PROFILE=fuzz).

- the seeded corpus of harness.py: damaged recordings and partials, mutated scenes, hostile CLI
  arguments and output paths, through the CLI: no traceback, hang, wrong exit code or silent acceptance;
- hypothesis: the readers and the scene parser raise only their project error on arbitrary input."""
from __future__ import annotations

import functools
import json
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from parkpilot.errors import RecordingError, SceneError
from tests.fuzz import harness

settings.register_profile("brief", max_examples=40, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("fuzz", max_examples=1500, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "brief")
CASES = int(os.environ.get("FUZZ_CASES", "60"))


def test_seeded_corpus_through_the_cli():
    summary = harness.run(CASES, seed=int(os.environ.get("FUZZ_SEED", "0")))
    print(summary.report())
    assert len(summary.results) >= min(CASES, 50)
    assert not summary.failures(), summary.report()


@functools.cache
def _good() -> bytes:
    from parkpilot.recording.synthetic import write_synthetic_episode
    with tempfile.TemporaryDirectory() as d:
        return write_synthetic_episode(Path(d) / "ep.mcap", 30, images=False).read_bytes()


@functools.cache
def _partial() -> bytes:
    from parkpilot.recording.synthetic import write_synthetic_episode
    with tempfile.TemporaryDirectory() as d:
        return write_synthetic_episode(Path(d) / "ep.mcap", 120, finish=False, images=False).read_bytes()


edits = st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=6)


def _mutate(data: bytes, changes) -> bytes:
    b = bytearray(data)
    for where, value in changes:
        b[int(where * len(b))] = value
    return bytes(b)


@settings(settings.get_profile(PROFILE))
@given(changes=edits, cut=st.one_of(st.none(), st.floats(0, 1)))
def test_reader_raises_only_recording_errors(changes, cut):
    from parkpilot.recording import EpisodeReader, inspect_file
    data = _mutate(_good(), changes)
    if cut is not None:
        data = data[: int(cut * len(data))]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.mcap"
        p.write_bytes(data)
        try:
            inspect_file(p)
            list(EpisodeReader(p).iter_ticks())
        except RecordingError:
            return
        assert data == _good(), "a damaged file was read without complaint"   # only no-op edits pass


@settings(settings.get_profile(PROFILE))
@given(changes=edits, cut=st.one_of(st.none(), st.floats(0, 1)))
def test_recover_raises_only_recording_errors_and_writes_readable_files(changes, cut):
    from parkpilot.recording import EpisodeReader, recover
    data = _mutate(_partial(), changes)
    if cut is not None:
        data = data[: int(cut * len(data))]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.mcap.partial"
        p.write_bytes(data)
        try:
            report = recover(p)
        except RecordingError:
            return
        ticks = [t.index for t in EpisodeReader(report.out_path).iter_ticks()]
        assert ticks == list(range(report.kept_ticks))


@settings(settings.get_profile(PROFILE))
@given(text=st.text(max_size=400))
def test_scene_parser_on_arbitrary_text(text):
    from parkpilot.scene import parse_scene
    with pytest.raises(SceneError):
        parse_scene(text, "fuzz.toml")


_DEFAULT = (harness.DEFAULT_SCENE).read_text()
_NUMBERS = [ln for ln in _DEFAULT.splitlines() if " = " in ln and not ln.startswith("#")]
toml_values = st.one_of(
    st.integers(-10**30, 10**30).map(str), st.floats(allow_nan=True, allow_infinity=True).map(
        lambda f: "nan" if f != f else ("inf" if f == float("inf") else ("-inf" if f == float("-inf") else repr(f)))),
    st.text(max_size=20).map(json.dumps), st.just("[]"), st.just("{}"), st.just("true"),
    st.integers(1, 3000).map(lambda n: "[" * n + "]" * n))


@settings(settings.get_profile(PROFILE))
@given(line=st.sampled_from(_NUMBERS), value=toml_values)
def test_scene_parser_on_mutated_values(line, value):
    from parkpilot.scene import parse_scene
    key = line.split(" = ")[0]
    text = _DEFAULT.replace(line, f"{key} = {value}", 1)
    try:
        parse_scene(text, "fuzz.toml")
    except SceneError:
        pass


@settings(settings.get_profile(PROFILE))
@given(schema=st.sampled_from(sorted(__import__("parkpilot.recording.codec", fromlist=["_DECODERS"])._DECODERS)),
       payload=st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
                            lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
                                st.sampled_from(["t", "x", "y", "ranges", "index", "gear", "cov", "cov_shape",
                                                 "accel", "gyro", "bundle_t", "key", "down", "mode"]), kids,
                                max_size=8), max_leaves=20))
def test_payload_decoders_raise_only_payload_errors(schema, payload):
    from parkpilot.recording import codec
    try:
        codec.decode(schema, json.dumps(payload).encode(), decode_images=False)
    except codec.PAYLOAD_ERRORS:
        pass
