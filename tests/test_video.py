"""`replay --video`: an H.264 MP4 a browser plays (yuv420p, even size, index first), with the supervisor's
mode changes, a collision and the outcome drawn on the frames, and the size reported as written."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from parkpilot.app.video import write_video
from parkpilot.cli import main
from parkpilot.errors import ConfigError
from parkpilot.recording.reader import EpisodeReader
from parkpilot.recording.writer import EpisodeWriter
from parkpilot.viz.mp4 import Mp4Writer, read_back

av = pytest.importorskip("av")
CORPUS = Path(__file__).resolve().parent / "data" / "replay"
RED, AMBER, GREEN = (40, 40, 230), (0, 170, 255), (60, 200, 60)


def _frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="bgr24") for f in c.decode(c.streams.video[0])]


def _strip(frame: np.ndarray, row: int) -> np.ndarray:
    """Mean colour of the banner strip `row` (0: lowest) along its top edge, above any text."""
    h, w = frame.shape[:2]
    y1 = h - 6 - row * 32
    return frame[y1 - 25:y1 - 23, 20:w - 20].reshape(-1, 3).mean(axis=0)


def _near(colour, expected, tol=40.0) -> bool:
    return float(np.abs(np.asarray(colour) - np.asarray(expected)).max()) < tol


def test_mp4_writer_makes_browser_playable_h264(tmp_path):
    out = tmp_path / "a.mp4"
    w = Mp4Writer(out, 25.0, (101, 51))                     # odd sizes are padded to even
    for i in range(12):
        w.write(np.full((51, 101, 3), 20 * i, np.uint8))
    w.close()
    info = read_back(out)
    assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p" and info["frames"] == 12
    assert (info["width"], info["height"]) == (102, 52) and "mp4" in info["format"]
    head = out.read_bytes()[:4096]
    assert head[4:8] == b"ftyp" and b"avc1" in head[:64]
    assert 0 <= head.find(b"moov") < 64                       # +faststart: the index comes before the data


def test_read_back_refuses_a_file_that_is_no_video(tmp_path):
    bad = tmp_path / "b.mp4"
    bad.write_bytes(b"\0" * 100)
    with pytest.raises(ConfigError):
        read_back(bad)


def test_replay_video_reports_what_it_wrote(tmp_path, capsys):
    out = tmp_path / "v.mp4"
    assert main(["replay", str(CORPUS / "expert_short.mcap"), "--video", str(out), "--json"]) == 0
    v = json.loads(capsys.readouterr().out)["video"]
    assert v["bytes"] == out.stat().st_size > 10_000 and v["codec"] == "h264"
    info = read_back(out)
    assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p" and info["frames"] == v["frames"] == 100
    assert [info["width"], info["height"]] == v["size"] and info["width"] % 2 == 0
    assert main(["replay", str(CORPUS / "expert_short.mcap"), "--video", str(tmp_path / "w.mp4")]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    size = (tmp_path / "w.mp4").stat().st_size
    assert line.startswith(f"wrote {tmp_path / 'w.mp4'} (100 frames") and f"H.264, {size / 1e3:.1f} kB, {size:,} bytes)" in line


def test_frames_show_mode_changes_and_the_outcome(tmp_path):
    out = tmp_path / "v.mp4"
    write_video(CORPUS / "expert_short.mcap", out, fps=25.0)
    frames = _frames(out)
    # the supervisor's events (refusals at 0.02 and 0.22 s, the engage at 0.42 s when this was written):
    # an amber banner from each for BANNER_S = 3 s; frame k shows t = 0.02 + k / 25
    rd = EpisodeReader(CORPUS / "expert_short.mcap")
    times = [e["t"] for t in rd.iter_ticks(decode_images=False) for e in t.events]
    assert times
    frame_of = lambda t: int(round((t - 0.02) * 25))                                  # noqa: E731
    assert _near(_strip(frames[frame_of(times[0]) + 2], 0), AMBER)
    assert _near(_strip(frames[frame_of(times[-1] + 2.8)], 0), AMBER)
    assert frame_of(times[-1] + 3.3) < len(frames) and not _near(_strip(frames[frame_of(times[-1] + 3.3)], 0), AMBER)
    # the episode timed out: a red outcome banner over the last 2 s only
    assert rd.outcome["outcome"] == "timeout"
    assert _near(_strip(frames[-1], 2), RED) and not _near(_strip(frames[40], 2), RED)


def test_frames_show_a_collision_from_its_time_on(tmp_path):
    src = CORPUS / "expert_short.mcap"
    rd = EpisodeReader(src)
    rec = tmp_path / "crash.mcap"
    w = EpisodeWriter(rec, rd.metadata)
    truth_at = {}
    for tick in rd.iter_ticks():
        w.write_tick(**tick.write_kwargs())
        if tick.truth is not None:
            truth_at[round(tick.t, 2)] = tick.truth
    car = truth_at[2.0]
    w.finish(dict(rd.outcome, outcome="collision", success=False,
                  collision={"t": 2.0, "kind": "parked_car", "name": "car in slot D11", "x": car.x, "y": car.y}))
    out = tmp_path / "v.mp4"
    write_video(rec, out, fps=25.0)
    frames = _frames(out)
    before, after = frames[int(1.5 * 25)], frames[int(2.5 * 25)]
    assert not _near(_strip(before, 1), RED) and _near(_strip(after, 1), RED)
    # the ring at the contact point: the view is centred on the car, which touches the point at 2 s
    h, w_ = 480, 640
    ring = after[h // 2 - 40:h // 2 + 40, w_ // 2 - 40:w_ // 2 + 40].reshape(-1, 3)
    assert (np.abs(ring - np.array(RED)).max(axis=1) < 40).sum() > 50
