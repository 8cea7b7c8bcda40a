"""A failing disk during `drive`: the episode in progress stops recording with a red message, its
.partial is kept (and recovers), driving goes on, and the next episode records again."""
from __future__ import annotations

import errno

import pytest

from parkpilot.app.session import DriveOptions, DriveSession
from parkpilot.recording import EpisodeReader, recover
from parkpilot.recording import writer as writer_module
from tests.conftest import ROOT


class FailingDisk:
    """Stands in for sync_file: fails with ENOSPC while `full` is set (a disk that fills up and clears)."""

    def __init__(self, real):
        self.real, self.full, self.failures = real, False, 0

    def __call__(self, stream):
        if self.full:
            self.failures += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.real(stream)


@pytest.fixture
def disk(monkeypatch):
    d = FailingDisk(writer_module.sync_file)
    monkeypatch.setattr(writer_module, "sync_file", d)
    return d


def test_disk_full_mid_episode_keeps_driving_and_the_next_episode_records(tmp_path, disk):
    s = DriveSession(DriveOptions(scene=str(ROOT / "scenes" / "compact.toml"), seed=1,
                                  out=str(tmp_path / "rec"), render_cameras=False))
    partial = s.writer.partial_path
    s.key("w", True)
    for _ in range(40):
        assert s.tick() is not None
    disk.full = True
    t_before = s.t
    for _ in range(80):                        # at least one flush (every 0.5 s) fails in here
        assert s.tick() is not None            # every tick still runs: the car drives on
    assert disk.failures >= 1 and s.t > t_before + 1.5
    assert s.writer is None and not s.recording and s.state == "driving"
    assert s.record_error and "No space left" in s.record_error
    messages = s.pop_messages()
    errors = [text for level, text in messages if level == "error"]
    assert len(errors) == 1 and "RECORDING STOPPED" in errors[0] and partial.name in errors[0]
    assert partial.exists()

    disk.full = False                          # space again: the partial recovers, holding ticks
    report = recover(partial)
    assert report.kept_ticks >= 25
    assert sum(1 for _ in EpisodeReader(report.out_path).iter_ticks(decode_images=False)) == report.kept_ticks

    r = s.save_and_next()                      # nothing to save for the failed episode; next one records
    assert not r.saved and r.error
    assert s.writer is not None and s.recording and s.record_error is None
    s.key("w", True)
    for _ in range(80):
        s.tick()
    r = s.save_and_next()
    assert r.saved and r.path.exists()
    s.close(save=False)


def test_drive_app_survives_a_full_disk(tmp_path, disk):
    from parkpilot.app.window import AppConfig, DriveApp
    s = DriveSession(DriveOptions(scene=str(ROOT / "scenes" / "compact.toml"), seed=2,
                                  out=str(tmp_path / "rec"), render_cameras=False))
    app = DriveApp(s, AppConfig(size=(960, 600), view_width=480, lockstep=True, headless=True, fps_cap=0))

    def script(app, frame):
        if frame == 1:
            app.session.key("w", True)
        if frame == 30:
            disk.full = True

    summary = app.run(max_frames=90, script=script)
    assert summary["frames"] == 90 and disk.failures >= 1
    assert list((tmp_path / "rec").glob("*.mcap.partial"))
