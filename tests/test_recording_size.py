"""A one-minute episode (4 cameras 160x120 @ 10 Hz + all 100 Hz streams) fits in 20 MB."""
from __future__ import annotations

from parkpilot.recording import EpisodeReader
from parkpilot.recording.synthetic import write_synthetic_episode


def test_one_minute_episode_is_at_most_20_mb(tmp_path):
    path = write_synthetic_episode(tmp_path / "ep.mcap", 60 * 100)
    size = path.stat().st_size
    print(f"60 s episode: {size / 1e6:.2f} MB")
    assert size <= 20e6
    r = EpisodeReader(path)
    assert r.ticks == 6000 and r.topics()["/camera/front"] == 600
