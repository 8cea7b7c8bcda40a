"""Damage no CRC covers: chunks swapped, repeated or missing, metadata of the wrong type or flipped,
ground truth that is off or missing. Readers and `recover` check the content; `replay --check` compares
every tick."""
from __future__ import annotations

import functools
import json
import math
import struct
import tempfile
from pathlib import Path

import pytest
from mcap.opcode import Opcode

from parkpilot.cli import main
from parkpilot.errors import RecordingError
from parkpilot.recording import EpisodeReader, inspect_file, recover
from parkpilot.recording.codec import to_ns
from parkpilot.recording.synthetic import synthetic_tick, write_synthetic_episode
from tests.conftest import ROOT
from tests.fuzz.harness import rewrite


def one_line(err: str) -> bool:
    return len(err.strip().splitlines()) == 1 and "Traceback" not in err


# --- item 1: the recovery report's times are the exact tick times -----------------------------------

def test_recovery_report_times_are_the_exact_tick_times(tmp_path):
    # tick 35 is a time whose ns rounding does not read back as the same float (0.35000000000000003)
    t35 = synthetic_tick(35)["t"]
    assert to_ns(t35) / 1e9 != t35
    partial = write_synthetic_episode(tmp_path / "ep.mcap", 36, finish=False, images=False)
    report = recover(partial)
    ticks = list(EpisodeReader(report.out_path).iter_ticks(decode_images=False))
    assert report.last_time == ticks[-1].t == t35 and report.first_time == ticks[0].t
    rec = EpisodeReader(report.out_path).recovery
    assert rec["last_time"] == t35                     # stored exactly (JSON float repr round-trips)


# --- byte-level chunk damage in a .partial ------------------------------------------------------------

def _chunk_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each top-level Chunk record, from the MCAP framing: opcode, u64 length, body."""
    spans, pos = [], 8
    while pos + 9 <= len(data):
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            break
        if opcode == Opcode.CHUNK:
            spans.append((pos, end))
        pos = end
    return spans


@functools.cache
def partial_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        return write_synthetic_episode(Path(d) / "ep.mcap", 300, finish=False, images=False).read_bytes()


def _ticks_before_chunk(data: bytes, k: int) -> int:
    """Ticks committed in chunks 0..k-1 (each chunk here holds whole ticks)."""
    s, _ = _chunk_spans(data)[k]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.mcap.partial"
        p.write_bytes(data[:s])
        return recover(p).kept_ticks


def _damage(kind: str, data: bytes) -> bytes:
    spans = _chunk_spans(data)
    assert len(spans) >= 5
    (a0, a1), (b0, b1) = spans[2], spans[3]
    if kind == "swapped":
        return data[:a0] + data[b0:b1] + data[a0:a1] + data[b1:]
    if kind == "duplicated":
        return data[:a1] + data[a0:a1] + data[a1:]
    if kind == "missing":
        return data[:a0] + data[a1:]
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["swapped", "duplicated", "missing"])
def test_recover_ends_the_prefix_at_a_swapped_repeated_or_missing_chunk(kind, tmp_path, capsys):
    data = partial_bytes()
    want = _ticks_before_chunk(data, 3 if kind == "duplicated" else 2)
    partial = tmp_path / "ep.mcap.partial"
    partial.write_bytes(_damage(kind, data))
    assert main(["recordings", "recover", str(partial), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["recovered"][0]
    assert report["kept_ticks"] == want and "content check" in report["stop_reason"], report
    ticks = list(EpisodeReader(tmp_path / "ep.mcap").iter_ticks(decode_images=False))
    assert [t.index for t in ticks] == list(range(want))
    assert main(["inspect", str(tmp_path / "ep.mcap")]) == 0


# --- finished files with good CRCs but bad content -------------------------------------------------------

@functools.cache
def synthetic_file() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        return write_synthetic_episode(Path(d) / "ep.mcap", 60, images=False).read_bytes()


@pytest.fixture
def good(tmp_path) -> Path:
    p = tmp_path / "good.mcap"
    p.write_bytes(synthetic_file())
    return p


def test_rewrite_without_changes_reads_as_before(good, tmp_path):
    copy = rewrite(good, tmp_path / "copy.mcap")
    a = [t.t for t in EpisodeReader(good).iter_ticks(decode_images=False)]
    b = [t.t for t in EpisodeReader(copy).iter_ticks(decode_images=False)]
    assert a == b and len(a) == 60 and inspect_file(copy)["ticks"] == 60


TICK_DAMAGE = {
    "swapped": lambda g: g[:10] + [g[11], g[10]] + g[12:],
    "duplicated": lambda g: g[:10] + [g[10]] + g[10:],
    "missing": lambda g: g[:10] + g[35:],
    "unstamped tail": lambda g: g + [[m for m in g[-1] if m[1].topic != "/tick"]],
}


@pytest.mark.parametrize("kind", list(TICK_DAMAGE))
def test_ticks_out_of_order_repeated_or_missing_are_refused(kind, good, tmp_path, capsys):
    bad = rewrite(good, tmp_path / "bad.mcap", groups=TICK_DAMAGE[kind])
    with pytest.raises(RecordingError, match="corrupt"):
        list(EpisodeReader(bad).iter_ticks(decode_images=False))
    for argv in (["inspect", str(bad)], ["replay", str(bad)]):
        assert main(argv) == 2, argv
        assert one_line(capsys.readouterr().err)


def _set_json(key, value):
    def edit(record):
        record[key] = value
    return edit


METADATA_DAMAGE = {
    "seed a string": ("episode", _set_json("seed", '"12"')),
    "seed 1e400": ("episode", _set_json("seed", "1e400")),
    "seed a float": ("episode", _set_json("seed", "7.5")),
    "seed negative": ("episode", _set_json("seed", "-3")),
    "cameras not objects": ("episode", _set_json("cameras", '["front", "rear"]')),
    "camera name a path": ("episode", _set_json("cameras", '[{"name": "../x", "width": 160}]')),
    "unknown driver": ("episode", _set_json("driver", "hacker")),
    "target slot id a string": ("episode", _set_json("target_slot", '{"id": "3"}')),
    "vehicle value a string": ("episode", _set_json("vehicle", '{"length": "long"}')),
    "deep nesting": ("episode", _set_json("extra", "[" * 5000 + "]" * 5000)),
    "outcome a list": ("outcome", _set_json("outcome", "[1, 2]")),
    "outcome error a string": ("outcome", _set_json("outcome", '{"position_error_m": "small"}')),
    "ticks not a count": ("outcome", _set_json("ticks", "many")),
    "schema version garbage": ("episode", _set_json("schema_version", "1.x")),
}


@pytest.mark.parametrize("kind", list(METADATA_DAMAGE))
def test_metadata_of_the_wrong_type_is_one_line(kind, good, tmp_path, capsys):
    which, edit = METADATA_DAMAGE[kind]
    bad = rewrite(good, tmp_path / "bad.mcap", **{which: edit})
    with pytest.raises(RecordingError):
        EpisodeReader(bad)
    for argv in (["inspect", str(bad)], ["replay", str(bad), "--check"],
                 ["replay", str(bad), "--video", str(tmp_path / "v.mp4")]):
        assert main(argv) == 2, argv
        assert one_line(capsys.readouterr().err)


@pytest.mark.parametrize("key, value", [("seed", "8"), ("driver", "policy"), ("schema_version", "1.1")])
def test_a_flipped_metadata_value_fails_its_checksum(key, value, good, tmp_path, capsys):
    bad = rewrite(good, tmp_path / "bad.mcap", episode=_set_json(key, value), checksum=False)
    with pytest.raises(RecordingError, match="checksum"):
        EpisodeReader(bad)
    # ... and in a .partial, where no data CRC covers the record, recover refuses it too
    partial = tmp_path / "bad2.mcap.partial"
    data = bad.read_bytes()
    partial.write_bytes(data[: len(data) // 2])
    assert main(["recordings", "recover", str(partial)]) == 2
    err = capsys.readouterr().err
    assert one_line(err) and "checksum" in err
    assert not (tmp_path / "bad2.mcap").exists()


# --- replay --check-sim: every tick's full ground truth --------------------------------------------------

@pytest.fixture(scope="module")
def expert_recording(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("expert")
    assert main(["collect", "--scene", str(ROOT / "scenes" / "compact.toml"), "--episodes", "1",
                 "--range", "short", "--seed", "3", "--no-cameras", "--keep-all", "--quiet",
                 "--out", str(out)]) == 0
    return next(out.glob("*.mcap"))


def _truth(edit):
    def payload(topic, d):
        return edit(d) if topic == "/ground_truth/vehicle" else d
    return payload


def _half(d):
    return None if int(round(d["t"] / 0.02)) % 2 else d


@pytest.mark.parametrize("kind, edit", [
    ("speed off", _truth(lambda d: {**d, "v": d["v"] + 1e-3})),
    ("brake off", _truth(lambda d: {**d, "brake": (d["brake"] or 0) + 0.5})),
    ("half the ground truth", _truth(_half)),
])
def test_replay_check_fails_on_any_difference_or_uncompared_tick(kind, edit, expert_recording, tmp_path, capsys):
    assert main(["replay", str(expert_recording), "--check-sim", "--json"]) == 0
    capsys.readouterr()
    bad = rewrite(expert_recording, tmp_path / "bad.mcap", payload=edit)
    assert main(["replay", str(bad), "--check-sim", "--json"]) == 1, kind
    check = json.loads(capsys.readouterr().out)["check_sim"]
    assert not check["ok"] and check["first_diff_tick"] is not None
    if kind == "half the ground truth":
        assert check["uncompared_ticks"] > 0 and check["compared"] < check["ticks"]


def test_negative_tick_time_is_refused(good, tmp_path, capsys):
    def neg(topic, d):
        if topic == "/tick" and d["index"] == 5:
            d = {**d, "t": -1.0}
        return d
    bad = rewrite(good, tmp_path / "bad.mcap", payload=neg)
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert one_line(err) and "tick 5" in err
    assert math.isfinite(1.0)
