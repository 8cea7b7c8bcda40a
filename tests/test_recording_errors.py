"""Damaged, foreign and too-new recordings give one clear error line and exit code 2, and are never
modified; recovery of damaged inputs either succeeds or fails with a RecordingError."""
from __future__ import annotations

import functools
import hashlib
import json
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from parkpilot.cli import main
from parkpilot.errors import RecordingError
from parkpilot.recording import EpisodeReader, inspect_file, recover
from parkpilot.recording.container import LIBRARY, new_mcap_writer
from parkpilot.recording.synthetic import synthetic_metadata, write_synthetic_episode


@functools.cache
def valid_bytes() -> bytes:
    """A small finished recording (1.2 s, several chunks, images) to damage."""
    with tempfile.TemporaryDirectory() as d:
        return write_synthetic_episode(Path(d) / "ep.mcap", 120).read_bytes()


@functools.cache
def valid_ticks() -> tuple[float, ...]:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "ep.mcap").write_bytes(valid_bytes())
        return tuple(t.t for t in EpisodeReader(Path(d) / "ep.mcap").iter_ticks(decode_images=False))


def run_cli(argv, capsys) -> tuple[int, str, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc: int, err: str, path: Path, *fragments: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("parkpilot: error: ") and str(path) in lines[0]
    assert "Traceback" not in err
    for frag in fragments:
        assert frag in lines[0], lines[0]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_inspect_valid_file(tmp_path, capsys):
    path = tmp_path / "ep.mcap"
    path.write_bytes(valid_bytes())
    rc, out, err = run_cli(["inspect", str(path), "--json"], capsys)
    assert rc == 0 and err == ""
    info = json.loads(out)
    assert info["frames"]["/tick"] == 120 and info["frames"]["/camera/front"] == 12
    assert info["bytes"] == len(valid_bytes()) and info["outcome"]["outcome"] == "success"
    assert abs(info["duration_s"] - 1.19) < 1e-6 and abs(info["rates"]["/sensors/imu"] - 100) < 1e-6
    rc, out, _ = run_cli(["inspect", str(path)], capsys)
    assert rc == 0 and "/camera/front" in out and "outcome: success" in out


def test_truncated_file_exit_2(tmp_path, capsys):
    path = tmp_path / "ep.mcap"
    path.write_bytes(valid_bytes()[: len(valid_bytes()) * 2 // 3])
    before = sha(path)
    rc, _, err = run_cli(["inspect", str(path)], capsys)
    assert_one_line_error(rc, err, path, "truncated", "recover")
    assert sha(path) == before


def test_bit_flipped_file_exit_2(tmp_path, capsys):
    data = bytearray(valid_bytes())
    data[len(data) // 2] ^= 0x10
    path = tmp_path / "ep.mcap"
    path.write_bytes(bytes(data))
    before = sha(path)
    rc, _, err = run_cli(["inspect", str(path)], capsys)
    assert_one_line_error(rc, err, path, "corrupt", "CRC")
    assert sha(path) == before


def write_other_version(path: Path, version: str) -> None:
    from parkpilot.recording.metadata import with_checksum
    record = synthetic_metadata().to_record()
    record["schema_version"] = version
    record = with_checksum(record)          # as that version's writer would have stored it
    with open(path, "wb") as f:
        w = new_mcap_writer(f)
        w.start(profile="", library=LIBRARY)
        w.add_metadata("parkpilot.episode", record)
        w.finish()


def test_newer_major_version_exit_2(tmp_path, capsys):
    path = tmp_path / "future.mcap"
    write_other_version(path, "2.0")
    rc, _, err = run_cli(["inspect", str(path)], capsys)
    assert_one_line_error(rc, err, path, "newer parkpilot (schema 2.0)", "reads 1.x")
    with pytest.raises(RecordingError, match="newer parkpilot"):
        EpisodeReader(path)


def test_newer_minor_version_reads(tmp_path):
    path = tmp_path / "minor.mcap"
    write_other_version(path, "1.7")
    assert EpisodeReader(path).schema_version == (1, 7)


@pytest.mark.parametrize("content, fragment", [(b"", "truncated"), (b"hello, world\n" * 10, "not an MCAP"),
                                               (b"\x89MCAP", "truncated")])
def test_foreign_or_empty_file_exit_2(tmp_path, capsys, content, fragment):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    rc, _, err = run_cli(["inspect", str(path)], capsys)
    assert_one_line_error(rc, err, path, fragment)


def test_missing_file_exit_2(tmp_path, capsys):
    rc, _, err = run_cli(["inspect", str(tmp_path / "nope.mcap")], capsys)
    assert_one_line_error(rc, err, tmp_path / "nope.mcap", "no such file")


def test_partial_without_metadata_is_not_recoverable(tmp_path, capsys):
    path = tmp_path / "ep.mcap.partial"
    path.write_bytes(valid_bytes()[:20])
    rc, _, err = run_cli(["recordings", "recover", str(path)], capsys)
    assert_one_line_error(rc, err, path, "nothing to recover")
    path.write_bytes(b"GIF89a not a recording")
    rc, _, err = run_cli(["recordings", "recover", str(path)], capsys)
    assert_one_line_error(rc, err, path, "not an MCAP file")


def test_recover_dir_reports_each_and_never_touches_inputs(tmp_path, capsys):
    data = valid_bytes()
    good = tmp_path / "a.mcap.partial"
    good.write_bytes(data[: len(data) // 2])
    bad = tmp_path / "b.mcap.partial"
    bad.write_bytes(b"junk" * 10)
    hashes = {good: sha(good), bad: sha(bad)}
    rc, out, err = run_cli(["recordings", "recover", str(tmp_path), "--json"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and str(bad) in err
    result = json.loads(out)
    assert [Path(r["out_path"]).name for r in result["recovered"]] == ["a.mcap"]
    assert result["failed"][0]["path"] == str(bad)
    assert {p: sha(p) for p in hashes} == hashes
    # a second run makes a.recovered.mcap; a third refuses rather than overwrite
    bad.unlink()
    rc, out, _ = run_cli(["recordings", "recover", str(tmp_path)], capsys)
    assert rc == 0 and "a.recovered.mcap" in out
    rc, _, err = run_cli(["recordings", "recover", str(tmp_path)], capsys)
    assert rc == 2 and "recovered before" in err
    rc, out, _ = run_cli(["recordings", "recover", str(tmp_path / "empty_dir_does_not_exist")], capsys)
    assert rc == 2


def test_recover_empty_dir(tmp_path, capsys):
    rc, out, _ = run_cli(["recordings", "recover", str(tmp_path)], capsys)
    assert rc == 0 and "no *.mcap.partial" in out


# --- properties: damage anywhere gives a RecordingError, never another exception -----------------

PROPS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPS
@given(st.data())
def test_any_truncation_is_refused_by_reader_and_recoverable_as_prefix(data):
    full = valid_bytes()
    cut = data.draw(st.integers(0, len(full) - 1), label="cut")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "ep.mcap"
        path.write_bytes(full[:cut])
        with pytest.raises(RecordingError):
            EpisodeReader(path)
        partial = Path(d) / "ep2.mcap.partial"
        partial.write_bytes(full[:cut])
        try:
            report = recover(partial)
        except RecordingError:
            return
        assert partial.read_bytes() == full[:cut]
        ticks = tuple(t.t for t in EpisodeReader(report.out_path).iter_ticks(decode_images=False))
        assert ticks == valid_ticks()[: len(ticks)]          # a clean prefix of whole ticks
        assert report.kept_ticks == len(ticks)
        assert 0 <= report.dropped_bytes <= cut


@PROPS
@given(st.data())
def test_any_bit_flip_is_detected(data):
    full = bytearray(valid_bytes())
    pos = data.draw(st.integers(0, len(full) - 1), label="byte")
    full[pos] ^= 1 << data.draw(st.integers(0, 7), label="bit")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "ep.mcap"
        path.write_bytes(bytes(full))
        with pytest.raises(RecordingError):
            inspect_file(path)
        # recovering a damaged file keeps at most a valid prefix, or refuses; nothing else
        partial = Path(d) / "ep2.mcap.partial"
        partial.write_bytes(bytes(full))
        try:
            report = recover(partial)
        except RecordingError:
            return
        try:
            ticks = [t.t for t in EpisodeReader(report.out_path).iter_ticks(decode_images=False)]
        except RecordingError:
            return
        assert len(ticks) <= len(valid_ticks())
